"""The TeCH agent on a problem whose answers are known exactly: a deterministic 6×6 grid.

The agent is the plugin's own `TeCHAgent` (no discriminator, auxiliary critic or expert data), with small
networks set through `TeCHConfig`; it learns only through `TeCHAgent.update` on replay buffers of random walks.
What it should learn is known in closed form here: the temporal distance between two cells is their shortest-path
(Manhattan) distance, and whether a goal is reached follows from the actor's greedy move in each cell.

* The goal encoder φ, trained by TLDR's constrained objective in the unprojected ("free") geometry, orders state
  pairs like the true distances: Spearman's ρ between ||φ(s) − φ(g)|| and the shortest-path distance over all
  630 pairs of cells is ≥ 0.9. (The best a Euclidean embedding can do is the flat grid, ρ = 0.974: Euclidean
  distance is not monotone in Manhattan distance.)
* With z = infer_goal(g) = φ(g), the actor's greedy policy, followed exactly, reaches g within
  2·d(s, g) + 2 steps for ≥ 90 % of the (start, goal) pairs over held-out goals g and all other start cells s.
* The reference's projected form ("sphere") and "future" pseudo-goals are only reported (printed and recorded
  as test properties), not asserted.

Each asserted check is also run on an untrained agent of the same initialisation and must fail there.

The MDP. Cells s = 6·row + col, observed one-hot (36 wide; the agent's normalizer rescales it). Four moves (up,
down, left, right); a move into a wall stays put. The action is continuous, a ∈ (−1, 1)², and moves along the
axis of the larger |a_i|, in its sign's direction: a 2-D action whose saturated corners still name one move (a
5-wide argmax action, as in the FB test, left the actor near-ties between two saturated coordinates and was
markedly less reliable). Data: 64 walkers × 300 steps of uniformly random moves in episodes of 100 steps, each
starting in a random cell; half of the stored actions are the move's canonical action (±0.7 on its axis) plus
noise, half uniform in the box, so that the critic sees the whole box the actor can reach.

Training, in the agent's two phases (`te_pretrain_env_steps` is compared with len(replay)):

1. TE-only pretraining: 600 updates on a buffer one vector step short of the threshold (the walks without
   their last step): only φ and λ learn, with in-batch pseudo-goals (TLDR's and the reference's: another
   sample's next state, i.e. a random buffer cell). "future" pseudo-goals (s_{t+k}, k geometric with mean 10)
   order pairs worse here (ρ 0.74-0.88 over seven seeds): a random walk moves ≈ √k cells in k steps, so cells
   more than a few apart are rarely pushed apart and the embedding folds.
2. RL: 1500 updates on the full buffer, whose stored rollout latents are φ(g) of *training* goals g (one per
   walker, redrawn every 10 steps: rollouts commanded with goal latents from a z buffer but acting by the random
   walk, since TeCH learns off-policy), relabeled with probability 0.3 to random sphere latents (the agent's
   mixture with `train_goal_ratio` = 0). φ is frozen here (`te_during_rl` = false), so the stored latents stay
   those of the encoder that is evaluated.

Held-out goals: the 9 cells with (row + 2·col) mod 4 = 1 (five on the border, no two adjacent) are never a
training latent. The agent's own goal latents (`train_goal_ratio`: φ of random buffer states, which would
include every cell) are off, and the stored latents use the other 27 cells only. Each held-out cell still
appears as a state and as a TE pseudo-goal, so φ knows it; what is new is z = φ(g) for the actor and critic,
which must interpolate between the latents of the goal's neighbours. That is the hard part: at a neighbour n of
g the latents seen were φ(n) (stay, i.e. a wall move on the border) and φ of cells beyond g (move), and φ(g)
lies between them. Where it fails, it is that: the actor keeps the wall move at a border neighbour of g.

Scale: φ 64 wide, actor and critic (one member) 64 wide with one residual block, z_dim 4, batch 512, γ = 0.2.
The progress reward ||z − φ(s)|| − ||z − φ(s')|| telescopes, so with a good φ a short horizon suffices (the
exact optimal policy of the learned φ's reward reaches every goal), and a wrong move next to the goal costs
∝ 1 − γ: γ = 0.5 was less reliable, 0.7-0.9 much worse. One thread, ≈ 65 s for the module (half of it the
reported sphere run).

Seven seeds (0-6), free geometry, in-batch pseudo-goals: ρ 0.955-0.959 (this seed 0.956); held-out goal
reaching 0.943-1.000 for six seeds (this one 0.965) and 0.813 for seed 6, training goals 0.96-0.99; the
untrained agent ρ −0.06-0.13 and held-out 0.03-0.15. Reported forms: sphere with in-batch goals (seeds 0-3) ρ
0.67-0.75, actor held-out 0.55-0.76, its φ's optimal policy 0.73-0.80; a one-step latent distance is ≈ 1.3 of
the sphere's diameter 4, so distances saturate after ~2-3 steps, as the dossier predicts. Free with future goals
ρ 0.74-0.88 (TE only; trained through RL, seed 0 reached 0.49 of held-out pairs); sphere with future goals ρ ≈ 0
(−0.04-0.04), its optimal policy 0.34-0.42.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from scipy.stats import spearmanr
from ufo_tech.agent import TeCHAgent
from ufo_tech.config import TeCHConfig

from ufo_core.protocols import AgentContext
from ufo_core.train.replay import ReplayBuffer

SIDE = 6
S = SIDE * SIDE
MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))  # up, down, left, right (row, col)
A = len(MOVES)
Z_DIM = 4
GAMMA = 0.2
WALKERS, STEPS, EPISODE = 64, 300, 100
LABEL_EVERY = 10  # steps between redraws of a walker's stored goal latent
TE_UPDATES, RL_UPDATES = 600, 1500
SEED = 0

EYE = torch.eye(S)
ROWS, COLS = np.divmod(np.arange(S), SIDE)
#: the action the data use for each move: ±0.7 on its axis
CANONICAL = 0.7 * torch.tensor([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
HELD_OUT = [s for s in range(S) if (ROWS[s] + 2 * COLS[s]) % 4 == 1]
TRAIN_GOALS = [s for s in range(S) if s not in HELD_OUT]


def _next_cells() -> np.ndarray:
    """NEXT[s, k]: the cell after move k from cell s."""
    nxt = np.zeros((S, A), dtype=np.int64)
    for s in range(S):
        for k, (dr, dc) in enumerate(MOVES):
            r, c = ROWS[s] + dr, COLS[s] + dc
            nxt[s, k] = r * SIDE + c if 0 <= r < SIDE and 0 <= c < SIDE else s
    return nxt


NEXT = _next_cells()


def _shortest_paths() -> np.ndarray:
    """DIST[s, g]: the number of moves from s to g, by breadth-first search over NEXT."""
    dist = np.full((S, S), -1, dtype=np.int64)
    for s in range(S):
        dist[s, s], frontier, k = 0, [s], 0
        while frontier:
            k += 1
            frontier = [c for c in {int(n) for f in frontier for n in NEXT[f]} if dist[s, c] < 0]
            dist[s, frontier] = k
    return dist


DIST = _shortest_paths()
PAIRS = np.triu_indices(S, 1)


def decode(action: torch.Tensor) -> torch.Tensor:
    """The environment's rule: the move along the axis of the larger |a_i|, in its sign's direction."""
    vertical = action[..., 0].abs() >= action[..., 1].abs()
    return torch.where(vertical, (action[..., 0] >= 0).long(), 2 + (action[..., 1] >= 0).long())


def _config(geometry: str = "free", pseudo_goals: str = "in_batch") -> TeCHConfig:
    return TeCHConfig.from_data({
        "latent_geometry": geometry, "pseudo_goals": pseudo_goals, "z_dim": Z_DIM,
        "goal_encoder": {"hidden": 64, "hidden_layers": 1, "keys": ["state"]},
        "actor": {"hidden": 64, "depth": 1, "embed_depth": 2, "keys": ["state"]},
        "critic": {"hidden": 64, "depth": 1, "embed_depth": 2, "ensemble": 1, "keys": ["state"]},
        "batch_size": 512, "discount": GAMMA, "seq_length": 1,
        # TE: raised learning rates for a 600-update phase; λ starts near its equilibrium (≈ 1-3 here) rather
        # than at the reference's 3000, which would take thousands of dual steps to come down
        "lr_goal_encoder": 1e-3, "lr_dual": 1e-2, "dual_lam_init": 10.0,
        "te_pretrain_env_steps": WALKERS * STEPS, "te_during_rl": False,
        # RL: wide target/actor-loss noise (0.7 beat 0.2-0.5 and 1.0 in tuning), the critic's mean (no pessimism)
        "lr_actor": 1e-3, "lr_critic": 3e-3, "critic_target_tau": 0.05, "actor_std": 0.7, "stddev_clip": 1.0,
        "actor_pessimism": 0.0, "critic_pessimism": 0.0,
        # latents: the stored (training-goal) latents, 30 % relabeled to random sphere points, no φ(buffer) goals
        "train_goal_ratio": 0.0, "relabel_ratio": 0.3,
        "disc_reward_coef": 0.0, "reg_coeff_aux": 0.0, "expert_asm_ratio": 0.0, "rollout_expert_trajectories": False,
    })


#: the learner's paths as far as a CPU runs them: eager float32, bfloat16 hidden layers, and those compiled
#: (torch.compile; CUDA graphs need a GPU, and benchmarks/train_throughput.py checks them against this eager one)
LEARNER_PATHS = {"float32": (None, False), "bfloat16": (torch.bfloat16, False),
                 "bfloat16-compiled": (torch.bfloat16, True)}


def _new_agent(cfg: TeCHConfig, seed: int, compute_dtype: torch.dtype | None = None,
               compile: bool = False) -> TeCHAgent:
    ctx = AgentContext(obs_dims={"state": S}, action_dim=2, aux_names=(), device=torch.device("cpu"), seed=seed,
                       expert=None, compute_dtype=compute_dtype, compile=compile)
    with torch.random.fork_rng():  # network initialisation draws from the global generator
        torch.manual_seed(seed)
        return TeCHAgent(cfg, ctx)


def _collect(seed: int, steps: int, latents: Callable[[], torch.Tensor] | None = None) -> ReplayBuffer:
    """The random walks (the same ones for any `steps`: a prefix), as trajectories in a buffer of capacity
    WALKERS·STEPS; `latents()` gives each walker's stored z every LABEL_EVERY steps (zeros if None)."""
    g = torch.Generator().manual_seed(seed + 1)
    replay = ReplayBuffer(WALKERS * STEPS, WALKERS, torch.device("cpu"))
    nxt = torch.from_numpy(NEXT)
    cell = torch.randint(S, (WALKERS,), generator=g)
    z = torch.zeros(WALKERS, Z_DIM)
    for t in range(steps):
        if latents is not None and t % LABEL_EVERY == 0:
            z = latents()
        move = torch.randint(A, (WALKERS,), generator=g)
        action = CANONICAL[move] + 0.2 * torch.randn(WALKERS, 2, generator=g)
        uniform = torch.rand(WALKERS, generator=g) < 0.5
        action = torch.where(uniform[:, None], torch.rand(WALKERS, 2, generator=g) * 2 - 1, action).clamp(-0.99, 0.99)
        done = torch.full((WALKERS,), (t + 1) % EPISODE == 0)
        replay.add({"obs/state": EYE[cell], "action": action, "z": z,
                    "terminated": torch.zeros(WALKERS, dtype=torch.bool)}, done)
        cell = nxt[cell, decode(action)]
        cell = torch.where(done, torch.randint(S, (WALKERS,), generator=g), cell)  # next episode's start
    return replay


