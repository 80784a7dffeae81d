"""Reward functions: the tolerance helper against hand-computed values, every built-in reward on crafted
states whose ordering is known (for G1's size and for a robot about two thirds as tall), and loading and
checking users' rewards.

Truth: hand-computed tolerance values from the formulas in the docstring, and physical common sense (a robot
walking forward at the target speed does better on "walk forward" than one standing or walking backward).
"""

from __future__ import annotations

import math
import sys
import textwrap
from dataclasses import dataclass, field, replace

import pytest
import torch

from ufo_core.env import quat
from ufo_core.eval.rewards import (
    GRAVITY,
    JUMP_FRACTION,
    REFERENCE_HEIGHT,
    REWARDS,
    RewardError,
    evaluate_reward,
    load_reward,
    speed_scale,
    tolerance,
)
from ufo_core.eval.task_state import ROLES, TaskState

G1_HEIGHT, K1_HEIGHT = 0.785, 0.5434
HEIGHTS = pytest.mark.parametrize("h", [G1_HEIGHT, K1_HEIGHT], ids=["g1", "k1"])

# ---------------------------------------------------------------------------------------------- tolerance

SIGMOIDS = ("gaussian", "long_tail", "linear", "quadratic", "cosine")


@pytest.mark.parametrize("sigmoid", SIGMOIDS)
def test_tolerance_inside_at_margin_and_monotone(sigmoid):
    x = torch.tensor([1.0, 1.5, 2.0])
    assert torch.all(tolerance(x, (1.0, 2.0), 0.5, sigmoid, 0.3) == 1.0)
    at_margin = tolerance(torch.tensor([0.5, 2.5]), (1.0, 2.0), 0.5, sigmoid, 0.3)
    torch.testing.assert_close(at_margin, torch.tensor([0.3, 0.3]))
    above = tolerance(torch.linspace(2.0, 6.0, 81), (1.0, 2.0), 0.5, sigmoid, 0.3)
    below = tolerance(torch.linspace(1.0, -3.0, 81), (1.0, 2.0), 0.5, sigmoid, 0.3)
    for side in (above, below):
        assert torch.all(side[1:] <= side[:-1]) and torch.all(side >= 0) and side[-1] < 0.3
    torch.testing.assert_close(above, below)  # symmetric in the distance to the bound


def test_tolerance_hand_computed():
    x = torch.tensor([0.5])
    # gaussian, v = 0.1, d = 0.5: exp(−½·0.25·(−2 ln 0.1)) = 0.1^0.25
    torch.testing.assert_close(tolerance(x, (0.0, 0.0), 1.0, "gaussian", 0.1), torch.tensor([0.1**0.25]))
    # linear, v = 0: 1 − d, then 0 beyond the margin
    torch.testing.assert_close(tolerance(torch.tensor([3.0, 4.0, 5.0]), (1.0, 2.0), 2.0, "linear", 0.0),
                               torch.tensor([0.5, 0.0, 0.0]))
    # quadratic, v = 0.5, d = 0.5: 1 − 0.25·0.5
    torch.testing.assert_close(tolerance(x, (0.0, 0.0), 1.0, "quadratic", 0.5), torch.tensor([0.875]))
    # cosine, v = 0.5: s = ½, so 0 from d = 2 on; d = 0.5: (1 + cos(π/4))/2
    torch.testing.assert_close(tolerance(torch.tensor([0.5, 2.0, 3.0]), (0.0, 0.0), 1.0, "cosine", 0.5),
                               torch.tensor([(1 + math.cos(math.pi / 4)) / 2, 0.0, 0.0]))
    # long tail, v = 0.5: s = 1, d = 2: 1/5
    torch.testing.assert_close(tolerance(torch.tensor([2.0]), (0.0, 0.0), 1.0, "long_tail", 0.5),
                               torch.tensor([0.2]))
    # linear with v = 0.01 reaches 0 at d = 1/0.99, as the standing factor does just below the floor
    torch.testing.assert_close(tolerance(torch.tensor([0.0, -0.02]), (1.0, math.inf), 1.0, "linear", 0.01),
                               torch.tensor([0.01, 0.0]))


