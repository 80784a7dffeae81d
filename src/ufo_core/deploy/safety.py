"""The command check every joint-target command passes before a robot backend receives it, the ramp that
brings the robot onto a target without a jump, and the robot's safety modes. A command that fails is never
sent: it is dropped and logged, and the robot keeps its last valid target until its watchdog, which only valid
commands feed, puts it into damping.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from ufo_core.deploy.contract import Contract
from ufo_core.errors import UfoError

#: Default rate limit: the largest change of one joint's target between two commands (rad; 25 rad/s at 50 Hz).
MAX_TARGET_STEP = 0.5
#: Default ramp: how long the robot takes from the measured pose onto a target (HOLD → default pose, HOLD or
#: DAMP → the policy's target), and the fastest any joint's ramped target moves meanwhile (rad/s).
RAMP_S = 2.0
RAMP_RATE = 1.5


class OptionError(UfoError):
    """A safety or timing option that would switch a check off (NaN, infinite, negative, zero)."""


def check_option(name: str, value: float, *, low: float = 0.0, high: float = math.inf, inclusive: bool = False,
                 flag: str | None = None) -> float:
    """`value` as a float if finite and within (low, high] (or [low, high] with `inclusive`); else one error
    naming the option. NaN fails every comparison, so a filter given one would silently accept everything."""
    flag = flag or f"--{name.replace('_', '-')}"
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise OptionError(f"{flag} {value!r}: not a number") from None
    above = v >= low if inclusive else v > low
    if not (math.isfinite(v) and above and v <= high):
        bound = f"{'≥' if inclusive else '>'} {low:g}" + (f" and ≤ {high:g}" if math.isfinite(high) else "")
        raise OptionError(f"{flag} {value!r}: must be a finite number {bound}")
    return v


class Mode(enum.IntEnum):
    """What the robot backend is doing. HOLD: PD ramped from the measured pose to the default pose (the ramp
    runs to its end) and held until the first command; RAMP: PD ramped from the measured pose (or HOLD's
    target) onto the policy's newest target, then RUN: PD to the policy's targets; DAMP: Kp = 0, the contract's
    Kd, target velocity 0 (a command timeout, invalid commands, a silent robot state; left through RAMP after
    `recover_after` consecutive valid commands and a fresh state); ESTOP: damping latched until an
    authenticated release message."""

    HOLD = 0
    RUN = 1
    DAMP = 2
    ESTOP = 3
    RAMP = 4


@dataclass(frozen=True)
class SafetyLimits:
    lower: np.ndarray  # (n,) lowest accepted target (rad): anything below is refused
    upper: np.ndarray
    max_step: float  # largest accepted change of any joint's target between consecutive commands (rad)
    clamp_lower: np.ndarray | None = None  # (n,) accepted targets are clamped into [clamp_lower, clamp_upper]
    clamp_upper: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        """Refuse limits that would pass anything (NaN compares false) or nothing; every node checks the
        limits it was handed at start-up, since a node process receives them pickled."""
        check_option("max_target_step", self.max_step)
        bounds = [self.lower, self.upper] + ([self.clamp_lower, self.clamp_upper] if self.clamps else [])
        if not all(np.isfinite(np.asarray(b, dtype=np.float64)).all() for b in bounds) \
                or not (np.asarray(self.lower) < np.asarray(self.upper)).all():
            raise OptionError("safety limits are not finite, ordered joint ranges: check --limit-margin and the "
                              "deploy model's joint_limits (write it again with `ufo deploy --write-model`)")

    @property
    def clamps(self) -> bool:
        return self.clamp_lower is not None and self.clamp_upper is not None

    def clamp(self, target: np.ndarray) -> np.ndarray:
        """`target` within what may be sent: the clamping range, else the accepted one. A ramp starts at the
        measured pose clamped so: a joint pressed past its range is not a target to send."""
        if self.clamps:
            return np.clip(target, self.clamp_lower, self.clamp_upper)
        return np.clip(target, self.lower, self.upper)

    @classmethod
    def for_contract(cls, contract: Contract, joint_limits: np.ndarray, *, max_step: float, margin: float = 0.0,
                     clamp: bool = True) -> SafetyLimits:
        """Accepted targets: the joint range or anything the policy's action rule can produce (training sends
        PD targets beyond the range too: the PD then presses against the limit); beyond that a target is a
        broken policy and refused. With `clamp` (the default) an accepted target is clamped to the joint range
        widened by `margin` before it is sent, so the motors are never asked to press past the range."""
        check_option("limit_margin", margin, inclusive=True)
        check_option("max_target_step", max_step)
        lo, hi = np.asarray(joint_limits, dtype=np.float64).T
        reach = contract.action.clip * np.abs(np.asarray(contract.action.scale))
        default = np.asarray(contract.robot.default_pos)
        lower = np.minimum(lo - margin, default - reach) - 1e-6
        upper = np.maximum(hi + margin, default + reach) + 1e-6
        if clamp:
            return cls(lower=lower, upper=upper, max_step=max_step, clamp_lower=lo - margin, clamp_upper=hi + margin)
        return cls(lower=lower, upper=upper, max_step=max_step)


def screen_command(target: np.ndarray, limits: SafetyLimits,
                   reference: np.ndarray | None) -> tuple[np.ndarray | None, str | None]:
    """(the target to send, None) or (None, why it must not be sent): not finite, of the wrong width, outside
    the accepted limits, or, once clamped to the joint range, a jump of more than `max_step` from `reference`
    (the last target sent; None skips the rate limit, where a ramp takes the robot onto the target)."""
    target = np.asarray(target, dtype=np.float64)
    if target.shape != limits.lower.shape:
        return None, f"{target.shape[-1] if target.ndim else 0} targets for {limits.lower.size} joints"
    if not np.isfinite(target).all():
        return None, f"non-finite target at joints {np.flatnonzero(~np.isfinite(target))[:5].tolist()}"
    out = np.flatnonzero((target < limits.lower) | (target > limits.upper))
    if out.size:
        i = out[0]
        return None, (f"target {target[i]:.3f} of joint #{i} outside [{limits.lower[i]:.3f}, {limits.upper[i]:.3f}]"
                      f"{f' (and {out.size - 1} more)' if out.size > 1 else ''}")
    target = limits.clamp(target)
    if reference is not None:
        jump = np.abs(target - reference)
        if jump.max() > limits.max_step:
            i = int(jump.argmax())
            return None, (f"target of joint #{i} jumps {jump[i]:.3f} rad (rate limit {limits.max_step:.3f} per "
                          "command; --max-target-step changes it)")
    return target, None


def check_command(target: np.ndarray, limits: SafetyLimits, reference: np.ndarray | None) -> str | None:
    """Why the command `target` must not be sent (None if it may): `screen_command`'s verdict alone."""
    return screen_command(target, limits, reference)[1]


