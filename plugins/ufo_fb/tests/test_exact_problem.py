"""The FB agent on a problem whose answers are known exactly: a deterministic 6×6 grid.

The agent is the plugin's own `FBAgent`, plain FB (no discriminator, critics or expert data), with small
networks set through `FBConfig`; it learns only through `FBAgent.update` on a replay buffer of random walks.
The grid is small enough to solve exactly in numpy: optimal values by value iteration, the value of any
policy and its successor measure by one linear solve. From that:

* zero-shot reward inference: z = infer_reward(sampled states, their rewards), then the actor's greedy
  policy π_z, evaluated exactly, returns on average ≥ 90 % of the optimum over the 36 single-goal rewards;
* rewards never used as training latents (two goals of different worth, dense random rewards) still end well
  above a random policy, though below 90 % (see that test);
* F(s, a, z)ᵀB(s')·ρ(s') approximates the exact successor measure M^{π_z}(s, a, s') of π_z.

Each check is also run on an untrained agent of the same initialisation and must fail there, so none is
trivially met.

The MDP. Cells s = 6·row + col, observed one-hot (36 wide; the agent's running normalizer rescales it).
Five moves (stay, up, down, left, right); a move into a wall stays put. Actions are continuous,
a ∈ (−1, 1)^5, and the move is argmax(a). Rewards are paid on arrival: V^π(s) = E[Σ_{t≥0} γ^t r(s_{t+1})],
so Q^π(s, a) = Σ_{s'} M^π(s, a, s') r(s') with M^π(s, a, s') = Σ_{t≥0} γ^t P(s_{t+1} = s' | s, a, π), the
measure the FB loss learns (its diagonal term is the t = 0 step). The data are 64 walkers × 300 steps of
uniformly random moves; half the stored actions are near-one-hot (±0.8 plus noise), half uniform in the cube,
so that F sees the whole action box the actor can reach and cannot be exploited between one-hot corners.

Scale: 1200 updates of F (256 wide), actor and B (128 wide), batch 256, d = 64 ≥ 36 states, so the
representation can be exact; one thread, about a minute of CPU. Eight seeds gave goal ratios 0.94–1.00 (this
one 0.94), measure correlations 0.58–0.63, composite-reward ratios 0.67–0.93 (two goals) and 0.32–0.46
(dense, normalised); the untrained agent ≈ 0 on all.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from ufo_fb.agent import FBAgent
from ufo_fb.config import FBConfig

from ufo_core.nn import project_z
from ufo_core.protocols import AgentContext
from ufo_core.train.replay import ReplayBuffer

SIDE = 6
S = SIDE * SIDE
MOVES = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))  # stay, up, down, left, right (row, col)
A = len(MOVES)
Z_DIM = 64
GAMMA = 0.9
UPDATES = 1200
WALKERS, STEPS = 64, 300
SEED = 0
INFERENCE_SAMPLES = 8192

EYE = torch.eye(S)
#: the action the data use for each move, and where F is read for the successor-measure comparison
CANONICAL = 0.8 * (2 * torch.eye(A) - 1)


def _next_cells() -> np.ndarray:
    """NEXT[s, k]: the cell after move k from cell s."""
    nxt = np.zeros((S, A), dtype=np.int64)
    for s in range(S):
        row, col = divmod(s, SIDE)
        for k, (dr, dc) in enumerate(MOVES):
            r, c = row + dr, col + dc
            nxt[s, k] = r * SIDE + c if 0 <= r < SIDE and 0 <= c < SIDE else s
    return nxt


NEXT = _next_cells()


def _config() -> FBConfig:
    return FBConfig.from_data({
        "z_dim": Z_DIM,
        "forward": {"hidden": 256, "depth": 1, "embed_depth": 2, "ensemble": 1, "keys": ["state"]},
        "backward": {"hidden": 128, "hidden_layers": 1, "keys": ["state"]},
        "actor": {"hidden": 128, "depth": 1, "embed_depth": 2, "keys": ["state"]},
        "batch_size": 256, "discount": GAMMA, "normalizer_momentum": 0.01,
        "lr_f": 3e-3, "lr_b": 1e-3, "lr_actor": 1e-3, "fb_target_tau": 0.05, "ortho_coef": 1.0,
        # wide TD-target / actor-loss noise (0.5 beat 0.2 and 0.3 in tuning): the actor is scored on a
        # neighbourhood of its action, which discourages near-ties between moves; the clip (0.9 < half the
        # ±1 gap) never flips the move of a saturated action
        "actor_std": 0.5, "stddev_clip": 0.9,
        # each sample's z is freshly mixed: half B(s') of a shuffled next state, half uniform on the sphere
        "train_goal_ratio": 0.5, "relabel_ratio": 1.0, "seq_length": 1,
        "reg_coeff": 0.0, "reg_coeff_aux": 0.0, "expert_asm_ratio": 0.0, "rollout_expert_trajectories": False,
    })


#: the learner's paths as far as a CPU runs them: eager float32, bfloat16 hidden layers, and those compiled
#: (torch.compile; CUDA graphs need a GPU, and benchmarks/train_throughput.py checks them against this eager one)
LEARNER_PATHS = {"float32": (None, False), "bfloat16": (torch.bfloat16, False),
                 "bfloat16-compiled": (torch.bfloat16, True)}


def _new_agent(compute_dtype: torch.dtype | None = None, compile: bool = False) -> FBAgent:
    ctx = AgentContext(obs_dims={"state": S}, action_dim=A, aux_names=(), device=torch.device("cpu"), seed=SEED,
                       expert=None, compute_dtype=compute_dtype, compile=compile)
    with torch.random.fork_rng():  # network initialisation draws from the global generator
        torch.manual_seed(SEED)
        return FBAgent(_config(), ctx)


def _collect() -> tuple[ReplayBuffer, np.ndarray]:
    """Random walks as trajectories (slot t + 1 holds the successor of slot t); returns the buffer and the
    cells visited, (STEPS, WALKERS)."""
    g = torch.Generator().manual_seed(SEED + 1)
    replay = ReplayBuffer(WALKERS * STEPS, WALKERS, torch.device("cpu"))
    nxt = torch.from_numpy(NEXT)
    cell = torch.randint(S, (WALKERS,), generator=g)
    cells = []
    for _ in range(STEPS):
        move = torch.randint(A, (WALKERS,), generator=g)
        action = CANONICAL[move] + 0.2 * torch.randn(WALKERS, A, generator=g)
        uniform = torch.rand(WALKERS, generator=g) < 0.5
        action = torch.where(uniform[:, None], torch.rand(WALKERS, A, generator=g) * 2 - 1, action).clamp(-0.99, 0.99)
        replay.add({"obs/state": EYE[cell], "action": action, "z": torch.zeros(WALKERS, Z_DIM),
                    "terminated": torch.zeros(WALKERS, dtype=torch.bool)}, torch.zeros(WALKERS, dtype=torch.bool))
        cells.append(cell.numpy().copy())
        cell = nxt[cell, action.argmax(-1)]  # the environment's rule: move = argmax(a)
    return replay, np.stack(cells)


@dataclass
class Setup:
    agent: FBAgent  # trained
    untrained: FBAgent  # same initialisation, no update
    samples: torch.Tensor  # one-hot next states drawn from the replay: what reward inference sees
    sample_cells: np.ndarray
    rho: np.ndarray  # (S,) distribution of the next states the FB loss samples


@pytest.fixture(scope="module", params=list(LEARNER_PATHS))
def setup(request: pytest.FixtureRequest) -> Iterator[Setup]:
    # One thread for this module: with networks this small it is the fastest setting (more threads only add
    # synchronisation, and oversubscribed cores make it many times slower), and the trained agent then does
    # not depend on the machine's core count.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        replay, cells = _collect()
        path = LEARNER_PATHS[request.param]
        agent = _new_agent(*path)
        for _ in range(UPDATES):
            agent.update(replay)
        batch = replay.sample(INFERENCE_SAMPLES, generator=torch.Generator().manual_seed(SEED + 2),
                              next_keys=("obs/state",))
        samples = batch["next/obs/state"]
        rho = np.bincount(cells[1:].ravel(), minlength=S) / cells[1:].size  # successors of every stored row
        yield Setup(agent, _new_agent(*path), samples, samples.argmax(-1).numpy(), rho)
    finally:
        torch.set_num_threads(threads)


# ---------------------------------------------------------------------------------------- exact solutions
def _transition(move_probs: np.ndarray) -> np.ndarray:
    """(S, A) probabilities of each move per cell → (S, S) cell transition matrix."""
    p = np.zeros((S, S))
    for k in range(A):
        np.add.at(p, (np.arange(S), NEXT[:, k]), move_probs[:, k])
    return p


def _one_hot(moves: np.ndarray) -> np.ndarray:
    return np.eye(A)[moves]


RANDOM_POLICY = np.full((S, A), 1.0 / A)


def _policy_value(move_probs: np.ndarray, r: np.ndarray) -> np.ndarray:
    """V^π = P r + γ P V^π, solved exactly."""
    p = _transition(move_probs)
    return np.linalg.solve(np.eye(S) - GAMMA * p, p @ r)


def _optimal_value(r: np.ndarray) -> np.ndarray:
    v = np.zeros(S)
    for _ in range(500):  # γ^500 ≈ 1e-23: converged
        v = (r[NEXT] + GAMMA * v[NEXT]).max(1)
    return v


def _successor_measure(moves: np.ndarray) -> np.ndarray:
    """M^π(s, a, s') for the canonical action of each move a and the deterministic policy `moves`, as
    (S·A, S): the first step goes to NEXT[s, a], then π: M(s, a, ·) = row NEXT[s, a] of (I − γ P_π)^−1."""
    inverse = np.linalg.inv(np.eye(S) - GAMMA * _transition(_one_hot(moves)))
    return inverse[NEXT].reshape(S * A, S)


def _return_ratio(move_probs: np.ndarray, r: np.ndarray) -> float:
    """Return from a uniformly random start cell, as a fraction of the optimum (rewards ≥ 0 here). For a goal,
    arriving k steps late costs a factor γ^k, so 0.9 allows about one wasted step on average."""
    return float(_policy_value(move_probs, r).mean() / _optimal_value(r).mean())


def _normalised_return(move_probs: np.ndarray, r: np.ndarray) -> float:
    """(V^π − V^random) / (V* − V^random) from a uniform start: 0 for a random policy, 1 for an optimal one
    (meaningful for rewards of any sign, unlike the plain ratio)."""
    v, v_star, v_rand = (_policy_value(move_probs, r).mean(), _optimal_value(r).mean(),
                         _policy_value(RANDOM_POLICY, r).mean())
    return float((v - v_rand) / (v_star - v_rand))


# ------------------------------------------------------------------------------------- the agent's side
def _infer(agent: FBAgent, setup: Setup, r: np.ndarray) -> torch.Tensor:
    """z from samples only: the sampled next states and the reward observed at each."""
    rewards = torch.from_numpy(r[setup.sample_cells]).float()
    return agent.infer_reward({"state": setup.samples}, rewards)


def _greedy(agent: FBAgent, z: torch.Tensor) -> np.ndarray:
    """π_z as a deterministic policy: the move of the actor's mean action in every cell, one-hot (S, A)."""
    return _one_hot(agent.act({"state": EYE}, z.expand(S, -1)).argmax(-1).numpy())


def _fb_measure(agent: FBAgent, z: torch.Tensor, rho: np.ndarray) -> np.ndarray:
    """F(s, a, z)ᵀB(s')·ρ(s') for every cell s, canonical action a and cell s', as (S·A, S)."""
    n = agent.nets
    with torch.no_grad():
        obs = n.normalizer({"state": EYE.repeat_interleave(A, 0)})["state"]
        f = n.forward_map(obs, z.expand(S * A, -1), CANONICAL.repeat(S, 1)).mean(0)  # ensemble mean
        b = n.backward_map(n.normalizer({"state": EYE})["state"])
    return (f @ b.T).double().numpy() * rho[None]


def _goal(g: int) -> np.ndarray:
    return (np.arange(S) == g).astype(float)


# ------------------------------------------------------------------------------------------------ tests
def test_exact_solutions_are_right():
    """The yardstick itself: V* of a goal is γ^(d−1)/(1−γ) at Manhattan distance d ≥ 1 (1/(1−γ) on the goal,
    where one stays), no policy beats it, and every successor measure has total mass 1/(1−γ)."""
    rows, cols = np.divmod(np.arange(S), SIDE)
    for g in (0, 14, 35):
        d = np.abs(rows - rows[g]) + np.abs(cols - cols[g])
        np.testing.assert_allclose(_optimal_value(_goal(g)), GAMMA ** np.maximum(d - 1, 0) / (1 - GAMMA))
    rng = np.random.default_rng(0)
    r = rng.standard_normal(S)
    for moves in (rng.integers(A, size=S), np.zeros(S, dtype=np.int64)):
        assert (_policy_value(_one_hot(moves), r) <= _optimal_value(r) + 1e-9).all()
        np.testing.assert_allclose(_successor_measure(moves).sum(1), 1 / (1 - GAMMA))


def test_zero_shot_goal_rewards_reach_90_percent_of_optimal(setup: Setup):
    """Every cell as a goal, r(s) = 1[s = g]: z inferred from reward samples, π_z evaluated exactly, mean return
    ratio ≥ 0.9. A random policy and the untrained agent's π_z score below 0.1 (both ≈ 0.04)."""
    def ratios(agent: FBAgent) -> np.ndarray:
        return np.array([_return_ratio(_greedy(agent, _infer(agent, setup, _goal(g))), _goal(g)) for g in range(S)])

    trained, untrained = ratios(setup.agent), ratios(setup.untrained)
    random = np.mean([_return_ratio(RANDOM_POLICY, _goal(g)) for g in range(S)])
    report = (f"trained {trained.mean():.3f} (worst goal {trained.min():.3f}), untrained {untrained.mean():.3f}, "
              f"random policy {random:.3f}")
    print("goal rewards, return / optimal:", report)
    assert trained.mean() >= 0.9, report
    assert random < 0.1 and untrained.mean() < 0.1, report


def test_composite_rewards_generalise_well_above_random(setup: Setup):
    """Rewards that are no training latent: two goals worth 1 and 0.5 (optimum trades distance against worth),
    and dense N(0, 1) rewards per cell. These stay below 90 %: on the dense ones F's own greedy choice among
    the five canonical actions scores ≈ 0.8 normalised, the actor (whose tanh saturates, often with two
    coordinates near +1, so its argmax is a near-tie) ≈ 0.4. The floors sit under the worst of eight seeds
    (0.67 and 0.32) and far above the untrained agent (≈ 0)."""
    rng = np.random.default_rng(7)
    two_goal = []
    for _ in range(10):
        g1, g2 = rng.choice(S, 2, replace=False)
        two_goal.append(_goal(g1) + 0.5 * _goal(g2))
    dense = [rng.standard_normal(S) for _ in range(10)]

    def scores(agent: FBAgent) -> tuple[float, float]:
        return (float(np.mean([_return_ratio(_greedy(agent, _infer(agent, setup, r)), r) for r in two_goal])),
                float(np.mean([_normalised_return(_greedy(agent, _infer(agent, setup, r)), r) for r in dense])))

    (two, dns), (two_0, dns_0) = scores(setup.agent), scores(setup.untrained)
    two_rand = np.mean([_return_ratio(RANDOM_POLICY, r) for r in two_goal])
    report = (f"two goals (return / optimal): trained {two:.3f}, untrained {two_0:.3f}, random {two_rand:.3f}; "
              f"dense (normalised, random = 0): trained {dns:.3f}, untrained {dns_0:.3f}")
    print(report)
    assert two >= 0.5 and two_0 < 0.2 and two_rand < 0.1, report
    assert dns >= 0.2 and abs(dns_0) < 0.15, report


def test_fb_approximates_the_exact_successor_measure(setup: Setup):
    """For 8 goal latents and 8 random latents z, F(s, a, z)ᵀB(s')ρ(s') against the exact M^{π_z}(s, a, s')
    of the actor's greedy policy, over all 36 × 5 × 36 entries: Pearson correlation, total discounted mass
    (exactly 1/(1−γ) per (s, a)), and for goals the goal column, i.e. the Q-function of that goal's reward.
    The learned measure gets the transient mass right but underestimates the spike where π_z parks (≈ 2.3 of
    ≈ 6.6 at the goal after 1200 updates, 3.0 after 3000, when the goal correlation is 0.77 instead of 0.69),
    hence the moderate correlation floor. Eight seeds: correlation 0.58–0.63, mass 0.90–0.98, goal column
    0.82–0.93; the untrained agent is near 0 on all three."""
    gen = torch.Generator().manual_seed(SEED + 3)
    random_z = project_z(torch.randn(8, Z_DIM, generator=gen))  # uniform on the latent sphere
    goals = list(range(0, S, 5))

    def measure_stats(agent: FBAgent) -> tuple[float, float, float]:
        corr, mass, goal_col = [], [], []
        latents = [(g, _infer(agent, setup, _goal(g))) for g in goals] + [(None, z) for z in random_z]
        for g, z in latents:
            exact = _successor_measure(_greedy(agent, z).argmax(-1))
            learned = _fb_measure(agent, z, setup.rho)
            corr.append(np.corrcoef(learned.ravel(), exact.ravel())[0, 1])
            mass.append(learned.sum(1).mean() * (1 - GAMMA))
            if g is not None:
                goal_col.append(np.corrcoef(learned[:, g], exact[:, g])[0, 1])
        return float(np.mean(corr)), float(np.mean(mass)), float(np.mean(goal_col))

    (corr, mass, goal_col), (corr_0, mass_0, goal_col_0) = measure_stats(setup.agent), measure_stats(setup.untrained)
    report = (f"correlation {corr:.3f} (untrained {corr_0:.3f}), mass / (1/(1−γ)) {mass:.3f} (untrained "
              f"{mass_0:.3f}), goal-column correlation {goal_col:.3f} (untrained {goal_col_0:.3f})")
    print("successor measure:", report)
    assert corr >= 0.45 and abs(corr_0) < 0.15, report
    assert 0.8 <= mass <= 1.2 and not 0.8 <= mass_0 <= 1.2, report
    assert goal_col >= 0.75 and abs(goal_col_0) < 0.3, report