def train(geometry: str = "free", pseudo_goals: str = "in_batch", *, seed: int = SEED, rl: bool = True,
          compute_dtype: torch.dtype | None = None, compile: bool = False) -> tuple[TeCHAgent, TeCHAgent]:
    """(trained agent, untrained agent of the same initialisation): TE-only pretraining, then (if `rl`) RL
    with stored latents of the training goals."""
    cfg = _config(geometry, pseudo_goals)
    agent = _new_agent(cfg, seed, compute_dtype, compile)
    pretrain = _collect(seed, STEPS - 1)
    for _ in range(TE_UPDATES):
        agent.update(pretrain)
    assert not agent.rl_started
    if rl:
        phi = agent.infer_goal({"state": EYE[TRAIN_GOALS]})
        g = torch.Generator().manual_seed(seed + 2)
        replay = _collect(seed, STEPS, lambda: phi[torch.randint(len(TRAIN_GOALS), (WALKERS,), generator=g)])
        for _ in range(RL_UPDATES):
            agent.update(replay)
        assert agent.rl_started
    return agent, _new_agent(cfg, seed, compute_dtype, compile)


# ---------------------------------------------------------------------------------------- exact answers
def latent_spearman(agent: TeCHAgent) -> float:
    """Spearman's ρ between ||φ(s) − φ(g)|| and the shortest-path distance, over all pairs of distinct cells."""
    phi = agent.infer_goal({"state": EYE}).double().numpy()
    latent = np.linalg.norm(phi[:, None] - phi[None], axis=-1)
    return float(spearmanr(latent[PAIRS], DIST[PAIRS]).statistic)


