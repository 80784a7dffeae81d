"""RobotSpec validation: every broken field is refused with an error that names it."""

from pathlib import Path

import pytest
from ufo_robots.g1 import g1_spec

from ufo_core.errors import ConfigError
from ufo_core.robot import ExtendedBody, RobotSpec
from ufo_core.robot.model import RobotModel


def _edit(**changes) -> RobotSpec:
    return g1_spec().model_copy(update=changes)


def _joints(index: int, **changes):
    joints = list(g1_spec().joints)
    joints[index] = joints[index].model_copy(update=changes)
    return joints


@pytest.mark.parametrize(("spec", "field", "words"), [
    (lambda: _edit(joints=_joints(3, name="left_knee")), "joints[3].name", "not in the MJCF"),
    (lambda: _edit(joints=_joints(3, default_pos=5.0)), "joints[3].default_pos", "outside"),
    (lambda: _edit(joints=_joints(0, lower=-10.0, upper=10.0)), "joints[0].lower/upper", "exceed the MJCF range"),
    (lambda: _edit(key_bodies=g1_spec().key_bodies.model_copy(update={"left_foot": "left_foot_link"})),
     "key_bodies.left_foot", "neither an MJCF body"),
    (lambda: _edit(key_bodies=g1_spec().key_bodies.model_copy(update={"root": "torso_link"})),
     "key_bodies.root", "free joint's body"),
    (lambda: _edit(contact_bodies=["left_sole"]), "contact_bodies", "not a body"),
    (lambda: _edit(extended_bodies=[ExtendedBody(name="head_link", parent="neck", offset=[0, 0, 0.3])]),
     "extended_bodies", "parent 'neck'"),
    (lambda: _edit(extended_bodies=[ExtendedBody(name="pelvis", parent="torso_link", offset=[0, 0, 0.3])]),
     "extended_bodies", "already a body"),
    (lambda: _edit(root_joint="base"), "root_joint", "free joint is"),
])
def test_model_validation_names_the_field(spec, field, words):
    with pytest.raises(ConfigError) as info:
        RobotModel.load(spec())
    assert info.value.field == field
    assert words in str(info.value)


@pytest.mark.parametrize(("change", "field", "words"), [
    ({"joints": [{"name": "a", "effort_limit": 1, "velocity_limit": 1, "armature": 0.0}]}, "joints.0",
     "zero stiffness"),
    ({"joints": [{"name": "a", "effort_limit": -1, "velocity_limit": 1, "armature": 0.1}]}, "joints.0.effort_limit",
     "greater than 0"),
    ({"joints": [{"name": "a", "effort_limit": 1, "velocity_limit": 1, "armature": 0.1, "lower": 1, "upper": 0}]},
     "joints.0", "below upper"),
    ({"joint_aliases": {"knee": "no_such_joint"}}, None, "not one of the joints"),
    ({"name": "G1 Robot"}, "name", "pattern"),
    ({"unknown_key": 1}, "unknown_key", "unknown key"),
    ({"standing_height": "tall"}, "standing_height", "number"),
])
def test_data_validation_names_the_field(change, field, words):
    data = {**g1_spec().model_dump(mode="json"), **change}
    with pytest.raises(ConfigError) as info:
        RobotSpec.from_data(data, source="g1.yaml")
    assert words in str(info.value) and "g1.yaml" in str(info.value)
    if field:
        assert info.value.field == field


def test_duplicate_joints_refused():
    joints = [j.model_dump() for j in g1_spec().joints]
    with pytest.raises(ConfigError, match="duplicate joint names"):
        RobotSpec.from_data({**g1_spec().model_dump(mode="json"), "joints": joints + joints[:1]})


def test_yaml_round_trip(tmp_path: Path):
    path = g1_spec().dump(tmp_path / "g1.yaml")
    again = RobotSpec.load(path)
    assert again == g1_spec()
    assert (again.kp == g1_spec().kp).all()


def test_missing_mjcf_lists_what_was_tried(monkeypatch):
    monkeypatch.setenv("UFO_G1_MJCF", "/nowhere/g1.xml")
    spec = g1_spec().model_copy(update={"mjcf": g1_spec().mjcf.model_copy(update={"package": "no_such_pkg"})})
    with pytest.raises(ConfigError) as info:
        spec.mjcf.resolve()
    message = str(info.value)
    assert "/nowhere/g1.xml" in message and "no_such_pkg" in message and "pip install" in message


def test_env_var_overrides_the_packaged_model(monkeypatch):
    packaged = g1_spec().mjcf.resolve()
    monkeypatch.setenv("UFO_G1_MJCF", str(packaged))
    assert g1_spec().mjcf.resolve() == packaged


def test_aliases_and_case_folding():
    spec = g1_spec().model_copy(update={"joint_aliases": {"L_KNEE": "left_knee_joint"}})
    assert spec.canonical_joint_name("L_KNEE") == "left_knee_joint"
    assert spec.canonical_joint_name("Left_Knee") == "left_knee_joint"
    assert spec.canonical_joint_name("left_knee_joint") == "left_knee_joint"
    assert spec.canonical_joint_name("tail") is None
