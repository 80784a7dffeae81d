"""The observation layout of the environment in the deploy contract's terms (`ufo_core.env.observations`
computes these observations; this says, for a runtime, which term sits where and how it is scaled)."""

from __future__ import annotations

from ufo_core.deploy.contract import ObservationKey, Observations, Segment
from ufo_core.env import observations as ob
from ufo_core.env.humanoid import HumanoidEnv


def observation_layout(env: HumanoidEnv) -> Observations:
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