def _reaches(moves: np.ndarray, start: int, goal: int) -> bool:
    """Whether the deterministic policy `moves` (S,) gets from start to goal within 2·d + 2 steps."""
    cell = start
    for _ in range(2 * DIST[start, goal] + 2):
        cell = NEXT[cell, moves[cell]]
        if cell == goal:
            return True
    return False


def _success(policy: Callable[[int], np.ndarray], goals: list[int]) -> float:
    """The fraction of (start, goal) pairs, start ≠ goal, that `policy(goal)` (moves per cell) reaches."""
    hits = [_reaches(policy(g), s, g) for g in goals for s in range(S) if s != g]
    return float(np.mean(hits))


def actor_success(agent: TeCHAgent, goals: list[int]) -> float:
    """The actor's greedy policy π(s, φ(g)) per goal, as moves per cell, followed exactly."""
    z = agent.infer_goal({"state": EYE})

    def policy(goal: int) -> np.ndarray:
        return decode(agent.act({"state": EYE}, z[goal].expand(S, -1))).numpy()
    return _success(policy, goals)


def optimal_success(agent: TeCHAgent, goals: list[int]) -> float:
    """The same for the exact optimal policy of the progress reward ||φ(g) − φ(s)|| − ||φ(g) − φ(s')|| at
    discount γ (value iteration): what a perfect actor could reach with this φ."""
    phi = agent.infer_goal({"state": EYE}).double().numpy()

    def policy(goal: int) -> np.ndarray:
        to_goal = np.linalg.norm(phi - phi[goal], axis=-1)
        reward, v = to_goal[:, None] - to_goal[NEXT], np.zeros(S)
        for _ in range(100):  # γ^100 ≈ 1e-30: converged
            q = reward + GAMMA * v[NEXT]
            v = q.max(1)
        return q.argmax(1)
    return _success(policy, goals)