def test_tolerance_infinite_bounds_and_no_margin():
    x = torch.tensor([-1e6, -1.0, 0.0, 1.0, 1e6])
    assert torch.all(tolerance(x, (-math.inf, math.inf), 1.0) == 1.0)
    torch.testing.assert_close(tolerance(x, (0.0, math.inf), 0.0), torch.tensor([0.0, 0.0, 1.0, 1.0, 1.0]))
    torch.testing.assert_close(tolerance(x, (-math.inf, 0.0), 1.0, "linear", 0.0),
                               torch.tensor([1.0, 1.0, 1.0, 0.0, 0.0]))


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"bounds": (1.0, 0.0)}, "ordered"),
    ({"margin": -1.0}, "non-negative"),
    ({"margin": 1.0, "sigmoid": "tanh"}, "unknown sigmoid"),
    ({"margin": 1.0, "sigmoid": "gaussian", "value_at_margin": 0.0}, "out of range"),
    ({"margin": 1.0, "sigmoid": "linear", "value_at_margin": 1.0}, "out of range"),
])
def test_tolerance_rejects_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        tolerance(torch.zeros(2), **kwargs)


def test_speed_scale():
    assert speed_scale(REFERENCE_HEIGHT) == 1.0
    assert speed_scale(K1_HEIGHT) == pytest.approx(math.sqrt(K1_HEIGHT / G1_HEIGHT))


# ---------------------------------------------------------------------------------------------- crafted states

# Key-body offsets from the root in a standing pose, in standing heights and the root's frame (x forward, z up):
# within a few hundredths of h of both G1 and K1 standing.
STANDING = {"root": (0.0, 0.0, 0.0), "torso": (0.0, 0.0, 0.05), "head": (0.0, 0.0, 0.48),
            "left_foot": (-0.03, 0.14, -0.95), "right_foot": (-0.03, -0.14, -0.95),
            "left_hand": (0.12, 0.22, 0.08), "right_hand": (0.12, -0.22, 0.08)}
COM = (0.03, 0.0, -0.11)
FOOT_Z = 0.05  # a standing foot's origin above the floor, in h
HAND = {"shoulder": 0.36, "head": 0.7}  # hand heights above the root: shoulders (0.75 of the head's 0.48), overhead


def q_about(axis: str, degrees: float) -> tuple[float, ...]:
    half = math.radians(degrees) / 2
    return (math.cos(half), *(math.sin(half) if a == axis else 0.0 for a in "xyz"))


def compose(*rotations: tuple[float, ...]) -> tuple[float, ...]:
    """The first rotation applied last (world-frame composition, left to right)."""
    q = torch.tensor(rotations[0])
    for r in rotations[1:]:
        q = quat.multiply(q, torch.tensor(r))
    return tuple(q.tolist())


UPRIGHT = (1.0, 0.0, 0.0, 0.0)
ON_BACK, ON_FRONT, ON_SIDE = q_about("y", -90), q_about("y", 90), q_about("x", 90)


@dataclass
class Pose:
    """One crafted state in the robot's own units: heights and offsets in standing heights h, speeds (m/s) and
    rates (rad/s) in the reward names' units, scaled to the robot with speed_scale as the rewards do."""

    z: float = 1.0  # root height
    rot: tuple[float, ...] = UPRIGHT  # root and torso orientation (w, x, y, z)
    speed: float = 0.0  # horizontal velocity of every body and the centre of mass ...
    direction: float = 0.0  # ... toward this world direction, degrees
    climb: float = 0.0  # vertical velocity, in take-off speeds √(2g·0.1h)
    yaw_rate: float = 0.0
    at: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # offsets replacing STANDING's
    feet_z: tuple[float, float] | None = (FOOT_Z, FOOT_Z)  # world foot heights; None: rigid with the root


def hands(left: str | None = None, right: str | None = None) -> dict[str, tuple[float, float, float]]:
    out = {}
    for side, level, y in (("left", left, 0.2), ("right", right, -0.2)):
        if level is not None:
            out[f"{side}_hand"] = (0.3 if level == "shoulder" else 0.0, y, HAND[level])
    return out


