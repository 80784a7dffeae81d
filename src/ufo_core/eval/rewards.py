"""Reward functions over TaskState: the built-in tasks of zero-shot reward evaluation, and users' own.

A reward is any callable `fn(state: TaskState) -> Tensor (N,)`. Every built-in is a product of factors in
[0, 1] shaped with `tolerance` (1 inside a band, falling off over a margin), so its value is in [0, 1] too;
the factors are public so that a user's reward can reuse them.

Size. A task has to mean the same for a 1.3 m G1 and a much smaller K1, so heights are fractions of the
robot's own standing root height h (`TaskState.standing_height`). Names keep the reference's numbers: a
speed in a name is in m/s and a yaw rate in rad/s *for a robot of standing height REFERENCE_HEIGHT* (G1's
0.785 m). Other robots get the dynamically similar target (equal Froude number v²/(g·h)): speeds scale
with √(h / REFERENCE_HEIGHT) and rates with its inverse, so K1 (h = 0.54 m) walks "0.7" at 0.58 m/s.

Shoulders are not key bodies; their height is estimated as root_z + SHOULDER_FRACTION·(head_z − root_z),
which is within 1 cm of the shoulder joints of G1 and K1 standing.
"""

from __future__ import annotations

import difflib
import importlib
import math
from collections.abc import Callable
from typing import Literal

import torch

from ufo_core.errors import UfoError
from ufo_core.eval.task_state import TaskState

RewardFn = Callable[[TaskState], torch.Tensor]
Sigmoid = Literal["gaussian", "long_tail", "linear", "quadratic", "cosine"]
ArmLevel = Literal["down", "shoulder", "head"]

#: Standing root height (m) of the robot that the speeds and rates in reward names are given for (G1).
REFERENCE_HEIGHT = 0.785
#: Shoulder height between root and head, as a fraction of the root-to-head height (G1 0.74, K1 0.75).
SHOULDER_FRACTION = 0.75
#: The root is "standing" at or above this fraction of the standing height.
STAND_FRACTION = 0.8
#: A jump lifts the root by at least this fraction of the standing height.
JUMP_FRACTION = 0.1
GRAVITY = 9.81
_EPS = 1e-6


class RewardError(UfoError):
    """A reward could not be loaded, or returned something that is not one finite value per state."""


# ---------------------------------------------------------------------------------------------- shaping


def tolerance(x: torch.Tensor, bounds: tuple[float, float] = (0.0, 0.0), margin: float = 0.0,
              sigmoid: Sigmoid = "gaussian", value_at_margin: float = 0.1) -> torch.Tensor:
    """1 where lower ≤ x ≤ upper (bounds may be ±inf); outside, a function of the normalised distance
    d = (distance to the nearer bound) / margin that falls from 1 at d = 0 to `value_at_margin` (v) at d = 1:

        gaussian   exp(−(d·s)²/2),                    s = √(−2 ln v)
        long_tail  1 / (1 + (d·s)²),                   s = √(1/v − 1)
        linear     max(0, 1 − d·s),                    s = 1 − v
        quadratic  max(0, 1 − (d·s)²),                 s = √(1 − v)
        cosine     (1 + cos(π·d·s))/2 if d·s < 1 else 0, s = arccos(2v − 1)/π

    With margin 0 it is the indicator of the bounds. Gaussian and long-tail need 0 < v < 1 (they never reach
    0); the others take 0 ≤ v < 1 and are 0 from d = 1/s on.
    """
    lower, upper = bounds
    if not lower <= upper:
        raise ValueError(f"tolerance bounds must be ordered, got {bounds}")
    if margin < 0:
        raise ValueError(f"tolerance margin must be non-negative, got {margin}")
    inside = (x >= lower) & (x <= upper)
    if margin == 0:
        return inside.to(x.dtype)
    if sigmoid not in _SIGMOIDS:
        raise ValueError(f"unknown sigmoid '{sigmoid}'; choose from {sorted(_SIGMOIDS)}")
    lowest_ok = value_at_margin > 0.0 if sigmoid in ("gaussian", "long_tail") else value_at_margin >= 0.0
    if not (lowest_ok and value_at_margin < 1.0):
        raise ValueError(f"value_at_margin {value_at_margin} is out of range for the {sigmoid} sigmoid")
    d = torch.where(x < lower, lower - x, x - upper).clamp(min=0.0) / margin
    return torch.where(inside, torch.ones_like(x), _SIGMOIDS[sigmoid](d, value_at_margin))