@dataclass
class Run:
    agent: TeCHAgent
    untrained: TeCHAgent


@pytest.fixture(scope="module")
def one_thread() -> Iterator[None]:
    # With networks this small one thread is the fastest setting (more only add synchronisation, and
    # oversubscribed cores make it many times slower), and the result then does not depend on the core count.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


@pytest.fixture(scope="module", params=list(LEARNER_PATHS))
def free(one_thread: None, request: pytest.FixtureRequest) -> Run:
    compute_dtype, compile = LEARNER_PATHS[request.param]
    return Run(*train("free", "in_batch", compute_dtype=compute_dtype, compile=compile))


# ------------------------------------------------------------------------------------------------ tests
def test_exact_answers_are_right():
    """The yardsticks: shortest paths are Manhattan distances, each canonical action decodes to its move, the
    flat grid's Spearman ρ is the 0.974 quoted above, and the greedy path along DIST reaches every goal."""
    np.testing.assert_array_equal(DIST, np.abs(ROWS[:, None] - ROWS) + np.abs(COLS[:, None] - COLS))
    np.testing.assert_array_equal(decode(CANONICAL).numpy(), np.arange(A))
    np.testing.assert_array_equal(decode(torch.tensor([[0.9, -0.95], [-0.99, 0.3]])).numpy(), [2, 0])
    flat = np.hypot(ROWS[:, None] - ROWS, COLS[:, None] - COLS)
    assert spearmanr(flat[PAIRS], DIST[PAIRS]).statistic == pytest.approx(0.974, abs=1e-3)
    assert len(HELD_OUT) == 9 and not (DIST[np.ix_(HELD_OUT, HELD_OUT)] == 1).any()
    assert _success(lambda g: DIST[NEXT, g].argmin(1), list(range(S))) == 1.0
    assert _success(lambda g: np.zeros(S, dtype=np.int64), list(range(S))) < 0.2  # "always up"