class Ramp:
    """A target that moves from `origin` onto a goal (which may change while it moves): interpolated over
    `duration_s`, stretched where needed so that it moves no joint faster than `rate` rad/s towards the goal
    it first saw, and on the goal itself at the end (`done`), so that RUN then starts without a jump. A goal
    that moves meanwhile moves the target by the interpolated share of its own change only. The ramp's clock
    advances by at most `max_step_s` per call: a caller descheduled for a while resumes where it stopped,
    not further along the ramp (which would be a jump)."""

    def __init__(self, origin: np.ndarray, now: float, *, duration_s: float = RAMP_S, rate: float = RAMP_RATE,
                 max_step_s: float = 0.02):
        self.origin = np.array(origin, dtype=np.float64)
        self.current = self.origin.copy()
        self.last, self.elapsed, self.max_step_s = now, 0.0, max_step_s
        self.duration_s, self.rate = duration_s, rate
        self.length: float | None = None  # seconds, fixed by the first goal
        self.done = False

    def at(self, goal: np.ndarray, now: float) -> np.ndarray:
        """The ramped target for `now` (monotonic seconds)."""
        goal = np.asarray(goal, dtype=np.float64)
        if self.length is None:
            self.length = max(self.duration_s, float(np.abs(goal - self.origin).max()) / self.rate)
        self.elapsed += min(max(0.0, now - self.last), self.max_step_s)
        self.last = now
        share = min(1.0, self.elapsed / self.length) if self.length > 0 else 1.0
        self.current = self.origin + share * (goal - self.origin)
        self.done = share >= 1.0
        return self.current.copy()
