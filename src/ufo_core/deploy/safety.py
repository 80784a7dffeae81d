"""The command check every joint-target command passes before a robot backend receives it, and the robot's
safety modes. A command that fails is never sent: it is dropped and logged, and the robot keeps its last valid
target until its watchdog, which only valid commands feed, puts it into damping.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from ufo_core.deploy.contract import Contract


class Mode(enum.IntEnum):
    """What the robot backend is doing. HOLD: PD to the default pose before the first command; RUN: PD to the
    policy's targets; DAMP: Kp = 0, the contract's Kd, target velocity 0 (a packet timeout or invalid commands;
    left after `recover_after` consecutive valid commands); ESTOP: damping latched until a release message."""

    HOLD = 0
    RUN = 1
    DAMP = 2
    ESTOP = 3


@dataclass(frozen=True)
class SafetyLimits:
    lower: np.ndarray  # (n,) lowest accepted target (rad)
    upper: np.ndarray
    max_step: float  # largest accepted change of any joint's target between consecutive commands (rad)

    @classmethod
    def for_contract(cls, contract: Contract, joint_limits: np.ndarray, *, max_step: float,
                     margin: float | None = None) -> SafetyLimits:
        """Accepted targets: with `margin=None`, the joint range or anything the policy's action rule can
        produce (training sends PD targets beyond the range too: the PD then presses against the limit, its
        torque clamped at the effort limit); with a margin, the joint range widened by it, for a cautious
        first session."""
        lo, hi = np.asarray(joint_limits, dtype=np.float64).T
        if margin is not None:
            return cls(lower=lo - margin, upper=hi + margin, max_step=max_step)
        reach = contract.action.clip * np.abs(np.asarray(contract.action.scale))
        default = np.asarray(contract.robot.default_pos)
        return cls(lower=np.minimum(lo, default - reach) - 1e-6, upper=np.maximum(hi, default + reach) + 1e-6,
                   max_step=max_step)


def check_command(target: np.ndarray, limits: SafetyLimits, reference: np.ndarray | None) -> str | None:
    """Why the command `target` must not be sent (None if it may): not finite, of the wrong width, outside the
    limits, or a jump of more than `max_step` from `reference` (the last target sent, or the measured joint
    positions when there is none)."""
    target = np.asarray(target)
    if target.shape != limits.lower.shape:
        return f"{target.shape[-1] if target.ndim else 0} targets for {limits.lower.size} joints"
    if not np.isfinite(target).all():
        return f"non-finite target at joints {np.flatnonzero(~np.isfinite(target))[:5].tolist()}"
    out = np.flatnonzero((target < limits.lower) | (target > limits.upper))
    if out.size:
        i = out[0]
        return (f"target {target[i]:.3f} of joint #{i} outside [{limits.lower[i]:.3f}, {limits.upper[i]:.3f}]"
                f"{f' (and {out.size - 1} more)' if out.size > 1 else ''}")
    if reference is not None:
        jump = np.abs(target - reference)
        if jump.max() > limits.max_step:
            i = int(jump.argmax())
            return f"target of joint #{i} jumps {jump[i]:.3f} rad (rate limit {limits.max_step:.3f} per command)"
    return None