def _gaussian(d: torch.Tensor, v: float) -> torch.Tensor:
    return torch.exp(-0.5 * (d * math.sqrt(-2.0 * math.log(v))) ** 2)


def _long_tail(d: torch.Tensor, v: float) -> torch.Tensor:
    return 1.0 / (1.0 + (d * math.sqrt(1.0 / v - 1.0)) ** 2)


def _linear(d: torch.Tensor, v: float) -> torch.Tensor:
    return (1.0 - d * (1.0 - v)).clamp(min=0.0)


def _quadratic(d: torch.Tensor, v: float) -> torch.Tensor:
    return (1.0 - d**2 * (1.0 - v)).clamp(min=0.0)


def _cosine(d: torch.Tensor, v: float) -> torch.Tensor:
    ds = d * math.acos(2.0 * v - 1.0) / math.pi
    return torch.where(ds < 1.0, 0.5 * (1.0 + torch.cos(math.pi * ds)), torch.zeros_like(ds))


_SIGMOIDS: dict[str, Callable[[torch.Tensor, float], torch.Tensor]] = {
    "gaussian": _gaussian, "long_tail": _long_tail, "linear": _linear, "quadratic": _quadratic, "cosine": _cosine}


def speed_scale(standing_height: float) -> float:
    """√(h / REFERENCE_HEIGHT): multiply a named speed by it (divide a named rate) for a robot of height h."""
    return math.sqrt(standing_height / REFERENCE_HEIGHT)


# ---------------------------------------------------------------------------------------------- factors


def standing(state: TaskState, fraction: float = STAND_FRACTION) -> torch.Tensor:
    """tol(root_z, [f·h, ∞), margin f·h, linear, 0.01): 1 with the root at least f·h high, ≈ root_z/(f·h)
    below."""
    fh = fraction * state.standing_height
    return tolerance(state.root_pos[:, 2], (fh, math.inf), fh, "linear", 0.01)


def upright(state: TaskState) -> torch.Tensor:
    """tol(torso_up_z, [0.95, ∞), margin 1.5, linear, 0): 1 within 18° of vertical, 0 past 123°."""
    return tolerance(state.torso_up[:, 2], (0.95, math.inf), 1.5, "linear", 0.0)


def still(state: TaskState, speed_margin: float = 0.2, rate_margin: float = 0.2) -> torch.Tensor:
    """tol(‖ċ_xy‖, margin k·m_v, gaussian, 0.1) · tol(‖ω_root‖, margin m_ω/k, gaussian, 0.1), k = speed_scale:
    no horizontal centre-of-mass motion and no rotation of the root."""
    k = speed_scale(state.standing_height)
    return (tolerance(state.com_lin_vel[:, :2].norm(dim=-1), margin=k * speed_margin)
            * tolerance(state.root_ang_vel.norm(dim=-1), margin=rate_margin / k))


def moving(state: TaskState, angle_deg: float, speed: float) -> torch.Tensor:
    """Centre-of-mass velocity v (horizontal) toward the heading turned by θ = angle_deg at speed
    s = speed·speed_scale: (5·tol(‖v‖, [0.9s, 1.1s], margin s/2, gaussian, 0.5) + 1)/6 · (1 + cos∠(v, d_θ))/2."""
    heading = state.heading + math.radians(angle_deg)
    return moving_along(state, torch.stack([torch.cos(heading), torch.sin(heading)], dim=-1), speed)


