"""Plugin discovery with real packages: built and pip-installed (into a target folder) during the test,
then listed by a real `ufo plugins` process."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import pytest

from ufo_core.motion.readers import CsvSource, NpzSource
from ufo_core.motion.sampler import FixedRatioSampler
from ufo_core.registry import PluginRecord, Registry, get_registry, hookimpl
from ufo_core.registry.conformance import contract_violations

GOOD = '''
from ufo_core.registry import hookimpl
from ufo_core.robot import JointSpec, KeyBodies, MjcfSource, RobotSpec


@hookimpl
def ufo_robots():
    spec = RobotSpec(name="toy-bot", mjcf=MjcfSource(path="/nonexistent/toy.xml"),
                     joints=[JointSpec(name="hinge", effort_limit=1.0, velocity_limit=1.0, armature=0.01)],
                     key_bodies=KeyBodies(root="base", torso="base", head="base", left_foot="base",
                                          right_foot="base", left_hand="base", right_hand="base"),
                     contact_bodies=["base"], standing_height=0.5)
    return [spec]
'''
# SystemExit is no Exception, and "[/usr/lib/...]" would be a closing tag to rich: neither may stop `ufo plugins`
BROKEN = "raise SystemExit('this plugin is broken on purpose [/usr/lib/libbroken.so]')\n"
TYPO = '''
from ufo_core.registry import hookimpl


@hookimpl
def ufo_robot():  # not a ufo hook
    return []
'''
CLASH = '''
from ufo_core.registry import hookimpl
from ufo_robots.g1 import g1_spec


@hookimpl
def ufo_robots():
    return [g1_spec()]  # 'g1' is already taken by ufo-robots
'''


def _package(root: Path, dist: str, module: str, body: str) -> Path:
    pkg = root / dist
    (pkg / module).mkdir(parents=True)
    (pkg / module / "__init__.py").write_text(body)
    (pkg / "pyproject.toml").write_text(textwrap.dedent(f"""
        [build-system]
        requires = ["setuptools>=68"]
        build-backend = "setuptools.build_meta"

        [project]
        name = "{dist}"
        version = "3.2.1"

        [project.entry-points.ufo]
        {dist} = "{module}"

        [tool.setuptools]
        packages = ["{module}"]
    """))
    return pkg


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("plugins")
    target = root / "site"
    packages = [_package(root, "ufo-toy", "ufo_toy", GOOD), _package(root, "ufo-broken", "ufo_broken", BROKEN),
                _package(root, "ufo-typo", "ufo_typo", TYPO), _package(root, "ufo-clash", "ufo_clash", CLASH)]
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--no-index", "--target", str(target), *map(str, packages)], check=True)
    return target


def _ufo(target: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(target), os.environ.get("PYTHONPATH", "")]),
           "COLUMNS": "200"}
    return subprocess.run([sys.executable, "-m", "ufo_core", *args], env=env, capture_output=True, text=True,
                          timeout=120)


def test_plugins_lists_distributions_and_reports_broken_ones(installed):
    result = _ufo(installed, "plugins")
    assert result.returncode == 0, result.stderr
    out = result.stdout
    assert "ufo-toy 3.2.1" in out and "robots: toy-bot" in out
    assert "ufo-broken 3.2.1" in out
    assert "import failed: SystemExit: this plugin is broken on purpose [/usr/lib/libbroken.so]" in out
    assert "ufo-typo" in out and "ufo_robot" in out and "BROKEN" in out
    # plugins load in entry-point name order, so ufo-clash takes 'g1' first and ufo-robots' copy is refused
    assert ("robot 'g1' is registered by both ufo-clash (entry point 'ufo-clash') and ufo-robots (entry point "
            "'ufo-robots'); the first one is kept") in out
    # the healthy plugins still load
    assert "motion sources: csv, npz, pkl" in out and "samplers: fixed-ratio" in out


def test_robot_lookup_through_a_third_party_plugin(installed):
    result = _ufo(installed, "robot", "show", "toy-bot", "--no-validate")
    assert result.returncode == 0, result.stderr
    assert "hinge" in result.stdout
    # its MJCF does not exist: validation fails with a clear message, not a traceback
    result = _ufo(installed, "robot", "show", "toy-bot")
    assert result.returncode == 2
    assert "MJCF not found" in result.stderr and "Traceback" not in result.stderr


def test_unknown_robot_names_the_known_ones():
    from ufo_core.errors import ConfigError

    with pytest.raises(ConfigError, match=r"known: .*g1"):
        get_registry().robot("no-such-robot")


def test_core_registers_through_its_own_entry_point():
    record = next(p for p in get_registry().plugins if p.name == "ufo-core")
    assert record.distribution == "ufo" and record.ok
    assert record.registered["motion_sources"] == ["csv", "npz", "pkl"]


def _plugin(**hooks) -> types.ModuleType:
    """A real plugin module whose hooks return the given lists."""
    module = types.ModuleType("ufo_inline_plugin")
    for hook, objects in hooks.items():
        setattr(module, hook, hookimpl(lambda objects=objects: objects))
    return module


def _record(name: str, dist: str) -> PluginRecord:
    return PluginRecord(name=name, module=f"{name}.plugin", distribution=dist, version="1.0")


def test_two_objects_of_one_name_in_one_plugin_are_an_error_not_a_crash():
    spec = get_registry().robot("g1")
    registry, record = Registry(), _record("twins", "ufo-twins")
    registry.add(_plugin(ufo_robots=[spec, spec.model_copy()]), record)
    assert record.registered == {"robots": ["g1"]}
    assert record.errors == ["robot 'g1' is registered twice by ufo-twins (entry point 'twins'); the first one is "
                             "kept, this one is skipped: uninstall one of them or give one another name"]


class HalfAgent:
    """An agent of the old, stringly typed surface: no typed prompts, no warm-up or export members."""

    name = "half"
    Config = None
    headline_metrics = ()

    @classmethod
    def presets(cls):
        return {}

    def rollout_latents(self, obs, episode_step): ...
    def act(self, obs, z, *, deterministic=True): ...
    def update(self, replay): ...
    def infer_z(self, task, data): ...
    def state_dict(self): ...
    def load_state_dict(self, state): ...


class Exploding:
    """A reader whose attributes raise when read."""

    @property
    def name(self) -> str:
        raise RuntimeError("boom")

    def __repr__(self) -> str:
        return "<Exploding>"


class NoProbabilities(FixedRatioSampler):
    name = "no-probabilities"
    probabilities = None  # shadowed: present, but not a method


def test_registration_checks_each_object_against_its_protocol():
    registry, record = Registry(), _record("partial", "ufo-partial")
    built = FixedRatioSampler([0], [1.0], seed=0)
    registry.add(_plugin(ufo_agents=[HalfAgent], ufo_samplers=[NoProbabilities, built],
                         ufo_motion_sources=[CsvSource(), NpzSource, Exploding()]), record)
    assert record.registered == {"motion_sources": ["csv"]}  # the one object that fits
    assert record.errors == [
        "agent 'half' refused: it lacks warmup_phases, infer_tracking, infer_goal, infer_reward, export_modules "
        "(the Agent protocol in ufo_core.protocols)",
        f"motion source 'npz' refused: it must be an instance, got {NpzSource!r}",
        "ufo_motion_sources returned <Exploding>, which could not be checked: RuntimeError: boom",
        "sampler 'no-probabilities' refused: it has probabilities but not as method(s) (the Sampler protocol in "
        "ufo_core.protocols)",
        f"sampler 'fixed-ratio' refused: it must be the class itself (the core builds it), got {built!r}"]
    # what the core and the installed plugins register fits its contract
    for kind, items in get_registry().items.items():
        for name, obj in items.items():
            assert contract_violations(kind, obj) == [], (kind, name)
