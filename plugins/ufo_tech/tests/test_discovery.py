"""The distribution is installed and discovered through the 'ufo' entry-point group without errors, and it
registers the TeCH agent."""

import importlib.metadata as md

from ufo_core.registry.manager import Registry


def test_entry_point_is_discovered_and_clean():
    dist = md.distribution("ufo-tech")
    eps = [ep for ep in dist.entry_points if ep.group == "ufo"]
    assert [ep.value for ep in eps] == ["ufo_tech.plugin"]
    registry = Registry.discover()
    record = next(p for p in registry.plugins if p.distribution == "ufo-tech")
    assert record.ok, record.errors
    assert record.version == dist.version
    assert record.registered == {"agents": ["tech"]}
    assert registry.agent("tech").name == "tech"