def moving_along(state: TaskState, direction_xy: torch.Tensor, speed: float) -> torch.Tensor:
    """As `moving`, toward the world direction `direction_xy` (N, 2), which need not be unit length."""
    s = speed * speed_scale(state.standing_height)
    v = state.com_lin_vel[:, :2]
    norm = v.norm(dim=-1)
    d = direction_xy / direction_xy.norm(dim=-1, keepdim=True).clamp(min=_EPS)
    cos = (v * d).sum(-1) / norm.clamp(min=_EPS)
    return (5.0 * tolerance(norm, (0.9 * s, 1.1 * s), 0.5 * s, "gaussian", 0.5) + 1.0) / 6.0 * (1.0 + cos) / 2.0


def arm(state: TaskState, side: Literal["left", "right"], level: ArmLevel) -> torch.Tensor:
    """(4·f + 1)/5 for the hand of `side` (never 0, so the other factors still shape the reward), with y the
    hand height and shoulder_z = root_z + 0.75·(head_z − root_z):
    down:     f = tol(y − shoulder_z, (−∞, −0.15h], margin 0.15h, linear, 0)
    shoulder: f = tol(y − shoulder_z, [−0.05h, 0.1h], margin 0.15h, linear, 0)
    head:     f = tol(y − head_z, [0, ∞), margin 0.25h, linear, 0)."""
    h = state.standing_height
    hand, root, head = (state.bodies[r][:, 2] for r in (f"{side}_hand", "root", "head"))
    shoulder = root + SHOULDER_FRACTION * (head - root)
    if level == "down":
        f = tolerance(hand - shoulder, (-math.inf, -0.15 * h), 0.15 * h, "linear", 0.0)
    elif level == "shoulder":
        f = tolerance(hand - shoulder, (-0.05 * h, 0.1 * h), 0.15 * h, "linear", 0.0)
    elif level == "head":
        f = tolerance(hand - head, (0.0, math.inf), 0.25 * h, "linear", 0.0)
    else:
        raise ValueError(f"unknown arm level '{level}'; choose down, shoulder or head")
    return (4.0 * f + 1.0) / 5.0


def feet_down(state: TaskState) -> torch.Tensor:
    """tol(max(left_foot_z, right_foot_z), (−∞, 0.1h], margin 0.1h, linear, 0): both feet on the ground (a
    standing foot's origin is ≈ 0.05h high)."""
    h = state.standing_height
    top = torch.maximum(state.bodies["left_foot"][:, 2], state.bodies["right_foot"][:, 2])
    return tolerance(top, (-math.inf, 0.1 * h), 0.1 * h, "linear", 0.0)


def _root_in(state: TaskState, low: float, high: float, margin: float) -> torch.Tensor:
    """tol(root_z, [low·h, high·h], margin·h, gaussian, 0.1)."""
    h = state.standing_height
    return tolerance(state.root_pos[:, 2], (low * h, high * h), margin * h, "gaussian", 0.1)


# ---------------------------------------------------------------------------------------------- tasks


def stand_still(state: TaskState) -> torch.Tensor:
    """standing · upright · still."""
    return standing(state) * upright(state) * still(state)


def sit_on_ground(state: TaskState) -> torch.Tensor:
    """upright · still(0.5) · tol(root_z, [0, 0.2h], margin 0.4h, gaussian, 0.1): seated, torso up."""
    return upright(state) * still(state, 0.5) * _root_in(state, 0.0, 0.2, 0.4)


def lie_on_back(state: TaskState) -> torch.Tensor:
    """tol(root_z, [0, 0.25h], margin 0.3h, gaussian, 0.1) · tol(torso_forward_z, [0.9, ∞), margin 0.9, linear,
    0) · still(0.5): low, chest facing the sky."""
    return (_root_in(state, 0.0, 0.25, 0.3) * tolerance(state.torso_forward[:, 2], (0.9, math.inf), 0.9, "linear", 0.0)
            * still(state, 0.5))


