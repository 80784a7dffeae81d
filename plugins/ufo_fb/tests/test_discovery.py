"""The distribution is installed and discovered through the 'ufo' entry-point group without errors."""

import importlib.metadata as md

from ufo_core.registry.manager import Registry


def test_entry_point_is_discovered_and_clean():
    dist = md.distribution("ufo-fb")
    eps = [ep for ep in dist.entry_points if ep.group == "ufo"]
    assert [ep.value for ep in eps] == ["ufo_fb.plugin"]
    record = next(p for p in Registry.discover().plugins if p.distribution == "ufo-fb")
    assert record.ok, record.errors
    assert record.version == dist.version
