"""YAML as ufo reads it: safe (no tags that build objects) and strict about duplicate keys.

PyYAML keeps the last of two equal keys, so a manifest with `datasets:` twice silently loses one of its
datasets. Here a repeated key is a ConfigError naming the file, the key and both lines.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from ufo_core.errors import ConfigError, shorten


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader whose mappings refuse a key they already hold."""


def _mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
    seen: dict[Any, int] = {}
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":
            continue  # keys merged in with `<<:` may be overridden on purpose
        key = loader.construct_object(key_node, deep=True)
        line = key_node.start_mark.line + 1
        try:
            first = seen.get(key)
        except TypeError:  # an unhashable key: the base constructor reports it as PyYAML does
            break
        if first is not None:
            raise ConfigError(f"key '{shorten(key, 60)}' appears twice (lines {first} and {line}); YAML would "
                              "keep only the last: merge the two into one", field=shorten(key, 60),
                              source=None if key_node.start_mark.name.startswith("<") else key_node.start_mark.name)
        seen[key] = line
    return loader.construct_mapping(node, deep=deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)


def load(text: str, source: str | Path | None = None) -> Any:
    """Parse `text` (read from `source`, named in errors) with duplicate keys refused."""
    loader = _StrictLoader(text)
    if source is not None:
        loader.name = str(source)
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()