def lie_on_front(state: TaskState) -> torch.Tensor:
    """tol(root_z, [0, 0.25h], margin 0.3h, gaussian, 0.1) · tol(−torso_forward_z, [0.9, ∞), margin 0.9, linear,
    0) · still(0.5): low, chest facing the ground."""
    return (_root_in(state, 0.0, 0.25, 0.3) * tolerance(-state.torso_forward[:, 2], (0.9, math.inf), 0.9, "linear",
                                                        0.0) * still(state, 0.5))


def lie_down(state: TaskState) -> torch.Tensor:
    """tol(root_z, [0, 0.25h], margin 0.3h, gaussian, 0.1) · tol(|torso_up_z|, [0, 0.3], margin 0.7, linear, 0)
    · still(0.5): low with the torso horizontal, on any side."""
    return (_root_in(state, 0.0, 0.25, 0.3) * tolerance(state.torso_up[:, 2].abs(), (0.0, 0.3), 0.7, "linear", 0.0)
            * still(state, 0.5))


def jump(state: TaskState) -> torch.Tensor:
    """upright · (high + rising)/2 with j = 0.1: high = tol(root_z, [(1 + j)h, ∞), margin j·h, linear, 0),
    rising = tol(ċ_z, [u, ∞), margin u, linear, 0), u = √(2g·j·h) the take-off speed that lifts the centre of
    mass by j·h. Standing scores 0."""
    h = state.standing_height
    u = math.sqrt(2.0 * GRAVITY * JUMP_FRACTION * h)
    high = tolerance(state.root_pos[:, 2], ((1.0 + JUMP_FRACTION) * h, math.inf), JUMP_FRACTION * h, "linear", 0.0)
    rising = tolerance(state.com_lin_vel[:, 2], (u, math.inf), u, "linear", 0.0)
    return upright(state) * (high + rising) / 2.0


def bow(state: TaskState) -> torch.Tensor:
    """standing · feet_down · still · tol(−torso_forward_z, [0.7, ∞), margin 0.5, linear, 0): hips up, torso
    pitched forward by 45° or more."""
    return (standing(state) * feet_down(state) * still(state)
            * tolerance(-state.torso_forward[:, 2], (0.7, math.inf), 0.5, "linear", 0.0))


def _move_ego(angle: int, speed: float) -> RewardFn:
    def reward(state: TaskState) -> torch.Tensor:
        return standing(state) * upright(state) * moving(state, angle, speed)

    return _named(reward, f"standing · upright · moving({angle}°, {speed:g}): walk at {speed:g} m/s (G1 scale) "
                          f"toward {angle}° from the heading (egocentric, counter-clockwise).")


def _rotate(sign: int, rate: float) -> RewardFn:
    def reward(state: TaskState) -> torch.Tensor:
        w = rate / speed_scale(state.standing_height)
        spin = tolerance(sign * state.root_ang_vel[:, 2], (w, 2.0 * w), 0.5 * w, "linear", 0.0)
        return standing(state) * upright(state) * spin

    side = "left (counter-clockwise)" if sign > 0 else "right (clockwise)"
    return _named(reward, f"standing · upright · tol({'+' if sign > 0 else '−'}ω_z, [w, 2w], margin w/2, linear, 0),"
                          f" w = {rate:g} rad/s (G1 scale) / speed_scale: turn {side} about the vertical.")


def _crouch(low: float, high: float) -> RewardFn:
    def reward(state: TaskState) -> torch.Tensor:
        return upright(state) * still(state, 0.5) * feet_down(state) * _root_in(state, low, high, 0.2)

    return _named(reward, f"upright · still(0.5) · feet_down · tol(root_z, [{low:g}h, {high:g}h], margin 0.2h, "
                          "gaussian, 0.1): squat on both feet, torso up.")


def _raise_arms(left: ArmLevel, right: ArmLevel) -> RewardFn:
    def reward(state: TaskState) -> torch.Tensor:
        return stand_still(state) * arm(state, "left", left) * arm(state, "right", right)

    return _named(reward, f"stand_still · arm(left, {left}) · arm(right, {right}).")


