"""Strict pydantic base model and YAML/JSON helpers shared by every config in ufo.

Configs reject unknown keys and silent type coercion so that a typo in a YAML file is an error, not a
default that quietly wins.
"""

from __future__ import annotations

import difflib
import json
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from ufo_core import strict_yaml
from ufo_core.atomic import atomic_output
from ufo_core.errors import ConfigError

M = TypeVar("M", bound="StrictModel")


class StrictModel(BaseModel):
    """Base of all ufo configs: unknown keys are errors, values are not coerced across types."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    @classmethod
    def from_data(cls: type[M], data: Any, *, source: str | Path | None = None) -> M:
        """Validate plain data (from YAML/JSON); errors name the source and the field."""
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise config_error_from(exc, source, model=cls) from None

    @classmethod
    def load(cls: type[M], path: str | Path) -> M:
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ConfigError(f"cannot read file: {exc.strerror}", source=path) from None
        try:
            data = json.loads(text) if path.suffix == ".json" else strict_yaml.load(text, path)
        except (yaml.YAMLError, json.JSONDecodeError) as exc:
            raise ConfigError(f"not valid YAML/JSON: {exc}", source=path) from None
        return cls.from_data(data, source=path)

    def dump(self, path: str | Path) -> Path:
        """Write as YAML (or JSON for a .json path), atomically."""
        path = Path(path)
        data = self.model_dump(mode="json")
        text = json.dumps(data, indent=2) if path.suffix == ".json" else yaml.safe_dump(data, sort_keys=False)
        atomic_write_text(path, text)
        return path


def config_error_from(exc: ValidationError, source: str | Path | None,
                      model: type[BaseModel] | None = None) -> ConfigError:
    """The first error of `exc` as a ConfigError naming the source and the field. An unknown key comes first
    (a typo is the likeliest cause of the others) and, given the `model` validated, names the valid keys
    nearest to it and the fix."""
    errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
    first = errors[0]
    field = ".".join(str(p) for p in first["loc"]) or None
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    message = first["msg"]
    if first["type"] == "extra_forbidden" and model is not None and first["loc"]:
        where = _model_at(model, first["loc"][:-1])
        if where is not None:
            message = unknown_key_message(str(first["loc"][-1]), list(where.model_fields))
    return ConfigError(f"{message}{more}", field=field, source=source)


def unknown_key_message(key: str, valid: list[str]) -> str:
    """'unknown key' with the valid keys nearest to `key` (difflib) and the fix, then all of them."""
    near = difflib.get_close_matches(key, valid, n=3, cutoff=0.6)
    hint = (f"did you mean {' or '.join(repr(k) for k in near)}? Rename it" if near
            else "remove it or use one of the valid keys")
    return f"unknown key '{key}': {hint} (valid keys here: {', '.join(valid)})"


def _model_at(model: type[BaseModel], path: tuple[int | str, ...]) -> type[BaseModel] | None:
    """The nested model that `path` (field names from `model`) leads to, or None past a list or dict."""
    for part in path:
        field = model.model_fields.get(str(part))
        if field is None:
            return None
        nested = [a for a in (field.annotation, *typing.get_args(field.annotation))
                  if isinstance(a, type) and issubclass(a, BaseModel)]
        if not nested:
            return None
        model = nested[0]
    return model


def atomic_write_text(path: Path, text: str) -> None:
    with atomic_output(path) as tmp:
        tmp.write_text(text)