def build(h: float, poses: list[Pose]) -> TaskState:
    k = speed_scale(h)
    take_off = math.sqrt(2 * GRAVITY * JUMP_FRACTION * h)
    rows: dict[str, list[torch.Tensor]] = {n: [] for n in ("root_pos", "root_quat", "lin", "ang", "com", *ROLES)}
    for p in poses:
        rot = torch.tensor(p.rot)
        root = torch.tensor([0.0, 0.0, p.z * h])
        offsets = STANDING | p.at
        for role in ROLES:
            pos = root + quat.rotate(rot, torch.tensor(offsets[role]) * h)
            if p.feet_z is not None and role.endswith("_foot"):
                pos[2] = p.feet_z[0 if role == "left_foot" else 1] * h
            rows[role].append(pos)
        rows["root_pos"].append(root)
        rows["root_quat"].append(rot)
        rows["com"].append(root + quat.rotate(rot, torch.tensor(COM) * h))
        d = math.radians(p.direction)
        rows["lin"].append(torch.tensor([p.speed * k * math.cos(d), p.speed * k * math.sin(d), p.climb * take_off]))
        rows["ang"].append(torch.tensor([0.0, 0.0, p.yaw_rate / k]))
    t = {name: torch.stack(v) for name, v in rows.items()}
    n = len(poses)
    return TaskState(root_pos=t["root_pos"], root_quat=t["root_quat"], root_lin_vel=t["lin"], root_ang_vel=t["ang"],
                     joint_pos=torch.zeros(n, 3), joint_vel=torch.zeros(n, 3), bodies={r: t[r] for r in ROLES},
                     body_quat=dict.fromkeys(ROLES, t["root_quat"]), body_lin_vel=dict.fromkeys(ROLES, t["lin"]),
                     com_pos=t["com"], com_lin_vel=t["lin"], standing_height=h, default_joint_pos=torch.zeros(3))


STAND = Pose()
SIT = Pose(z=0.15)
LYING_BACK, LYING_FRONT = Pose(z=0.15, rot=ON_BACK, feet_z=None), Pose(z=0.15, rot=ON_FRONT, feet_z=None)
LYING_SIDE = Pose(z=0.15, rot=ON_SIDE, feet_z=None)
CROUCH_HALF, CROUCH_DEEP = Pose(z=0.62), Pose(z=0.42)
CRAWL = Pose(z=0.35, rot=ON_FRONT, feet_z=None, speed=0.3)  # chest down, head ahead along + x, moving + x
YAWED = q_about("z", 90)


def walk(angle: float, speed: float, **kw) -> Pose:
    return Pose(speed=speed, direction=angle, **kw)


def move_case(angle: int, speed: float) -> tuple[list[Pose], list[Pose]]:
    """Facing + y (yaw 90°), so egocentric angle θ is world direction θ + 90°."""
    good = Pose(rot=YAWED, speed=speed, direction=angle + 90)
    return [good, replace(good, speed=1.05 * speed)], [
        Pose(rot=YAWED), replace(good, direction=angle), replace(good, direction=angle + 270),
        replace(good, speed=3 * speed), replace(good, z=0.3), replace(good, rot=ON_BACK, z=0.15, feet_z=None)]


def rotate_case(sign: int, rate: float) -> tuple[list[Pose], list[Pose]]:
    good = Pose(yaw_rate=sign * 1.5 * rate)
    bads = [STAND, Pose(yaw_rate=-sign * 1.5 * rate), Pose(yaw_rate=sign * 0.3 * rate),
            replace(LYING_BACK, yaw_rate=sign * 1.5 * rate)]
    return [good, replace(good, rot=YAWED)], bads


def raise_case(left: str | None, right: str | None) -> tuple[list[Pose], list[Pose]]:
    """Hands at `left`/`right` level (None: hanging down) against the other arm, the other level, one arm
    short of both, walking, and crouching."""
    level = left or right
    other = "head" if level == "shoulder" else "shoulder"
    swap = lambda lv: other if lv else None  # noqa: E731
    bads = [STAND, Pose(at=hands(swap(left), swap(right))), walk(0, 0.7, at=hands(left, right)),
            replace(CROUCH_DEEP, at=hands(left, right))]
    if left and right:
        bads += [Pose(at=hands(level, None)), Pose(at=hands(None, level))]
    else:
        bads += [Pose(at=hands(right, left)), Pose(at=hands(level, level))]
    return [Pose(at=hands(left, right)), Pose(rot=YAWED, at=hands(left, right))], bads