def _move_arms(angle: int, speed: float, level: ArmLevel) -> RewardFn:
    def reward(state: TaskState) -> torch.Tensor:
        return (standing(state) * upright(state) * moving(state, angle, speed) * arm(state, "left", level)
                * arm(state, "right", level))

    return _named(reward, f"standing · upright · moving({angle}°, {speed:g}) · arm(left, {level}) · "
                          f"arm(right, {level}): walk with both hands at {level} height.")


def _move_crouched(angle: int, speed: float) -> RewardFn:
    def reward(state: TaskState) -> torch.Tensor:
        return upright(state) * _root_in(state, 0.5, 0.7, 0.2) * moving(state, angle, speed)

    return _named(reward, f"upright · tol(root_z, [0.5h, 0.7h], margin 0.2h, gaussian, 0.1) · moving({angle}°, "
                          f"{speed:g}): walk with bent knees.")


def _crawl(speed: float) -> RewardFn:
    def reward(state: TaskState) -> torch.Tensor:
        h = state.standing_height
        top = torch.maximum(state.root_pos[:, 2], state.bodies["head"][:, 2])
        low = tolerance(top, (-math.inf, 0.55 * h), 0.3 * h, "gaussian", 0.1)
        prone = tolerance(-state.torso_forward[:, 2], (0.7, math.inf), 0.7, "linear", 0.0)
        return low * prone * moving_along(state, state.torso_up[:, :2], speed)

    return _named(reward, f"tol(max(root_z, head_z), (−∞, 0.55h], margin 0.3h, gaussian, 0.1) · "
                          f"tol(−torso_forward_z, [0.7, ∞), margin 0.7, linear, 0) · moving_along(torso_up_xy, "
                          f"{speed:g}): on all fours or the belly, chest down, moving head first.")


def _balance(stance: Literal["left", "right"]) -> RewardFn:
    free = "right" if stance == "left" else "left"

    def reward(state: TaskState) -> torch.Tensor:
        h = state.standing_height
        stance_z, free_z = state.bodies[f"{stance}_foot"][:, 2], state.bodies[f"{free}_foot"][:, 2]
        lifted = tolerance(free_z - stance_z, (0.15 * h, math.inf), 0.1 * h, "linear", 0.0)
        planted = tolerance(stance_z, (-math.inf, 0.1 * h), 0.1 * h, "linear", 0.0)
        return stand_still(state) * lifted * planted

    return _named(reward, f"stand_still · tol({free}_foot_z − {stance}_foot_z, [0.15h, ∞), margin 0.1h, linear, 0)"
                          f" · tol({stance}_foot_z, (−∞, 0.1h], margin 0.1h, linear, 0): stand on the {stance} foot.")


def _named(fn: RewardFn, doc: str) -> RewardFn:
    fn.__doc__ = doc
    return fn


def _registry() -> dict[str, RewardFn]:
    tasks: dict[str, RewardFn] = {"stand-still": stand_still}
    for angle in (0, 90, 180, -90):
        for speed in (0.3, 0.7):
            tasks[f"move-ego-{angle}-{speed:g}"] = _move_ego(angle, speed)
    tasks["move-ego-0-1.5"] = _move_ego(0, 1.5)
    for rate in (1.5, 5.0):
        tasks[f"rotate-z-left-{rate:g}"] = _rotate(1, rate)
        tasks[f"rotate-z-right-{rate:g}"] = _rotate(-1, rate)
    tasks |= {"sit-on-ground": sit_on_ground, "lie-on-back": lie_on_back, "lie-on-front": lie_on_front,
              "lie-down": lie_down, "crouch-half": _crouch(0.55, 0.7), "crouch-deep": _crouch(0.35, 0.5)}
    for level in ("shoulder", "head"):
        tasks[f"raise-left-arm-{level}"] = _raise_arms(level, "down")
        tasks[f"raise-right-arm-{level}"] = _raise_arms("down", level)
        tasks[f"raise-arms-{level}"] = _raise_arms(level, level)
    for angle, speed, level in ((0, 0.7, "shoulder"), (0, 0.7, "head"), (180, 0.4, "shoulder")):
        tasks[f"move-arms-{angle}-{speed:g}-{level}"] = _move_arms(angle, speed, level)
    tasks |= {"move-crouched-0-0.3": _move_crouched(0, 0.3), "crawl-0.3": _crawl(0.3), "jump": jump,
              "balance-left-foot": _balance("left"), "balance-right-foot": _balance("right"), "bow": bow}
    return tasks


