"""The recorded learn step (`ufo_core.agents.cuda_graph`) against the eager one. CUDA graphs need a GPU, so these
tests run only where one is present (the CPU CI skips them; benchmarks/train_throughput.py runs the same check
on the paper networks). On a CPU, the input checks and the refusal to record are still tested."""

from __future__ import annotations

import copy

import pytest
import torch
from ufo_fb.agent import FBAgent
from ufo_fb.config import FBConfig

from ufo_core.agents.cuda_graph import GraphedStep
from ufo_core.env.config import DomainRandomization, EnvConfig, ObservationNoise
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.motion.library import MotionLibrary
from ufo_core.protocols import AgentContext
from ufo_core.train.expert import ExpertMotions
from ufo_core.train.replay import ReplayBuffer

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA graphs need a CUDA device")
OBS, ACT, Z = 12, 4, 8


def test_recording_without_cuda_is_refused_with_the_setting_to_change() -> None:
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(ValueError, match=r"train\.cuda_graphs=false"):
        GraphedStep(lambda inputs: inputs, enabled=True)


def test_eager_steps_run_the_function_each_call() -> None:
    calls = []
    step = GraphedStep(lambda inputs: calls.append(1) or {"y": inputs["x"] * 2}, enabled=False)
    for _ in range(5):
        out = step({"x": torch.ones(3)})
    assert len(calls) == 5 and torch.equal(out["y"], torch.full((3,), 2.0))


def _agent(device: torch.device, graphs: bool) -> FBAgent:
    cfg = FBConfig.from_data({
        "z_dim": Z, "batch_size": 64, "seq_length": 1,
        "forward": {"hidden": 64, "depth": 1, "embed_depth": 2, "ensemble": 2, "keys": ["state"]},
        "backward": {"hidden": 32, "hidden_layers": 1, "keys": ["state"]},
        "actor": {"hidden": 32, "depth": 1, "embed_depth": 2, "keys": ["state"]},
        "reg_coeff": 0.0, "reg_coeff_aux": 0.0, "expert_asm_ratio": 0.0, "rollout_expert_trajectories": False})
    ctx = AgentContext(obs_dims={"state": OBS}, action_dim=ACT, aux_names=(), device=device, seed=3, expert=None,
                       cuda_graphs=graphs)
    torch.manual_seed(0)
    return FBAgent(cfg, ctx)


def _replay(device: torch.device, obs_dims: dict[str, int] | None = None, action_dim: int = ACT,
            aux_names: tuple[str, ...] = ()) -> ReplayBuffer:
    g = torch.Generator(device=device).manual_seed(1)
    replay = ReplayBuffer(16 * 32, 16, device)
    for _ in range(32):
        rows = {f"obs/{k}": torch.randn(16, d, generator=g, device=device)
                for k, d in (obs_dims or {"state": OBS}).items()}
        rows |= {f"aux/{name}": torch.rand(16, generator=g, device=device) for name in aux_names}
        replay.add(rows | {"action": torch.rand(16, action_dim, generator=g, device=device) * 2 - 1,
                           "z": torch.zeros(16, Z, device=device),
                           "terminated": torch.zeros(16, dtype=torch.bool, device=device)},
                   torch.zeros(16, dtype=torch.bool, device=device))
    return replay


def _assert_same_learning(eager: FBAgent, graphed: FBAgent, replay: ReplayBuffer, updates: int = 12) -> None:
    """Same initial state, replay and random streams: the metrics of every update (3 eager warm-ups, the
    recording, then replays) match the eager agent's, and so do the parameters afterwards."""
    graphed.load_state_dict(copy.deepcopy(eager.state_dict()))
    for _ in range(updates):  # both learners use the same TF32 setting, so their arithmetic is the same
        a, b = eager.update(replay), graphed.update(replay)
        for k in a:
            torch.testing.assert_close(b[k], a[k], rtol=1e-4, atol=1e-5, msg=k)
    for (name, p), q in zip(eager.nets.named_parameters(), graphed.nets.parameters(), strict=True):
        torch.testing.assert_close(q, p, rtol=1e-4, atol=1e-5, msg=name)
    assert graphed._learner._recorded  # the step was recorded, not run eagerly throughout


@cuda
def test_the_recorded_update_learns_what_the_eager_one_does() -> None:
    device = torch.device("cuda")
    _assert_same_learning(_agent(device, False), _agent(device, True), _replay(device))


@cuda
def test_the_recorded_cpr_update_with_the_aux_critic_learns_what_the_eager_one_does(robot, sim) -> None:
    """The UFO FB preset's update: discriminator with its gradient penalty (a double backward), expert-window
    latents, the discriminator and aux critics and the aux reward scaler, all inside the recorded step. Expert
    windows come from the synthetic motion library of a two-world G1 environment, drawn on the GPU."""
    device = torch.device("cuda")
    env = HumanoidEnv(robot, EnvConfig(num_envs=2, backend="mujoco", threads=1, noise=ObservationNoise(enabled=False),
                                       domain_rand=DomainRandomization.off()), MotionLibrary.synthetic(robot), sim=sim)
    small = {"hidden": 64, "depth": 1, "embed_depth": 2}
    cfg = FBConfig.from_data({
        "z_dim": Z, "batch_size": 64, "forward": small, "critic": small, "aux_critic": small, "actor": small,
        "backward": {"hidden": 32}, "discriminator": {"hidden": 32, "hidden_layers": 2},
        "rollout_expert_trajectories": False})
    aux = tuple(env.aux_names)

    def agent(graphs: bool) -> FBAgent:
        ctx = AgentContext(obs_dims=env.observation_dims, action_dim=env.spec.num_joints, aux_names=aux,
                           device=device, seed=3, expert=ExpertMotions(env, seed=5, device=device), cuda_graphs=graphs)
        torch.manual_seed(0)
        return FBAgent(cfg, ctx)

    assert cfg.reg_coeff > 0 and cfg.reg_coeff_aux > 0 and cfg.expert_asm_ratio > 0  # the preset's terms are on
    _assert_same_learning(agent(False), agent(True),
                          _replay(device, dict(env.observation_dims), env.spec.num_joints, aux))


@cuda
def test_a_changed_input_shape_is_refused_and_a_state_load_records_again() -> None:
    device = torch.device("cuda")
    agent = _agent(device, True)
    replay = _replay(device)
    for _ in range(5):
        agent.update(replay)
    inputs, key = agent._draw(replay)
    bad = dict(inputs) | {"action": inputs["action"][:-1]}
    with pytest.raises(ValueError, match="changed from"):
        agent._learner(bad, key)
    agent.load_state_dict(copy.deepcopy(agent.state_dict()))
    assert not agent._learner._recorded
