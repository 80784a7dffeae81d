"""Load every plugin of the `ufo` entry-point group and index what it registers.

Plugins load in entry-point name order; on a name clash the first one keeps the name.
Loading is per plugin: one that fails to import (any exception, SystemExit included; only KeyboardInterrupt
goes through), implements an unknown hook, raises from a hook, registers something that does not fit its
contract (`ufo_core.registry.conformance`) or a name already taken is recorded with its error and the others
still load. That is why this walks the entry points itself instead of calling pluggy's
`load_setuptools_entrypoints`, which stops at the first failure.
"""

from __future__ import annotations

import importlib.metadata as md
import traceback
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import pluggy

from ufo_core.errors import ConfigError, MotionDataError
from ufo_core.registry import hookspecs
from ufo_core.registry.conformance import contract_violations

ENTRY_POINT_GROUP = "ufo"
KINDS = {"agents": "ufo_agents", "robots": "ufo_robots", "motion_sources": "ufo_motion_sources",
         "samplers": "ufo_samplers"}


@dataclass
class PluginRecord:
    """One entry point: where it comes from, what it registered, and why it failed if it did."""

    name: str
    module: str
    distribution: str
    version: str
    registered: dict[str, list[str]] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.errors


class Registry:
    """What all plugins registered, by kind and name."""

    def __init__(self) -> None:
        self.plugins: list[PluginRecord] = []
        self.items: dict[str, dict[str, Any]] = {kind: {} for kind in KINDS}
        self._owners: dict[str, dict[str, PluginRecord]] = {kind: {} for kind in KINDS}
        self._pm = pluggy.PluginManager(hookspecs.PROJECT)
        self._pm.add_hookspecs(hookspecs)

    @classmethod
    def discover(cls) -> Registry:
        registry = cls()
        for ep in sorted(md.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
            dist = ep.dist
            record = PluginRecord(name=ep.name, module=ep.value,
                                  distribution=dist.metadata["Name"] if dist else "?",
                                  version=dist.version if dist else "?")
            try:
                module = ep.load()
            except KeyboardInterrupt:
                raise
            except BaseException as exc:  # a broken plugin (even one calling sys.exit) must not take the others down
                record.errors.append(f"import failed: {type(exc).__name__}: {exc}")
            else:
                registry.add(module, record)
            registry.plugins.append(record)
        return registry

    def add(self, module: Any, record: PluginRecord) -> None:
        """Register one plugin module and collect what each of its hooks returns."""
        try:
            self._pm.register(module, name=record.name)
            self._pm.check_pending()
        except pluggy.PluginValidationError as exc:
            record.errors.append(f"invalid hook implementation: {exc}")
            if self._pm.is_registered(module):
                self._pm.unregister(module)
            return
        for kind, hook_name in KINDS.items():
            for impl in getattr(self._pm.hook, hook_name).get_hookimpls():
                if impl.plugin_name != record.name:
                    continue
                try:
                    objects = list(impl.function() or [])
                except KeyboardInterrupt:
                    raise
                except BaseException as exc:
                    record.errors.append(f"{hook_name} raised {type(exc).__name__}: {exc}\n"
                                         f"{traceback.format_exc(limit=-1)}")
                    continue
                for obj in objects:
                    try:
                        self._register(kind, hook_name, obj, record)
                    except Exception as exc:  # an object whose attributes raise when the check reads them
                        record.errors.append(f"{hook_name} returned {obj!r}, which could not be checked: "
                                             f"{type(exc).__name__}: {exc}")

    def _register(self, kind: str, hook_name: str, obj: Any, record: PluginRecord) -> None:
        """Index one object a hook returned, or record on `record` why it was refused."""
        label = kind[:-1].replace("_", " ")
        name = getattr(obj, "name", None)
        if not isinstance(name, str) or not name:
            record.errors.append(f"{hook_name} returned {obj!r} without a string `name`")
            return
        if problems := contract_violations(kind, obj):
            record.errors.append(f"{label} '{name}' refused: it {'; it '.join(problems)}")
            return
        owner = self._owners[kind].get(name)
        if owner is not None:
            first = f"{owner.distribution} (entry point '{owner.name}')"
            here = f"{record.distribution} (entry point '{record.name}')"
            where = f"twice by {here}" if owner is record else f"by both {first} and {here}"
            record.errors.append(f"{label} '{name}' is registered {where}; the first one is kept, this one is "
                                 "skipped: uninstall one of them or give one another name")
            return
        self.items[kind][name] = obj
        self._owners[kind][name] = record
        record.registered.setdefault(kind, []).append(name)

    def get(self, kind: str, name: str) -> Any:
        try:
            return self.items[kind][name]
        except KeyError:
            known = ", ".join(sorted(self.items[kind])) or "none"
            hint = " Install a plugin that provides it (see `ufo plugins`)."
            raise ConfigError(f"no {kind[:-1].replace('_', ' ')} named '{name}' (known: {known}).{hint}",
                              field=kind[:-1]) from None

    def robot(self, name: str):
        return self.get("robots", name)

    def agent(self, name: str):
        return self.get("agents", name)

    def sampler(self, name: str):
        return self.get("samplers", name)

    def motion_source_for(self, path, fmt: str | None = None):
        """The reader for a file: by explicit format name, else by suffix."""
        if fmt and fmt != "auto":
            return self.get("motion_sources", fmt)
        suffix = str(path).lower()
        for source in self.items["motion_sources"].values():
            if any(suffix.endswith(s) for s in source.suffixes):
                return source
        known = sorted({s for src in self.items["motion_sources"].values() for s in src.suffixes})
        raise MotionDataError(path, f"unknown motion format (suffix); readable suffixes: {known}. "
                                    "Convert the file or install a plugin that reads it.")


@cache
def get_registry() -> Registry:
    """The process-wide registry, discovered once."""
    return Registry.discover()