#: The built-in rewards by stable name; each value is in [0, 1].
REWARDS: dict[str, RewardFn] = _registry()


# ---------------------------------------------------------------------------------------------- loading


def load_reward(spec: str) -> tuple[str, RewardFn]:
    """(name, fn) for a built-in name or a user's `module:function` (the function may be dotted, e.g.
    `my_tasks:Tasks.reach`); the module must be importable (installed, or its folder on PYTHONPATH)."""
    if spec in REWARDS:
        return spec, REWARDS[spec]
    if ":" not in spec:
        close = difflib.get_close_matches(spec, list(REWARDS), n=3)
        hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        raise RewardError(f"unknown reward '{spec}'.{hint} Built-in rewards: {', '.join(REWARDS)}. For a reward of "
                          "your own give 'module:function', a function fn(state: TaskState) -> Tensor (N,) in an "
                          "importable module.")
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise RewardError(f"reward '{spec}': expected 'module:function', e.g. 'my_tasks:reach_high'")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and (module_name == exc.name or module_name.startswith(f"{exc.name}.")):
            raise RewardError(f"reward '{spec}': module '{module_name}' not found. Install it, or add the folder "
                              "that contains it to PYTHONPATH.") from None
        raise RewardError(f"reward '{spec}': importing module '{module_name}' failed: {exc}") from exc
    except Exception as exc:
        raise RewardError(f"reward '{spec}': importing module '{module_name}' failed: "
                          f"{type(exc).__name__}: {exc}") from exc
    fn: object = module
    for part in attr.split("."):
        if not hasattr(fn, part):
            raise RewardError(f"reward '{spec}': module '{module_name}' ({getattr(module, '__file__', '?')}) has no "
                              f"attribute '{attr}'")
        fn = getattr(fn, part)
    if not callable(fn):
        raise RewardError(f"reward '{spec}' is not callable (it is a {type(fn).__name__}): a reward is a function "
                          "fn(state: TaskState) -> Tensor (N,)")
    return spec, fn


def evaluate_reward(fn: RewardFn, state: TaskState, *, name: str | None = None) -> torch.Tensor:
    """fn(state), checked to be one finite value per state on the state's device (integer and boolean
    results become float32); any failure raises RewardError naming the reward."""
    label = name or getattr(fn, "__qualname__", repr(fn))
    n, device = state.num_states, state.root_pos.device
    try:
        value = fn(state)
    except Exception as exc:
        raise RewardError(f"reward '{label}' raised {type(exc).__name__}: {exc}") from exc
    if not isinstance(value, torch.Tensor):
        raise RewardError(f"reward '{label}' returned a {type(value).__name__}, expected a torch.Tensor of shape "
                          f"({n},)")
    if tuple(value.shape) != (n,):
        raise RewardError(f"reward '{label}' returned shape {tuple(value.shape)}, expected ({n},): one value per "
                          "state (was the batch reduced, or a dimension kept?)")
    if value.device != device:
        raise RewardError(f"reward '{label}' returned a tensor on {value.device}, the state is on {device}")
    if not value.is_floating_point():
        value = value.float()
    bad = ~torch.isfinite(value)
    if bad.any():
        rows = torch.nonzero(bad).flatten()[:5].tolist()
        raise RewardError(f"reward '{label}' returned {int(bad.sum())} non-finite values of {n} (first at states "
                          f"{rows})")
    return value
