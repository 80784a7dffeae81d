"""The recorded learn step (`ufo_core.train.cuda_graph`) against the eager one. CUDA graphs need a GPU, so these
tests run only where one is present (the CPU CI skips them; benchmarks/train_throughput.py runs the same check
on the paper networks). On a CPU, the input checks and the refusal to record are still tested."""

from __future__ import annotations

import copy

import pytest
import torch
from ufo_fb.agent import FBAgent
from ufo_fb.config import FBConfig

from ufo_core.protocols import AgentContext
from ufo_core.train.cuda_graph import GraphedStep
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


def _replay(device: torch.device) -> ReplayBuffer:
    g = torch.Generator(device=device).manual_seed(1)
    replay = ReplayBuffer(16 * 32, 16, device)
    for _ in range(32):
        replay.add({"obs/state": torch.randn(16, OBS, generator=g, device=device),
                    "action": torch.rand(16, ACT, generator=g, device=device) * 2 - 1,
                    "z": torch.zeros(16, Z, device=device),
                    "terminated": torch.zeros(16, dtype=torch.bool, device=device)},
                   torch.zeros(16, dtype=torch.bool, device=device))
    return replay


@cuda
def test_the_recorded_update_learns_what_the_eager_one_does() -> None:
    """Same initial state, replay and random streams: the losses of 12 updates (3 eager warm-ups, the
    recording, then replays) match the eager agent's, and so do the parameters afterwards."""
    device = torch.device("cuda")
    eager, graphed = _agent(device, False), _agent(device, True)
    graphed.load_state_dict(copy.deepcopy(eager.state_dict()))
    replay = _replay(device)
    for _ in range(12):  # both learners use the same TF32 setting, so their arithmetic is the same
        a, b = eager.update(replay), graphed.update(replay)
        for k in a:
            torch.testing.assert_close(b[k], a[k], rtol=1e-4, atol=1e-5, msg=k)
    for (name, p), q in zip(eager.nets.named_parameters(), graphed.nets.parameters(), strict=True):
        torch.testing.assert_close(q, p, rtol=1e-4, atol=1e-5, msg=name)
    assert graphed._learner._recorded  # the step was recorded, not run eagerly throughout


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