def move_arms_case(angle: int, speed: float, level: str) -> tuple[list[Pose], list[Pose]]:
    other = "head" if level == "shoulder" else "shoulder"
    return [walk(angle, speed, at=hands(level, level))], [
        walk(angle, speed), Pose(at=hands(level, level)), walk(angle + 180, speed, at=hands(level, level)),
        walk(angle, speed, at=hands(other, other))]


BOW = Pose(z=0.95, rot=q_about("y", 60))
APEX, TAKE_OFF = Pose(z=1.15), Pose(climb=1.0)

# name -> (poses that should score ≥ 0.5, poses that should score below every one of them)
CASES: dict[str, tuple[list[Pose], list[Pose]]] = {
    "stand-still": ([STAND, Pose(rot=q_about("z", 120))],
                    [walk(0, 0.5), Pose(yaw_rate=1.0), SIT, LYING_BACK, CROUCH_DEEP]),
    **{f"move-ego-{a}-{s:g}": move_case(a, s) for a in (0, 90, 180, -90) for s in (0.3, 0.7)},
    "move-ego-0-1.5": move_case(0, 1.5),
    **{f"rotate-z-{side}-{r:g}": rotate_case(sign, r) for side, sign in (("left", 1), ("right", -1)) for r in (1.5, 5)},
    "sit-on-ground": ([SIT], [STAND, LYING_BACK, replace(SIT, speed=1.0), CROUCH_DEEP]),
    "lie-on-back": ([LYING_BACK], [LYING_FRONT, LYING_SIDE, STAND, SIT, replace(LYING_BACK, speed=1.0)]),
    "lie-on-front": ([LYING_FRONT], [LYING_BACK, LYING_SIDE, STAND, SIT, replace(LYING_FRONT, speed=1.0)]),
    "lie-down": ([LYING_SIDE, LYING_BACK, LYING_FRONT], [STAND, SIT, CROUCH_DEEP, replace(LYING_SIDE, speed=1.0)]),
    "crouch-half": ([CROUCH_HALF], [STAND, CROUCH_DEEP, SIT, replace(CROUCH_HALF, feet_z=(FOOT_Z, 0.3)),
                                    replace(CROUCH_HALF, speed=1.0)]),
    "crouch-deep": ([CROUCH_DEEP], [STAND, CROUCH_HALF, SIT, LYING_BACK, replace(CROUCH_DEEP, speed=1.0)]),
    **{f"raise-left-arm-{lv}": raise_case(lv, None) for lv in ("shoulder", "head")},
    **{f"raise-right-arm-{lv}": raise_case(None, lv) for lv in ("shoulder", "head")},
    **{f"raise-arms-{lv}": raise_case(lv, lv) for lv in ("shoulder", "head")},
    "move-arms-0-0.7-shoulder": move_arms_case(0, 0.7, "shoulder"),
    "move-arms-0-0.7-head": move_arms_case(0, 0.7, "head"),
    "move-arms-180-0.4-shoulder": move_arms_case(180, 0.4, "shoulder"),
    "move-crouched-0-0.3": ([Pose(z=0.6, speed=0.3)],
                            [walk(0, 0.3), Pose(z=0.6), Pose(z=0.6, speed=0.3, direction=180)]),
    "crawl-0.3": ([CRAWL, replace(CRAWL, rot=compose(YAWED, ON_FRONT), direction=90)],
                  [replace(CRAWL, speed=0.0), replace(CRAWL, direction=180), walk(0, 0.3),
                   replace(LYING_BACK, speed=0.3)]),
    "jump": ([Pose(z=1.15, climb=1.0)], [STAND, APEX, TAKE_OFF, CROUCH_HALF,
                                         Pose(z=1.15, climb=1.0, rot=q_about("x", 180), feet_z=None)]),
    "balance-left-foot": ([Pose(feet_z=(FOOT_Z, 0.25))], [STAND, Pose(feet_z=(0.25, FOOT_Z)),
                                                          walk(0, 0.7, feet_z=(FOOT_Z, 0.25)),
                                                          Pose(z=1.2, feet_z=(0.25, 0.45))]),
    "balance-right-foot": ([Pose(feet_z=(0.25, FOOT_Z))], [STAND, Pose(feet_z=(FOOT_Z, 0.25)),
                                                           walk(0, 0.7, feet_z=(0.25, FOOT_Z)),
                                                           Pose(z=1.2, feet_z=(0.45, 0.25))]),
    "bow": ([BOW], [STAND, replace(CRAWL, speed=0.0), replace(BOW, speed=0.7), Pose(z=0.95, rot=q_about("y", -30)),
                    replace(BOW, feet_z=(FOOT_Z, 0.3))]),
}


