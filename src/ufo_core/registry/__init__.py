"""Plugin discovery (pluggy + entry points in the `ufo` group) and the typed registry behind it."""

from ufo_core.registry.hookspecs import hookimpl
from ufo_core.registry.manager import PluginRecord, Registry, get_registry

__all__ = ["PluginRecord", "Registry", "get_registry", "hookimpl"]
