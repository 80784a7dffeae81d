"""What training and evaluation both assemble from the registry: the device, the robot, its motions and the
environment over them. It sits below `train` and `eval` (each imports it, it imports neither), so that a caller
loads only what it asks for: `ufo export` needs the robot but no motion library, `ufo eval` needs the motions
too, `ufo train` the environment over them."""

from __future__ import annotations

from pathlib import Path

import torch

from ufo_core.env.config import EnvConfig
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.errors import ConfigError
from ufo_core.motion.cache import MotionCache
from ufo_core.motion.library import MotionLibrary
from ufo_core.motion.manifest import Manifest
from ufo_core.registry import get_registry
from ufo_core.robot.model import RobotModel


def resolve_device(name: str) -> torch.device:
    """`train.device` or `--device`: "auto" is the GPU when CUDA has one, else the CPU. A CUDA device this
    machine lacks is a ConfigError, not a traceback from the first tensor put on it."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ConfigError(f"'{name}' is not a device: use auto, cpu, cuda or cuda:N", field="train.device") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"'{name}': this machine has no usable CUDA GPU; use cpu (or auto)", field="train.device")
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        raise ConfigError(f"'{name}': this machine has {torch.cuda.device_count()} CUDA GPU(s), numbered from 0",
                          field="train.device")
    return device


def load_robot(robot_name: str) -> RobotModel:
    """The registered robot, its MJCF compiled and the spec validated against it."""
    return RobotModel.load(get_registry().robot(robot_name))


def load_motions(robot: RobotModel, data: str | None, control_hz: float, *, robot_name: str) -> MotionLibrary:
    """The manifest's motions for `robot` at the control rate, or the robot's embedded synthetic motions (solved
    by inverse kinematics, so seconds of work) when `data` is None. `robot_name`: the name the run asked for."""
    if data is None:
        return MotionLibrary.synthetic(robot, control_hz)
    spec, base = Manifest.read(Path(data))
    if spec.robot not in (robot_name, robot.spec.name):  # its clips are in another robot's joint order
        raise ConfigError(
            f"the manifest is for robot '{spec.robot}', and this run trains '{robot_name}': train "
            f"with --robot {spec.robot}, or import the data for {robot_name} (`ufo data import "
            f"--robot {robot_name}`, or `ufo data retarget` from {spec.robot})",
            field="robot",
            source=data,
        )
    return MotionLibrary.from_manifest(spec, base, robot, cache=MotionCache())


def build_env(robot_name: str, data: str | None, env: EnvConfig) -> HumanoidEnv:
    """The training environment: the robot, its motions (resets and reference observations) and `env`."""
    robot = load_robot(robot_name)
    return HumanoidEnv(robot, env, load_motions(robot, data, env.control_hz, robot_name=robot_name))