def test_latent_distances_rank_like_shortest_paths(free: Run):
    """Free geometry, in-batch pseudo-goals: ρ ≥ 0.9 over all 630 pairs; an untrained φ is far below."""
    trained, untrained = latent_spearman(free.agent), latent_spearman(free.untrained)
    print(f"latent distance vs shortest path, Spearman ρ: trained {trained:.3f}, untrained {untrained:.3f}")
    assert trained >= 0.9, trained
    assert untrained < 0.5, untrained


def test_goal_latents_reach_held_out_goals(free: Run):
    """z = φ(g) for the 9 held-out goals, the actor's greedy policy from each of the 35 other cells: ≥ 90 % of
    the 315 pairs reach g within 2·d + 2 steps; the untrained agent reaches far fewer."""
    held, held_0 = actor_success(free.agent, HELD_OUT), actor_success(free.untrained, HELD_OUT)
    train_goals, optimal = actor_success(free.agent, TRAIN_GOALS), optimal_success(free.agent, HELD_OUT)
    report = (f"held-out goals {held:.3f} (untrained {held_0:.3f}), training goals {train_goals:.3f}, "
              f"optimal policy of the learned φ {optimal:.3f}")
    print("goal reaching, pairs reached:", report)
    assert held >= 0.9, report
    assert held_0 < 0.5, report


@pytest.mark.parametrize(("geometry", "pseudo_goals", "rl"), [("sphere", "in_batch", True),
                                                               ("free", "future", False),
                                                               ("sphere", "future", False)])
def test_other_forms_are_reported(one_thread: None, record_property: Callable[[str, object], None], geometry: str,
                                  pseudo_goals: str, rl: bool):
    """Reported, not asserted: the reference's projected φ ("sphere": radius √d, mean-over-dims step² ≤ 1, so
    one step may cross half the diameter) and "future" pseudo-goals. Same schedule; the "future" forms run
    the TE phase only (time), so their actor is not scored, but the optimal policy of their φ is."""
    agent, _ = train(geometry, pseudo_goals, rl=rl)
    phi = agent.infer_goal({"state": EYE}).numpy()
    latent = np.linalg.norm(phi[:, None] - phi[None], axis=-1)
    numbers = {"spearman": latent_spearman(agent), "optimal_held_out": optimal_success(agent, HELD_OUT),
               "one_step": float(latent[DIST == 1].mean()), "max": float(latent.max())}
    if rl:
        numbers |= {"actor_held_out": actor_success(agent, HELD_OUT),
                    "actor_training_goals": actor_success(agent, TRAIN_GOALS)}
    print(f"{geometry}/{pseudo_goals}:", ", ".join(f"{k} {v:.3f}" for k, v in numbers.items()))
    for k, v in numbers.items():
        record_property(f"{geometry}_{pseudo_goals}_{k}", v)
    assert all(math.isfinite(v) for v in numbers.values()), numbers