def test_no_stale_cases():
    assert set(CASES) <= set(REWARDS), sorted(set(CASES) - set(REWARDS))


@HEIGHTS
@pytest.mark.parametrize("name", sorted(REWARDS))
def test_reward_on_crafted_states(name, h):
    assert name in CASES, f"reward '{name}' has no crafted-state case: add one to CASES"
    goods, bads = CASES[name]
    value = evaluate_reward(REWARDS[name], build(h, goods + bads), name=name)
    assert value.shape == (len(goods) + len(bads),) and value.dtype == torch.float32
    assert torch.all((value >= 0) & (value <= 1)), value
    good, bad = value[: len(goods)], value[len(goods):]
    assert torch.all(good >= 0.5), f"{name}: crafted good states score {good.tolist()}"
    worst_good = good.min()
    losers = [i for i, b in enumerate(bad.tolist()) if not b < worst_good]
    assert not losers, f"{name}: bad states {losers} ({bad[losers].tolist()}) score ≥ the good ones {good.tolist()}"


@pytest.mark.parametrize("name", sorted(REWARDS))
def test_documented(name):
    doc = REWARDS[name].__doc__
    assert doc and len(doc.strip()) > 20, name


@HEIGHTS
def test_rewards_bounded_and_finite_on_random_states(h):
    """Arbitrary poses and velocities, zero velocity and degenerate headings included, stay in [0, 1]."""
    g = torch.Generator().manual_seed(0)
    n = 64
    q = torch.randn(n, 4, generator=g)
    q[:4] = torch.tensor([[1.0, 0, 0, 0], ON_BACK, ON_FRONT, q_about("y", 90.0)])  # pitched ±90°: no heading
    q = q / q.norm(dim=-1, keepdim=True)

    def v3(scale: float) -> torch.Tensor:
        out = scale * torch.randn(n, 3, generator=g)
        out[:8] = 0.0
        return out

    state = TaskState(root_pos=v3(h).abs(), root_quat=q, root_lin_vel=v3(2.0), root_ang_vel=v3(5.0),
                      joint_pos=torch.zeros(n, 1), joint_vel=torch.zeros(n, 1),
                      bodies={r: v3(h).abs() for r in ROLES}, body_quat=dict.fromkeys(ROLES, q),
                      body_lin_vel={r: v3(2.0) for r in ROLES}, com_pos=v3(h).abs(), com_lin_vel=v3(2.0),
                      standing_height=h, default_joint_pos=torch.zeros(1))
    for name, fn in REWARDS.items():
        value = evaluate_reward(fn, state, name=name)
        assert torch.all((value >= 0) & (value <= 1)), name


def test_targets_scale_with_the_robot():
    """K1 walking "0.7" at G1's 0.7 m/s is too fast: its target is 0.7·√(h/0.785) ≈ 0.58 m/s; heights follow h."""
    fast, matched = walk(0, 0.7 / speed_scale(K1_HEIGHT)), walk(0, 0.7)
    r = REWARDS["move-ego-0-0.7"](build(K1_HEIGHT, [fast, matched]))
    assert r[1] > 0.99 > r[0]
    # a G1-sized half crouch (root at 0.49 m) is K1 standing: scored with K1's height it is not a crouch
    g1_crouch = build(G1_HEIGHT, [CROUCH_HALF])
    k1_view = replace(g1_crouch, standing_height=K1_HEIGHT)
    assert REWARDS["crouch-half"](g1_crouch) > 0.9 and REWARDS["crouch-half"](k1_view) < 0.2


