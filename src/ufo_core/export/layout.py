"""The observation layout of the environment in the deploy contract's terms (`ufo_core.env.observations`
computes these observations; this says, for a runtime, which term sits where and how it is scaled), and
`EnvLayout`, an environment's shape without the environment."""

from __future__ import annotations

from dataclasses import dataclass

from ufo_core.deploy.contract import ObservationKey, Observations, Segment
from ufo_core.env import observations as ob
from ufo_core.env.config import EnvConfig
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.robot.model import RobotModel
from ufo_core.robot.spec import RobotSpec


@dataclass(frozen=True)
class EnvLayout:
    """What an agent's networks and their export read of a `HumanoidEnv` (the robot, the settings, the
    observation and auxiliary widths), without one: building the environment fits the training colliders and
    compiles its simulation model, seconds that `ufo export` would spend on a simulation it never steps. It
    has no motions, so an agent built on it has no expert windows."""

    robot: RobotModel  # the robot as compiled from its MJCF: the same bodies as the training model's
    cfg: EnvConfig

    @property
    def motions(self) -> None:
        """`HumanoidEnv.motions`: none here."""
        return None

    @property
    def spec(self) -> RobotSpec:
        return self.robot.spec

    # the environment's own properties (they read only `spec`, `cfg` and `robot`), so the two cannot disagree
    observation_dims = HumanoidEnv.observation_dims
    aux_names = HumanoidEnv.aux_names


def observation_layout(env: HumanoidEnv | EnvLayout) -> Observations:
    """Every observation key of `env` as segments of terms. Checked against the environment's own widths, so
    an observation change that this table does not follow fails the export instead of shipping a wrong
    contract."""
    n, h = env.spec.num_joints, env.cfg.history_length
    bodies = tuple(env.robot.body_names)
    b = len(bodies)
    per_frame = {"actions": n, "base_ang_vel": 3, "dof_pos": n, "dof_vel": n, "projected_gravity": 3}
    scale = {"base_ang_vel": ob.ANG_VEL_SCALE}
    segments = {
        "state": (Segment("dof_pos", n), Segment("dof_vel", n), Segment("projected_gravity", 3),
                  Segment("base_ang_vel", 3, scale=ob.ANG_VEL_SCALE)),
        "last_action": (Segment("actions", n),),
        "history_actor": tuple(Segment(k, per_frame[k], frames=h, scale=scale.get(k, 1.0))
                               for k in ob.HISTORY_KEYS) if h else (),
        "privileged_state": (Segment("root_height", 1), Segment("body_pos", 3 * (b - 1)),
                             Segment("body_axes", 6 * b), Segment("body_lin_vel", 3 * b),
                             Segment("body_ang_vel", 3 * b)),
    }
    dims = env.observation_dims
    keys = {k: ObservationKey(dim=sum(s.size * s.frames for s in segs), segments=segs) for k, segs in segments.items()}
    widths = {k: v.dim for k, v in keys.items()}
    if widths != dims:
        raise RuntimeError(f"the export's observation layout {widths} no longer matches the environment's {dims}: "
                           "update ufo_core.export.layout with the observation change")
    return Observations(keys=keys, history_length=h, bodies=bodies)