@HEIGHTS
def test_jump_credits_height_and_take_off(h):
    r = REWARDS["jump"](build(h, [APEX, TAKE_OFF, STAND]))
    torch.testing.assert_close(r, torch.tensor([0.5, 0.5, 0.0]), atol=1e-5, rtol=0)


# ---------------------------------------------------------------------------------------------- loading


USER_MODULE = "ufo_test_user_rewards"


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """A user's reward module in a temporary folder on sys.path; forgotten again after the test."""
    (tmp_path / f"{USER_MODULE}.py").write_text(textwrap.dedent("""
        import torch

        NOT_A_FUNCTION = 3

        def head_height(state):
            return state.bodies["head"][:, 2] / state.standing_height

        class Tasks:
            @staticmethod
            def upright(state):
                return state.torso_up[:, 2].clamp(min=0)
    """))
    (tmp_path / "ufo_test_broken_rewards.py").write_text("raise RuntimeError('boom at import')\n")
    (tmp_path / "ufo_test_needs_dep.py").write_text("import ufo_test_missing_dependency\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield USER_MODULE
    for name in (USER_MODULE, "ufo_test_broken_rewards", "ufo_test_needs_dep"):
        sys.modules.pop(name, None)


def test_load_builtin():
    name, fn = load_reward("sit-on-ground")
    assert name == "sit-on-ground" and fn is REWARDS["sit-on-ground"]


def test_load_user_function(user_module):
    state = build(G1_HEIGHT, [STAND, SIT])
    name, fn = load_reward(f"{user_module}:head_height")
    assert name == f"{user_module}:head_height"
    torch.testing.assert_close(evaluate_reward(fn, state, name=name), torch.tensor([1.48, 0.63]))
    _, method = load_reward(f"{user_module}:Tasks.upright")
    torch.testing.assert_close(evaluate_reward(method, state), torch.tensor([1.0, 1.0]))


@pytest.mark.parametrize(("spec", "messages"), [
    ("move-ego-0-07", ["unknown reward 'move-ego-0-07'", "Did you mean 'move-ego-0-0.7'", "stand-still",
                       "'module:function'"]),
    ("ufo_no_such_module_xyz:f", ["module 'ufo_no_such_module_xyz' not found", "PYTHONPATH"]),
    ("ufo_test_broken_rewards:f", ["importing module 'ufo_test_broken_rewards' failed", "RuntimeError",
                                   "boom at import"]),
    ("ufo_test_needs_dep:f", ["importing module 'ufo_test_needs_dep' failed", "ufo_test_missing_dependency"]),
    (f"{USER_MODULE}:missing", [f"module '{USER_MODULE}'", "has no attribute 'missing'"]),
    (f"{USER_MODULE}:NOT_A_FUNCTION", ["is not callable (it is a int)", "fn(state: TaskState)"]),
    (":head_height", ["expected 'module:function'"]),
])
def test_load_errors(user_module, spec, messages):
    with pytest.raises(RewardError) as err:
        load_reward(spec)
    for message in messages:
        assert message in str(err.value), (message, str(err.value))


# ---------------------------------------------------------------------------------------------- checking


@pytest.mark.parametrize(("fn", "message"), [
    (lambda s: s.root_pos[:, 2:], r"returned shape \(2, 1\), expected \(2,\)"),
    (lambda s: s.root_pos[:, 2].mean(), r"returned shape \(\), expected \(2,\)"),
    (lambda s: s.root_pos[:, 2] / 0.0 * torch.tensor([1.0, 0.0]), "returned 2 non-finite values of 2"),
    (lambda s: [1.0, 1.0], "returned a list, expected a torch.Tensor"),
    (lambda s: s.bodies["tail"], "raised KeyError"),
])
def test_evaluate_reward_names_the_bad_reward(fn, message):
    with pytest.raises(RewardError, match=f"reward 'mine'.*{message}"):
        evaluate_reward(fn, build(G1_HEIGHT, [STAND, SIT]), name="mine")


def test_evaluate_reward_accepts_indicators():
    value = evaluate_reward(lambda s: s.root_pos[:, 2] > 0.5 * s.standing_height, build(G1_HEIGHT, [STAND, SIT]))
    assert value.dtype == torch.float32 and value.tolist() == [1.0, 0.0]
