"""`ufo export` on real tiny FB and TeCH runs: the ONNX policy and encoder reproduce the agent (random inputs,
batched and single rows, and real environment observations) within 1e-4; the contract's layout and action
rule describe what the environment really observes and sends; contract.json, the ONNX metadata and the
weights' metadata agree; a robot, rate or observation width that differs, and a corrupt, newer, older or
mixed-up export, are refused with errors that name the field; the contract records the run's collider style
(`env.colliders`, a third tiny FB run trained with capsules) and the deploy model bundle written from it
simulates that style; and the deploy loader runs with torch unimportable."""

from __future__ import annotations

import dataclasses
import functools
import json
import shutil
import subprocess
import sys
import typing
from pathlib import Path
from types import SimpleNamespace

import mujoco
import numpy as np
import onnx
import pytest
import torch
from safetensors import safe_open
from typer.testing import CliRunner

from tests.import_blocker import UFO_TRAINING, blocking
from ufo_core.cli.main import app
from ufo_core.deploy.contract import COLLIDERS, CONTRACT_FILE, METADATA_KEY, Contract, ContractError
from ufo_core.deploy.onnx_policy import load_export
from ufo_core.deploy.prepare import write_deploy_model
from ufo_core.deploy.robot_model import BUNDLE_KEYS, DeployModel
from ufo_core.deploy.sim_robot import SimRobot
from ufo_core.env import humanoid
from ufo_core.env.config import EnvConfig
from ufo_core.errors import UnsupportedTaskError
from ufo_core.eval.trained import NoExpertWindows, TrainedRun
from ufo_core.export.layout import observation_layout
from ufo_core.export.run import export_run
from ufo_core.export.writer import ExportError, export_agent, random_inputs
from ufo_core.formats import FORMAT_VERSIONS
from ufo_core.nn import layers, project_z
from ufo_core.nn.precision import MixedPrecisionNetwork, set_compute_dtype
from ufo_core.protocols import Agent, AgentContext
from ufo_core.registry import get_registry
from ufo_core.robot import simplify
from ufo_core.robot.model import RobotModel
from ufo_core.sim.model_builder import build_sim_model
from ufo_core.train import trainer as trainer_module
from ufo_core.train.checkpoint import load_part
from ufo_core.train.config import resolve_run_config
from ufo_core.train.trainer import Trainer

ATOL = 1e-4
#: 256 env steps on 2 worlds with one update at step 128, tiny networks; a fast normalizer, so that its
#: statistics are far from the identity map and an export that dropped it would fail.
SMALL = ["agent.normalizer_momentum=0.5", "env.num_envs=2", "env.threads=1", "train.seed_steps=128",
         "train.update_every=128", "train.num_updates=1", "train.buffer_size=1024", "train.log_every=256",
         "train.checkpoint_every=256", "train.tensorboard=false", "train.env_steps=256", "agent.batch_size=32",
         "agent.z_dim=16", "agent.critic.hidden=16", "agent.aux_critic.hidden=16", "agent.actor.hidden=32",
         "agent.discriminator.hidden=16", "agent.rollout_expert_length=8", "agent.update_z_every_step=10"]
PER_ALGO = {"fb": ["agent.forward.hidden=16", "agent.backward.hidden=16"],
            "tech": ["agent.goal_encoder.hidden=16", "agent.te_pretrain_env_steps=128"]}


@pytest.fixture(scope="module", autouse=True)
def fast_cpu():
    """One PyTorch thread, no learning-curve plots, and the collider fit computed once (a pure function of the
    MJCF that costs seconds per environment); all restored afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(trainer_module, "plot_learning_curves", lambda *args, **kwargs: None)
        mp.setattr(simplify, "simplify_collisions", functools.lru_cache(simplify.simplify_collisions))
        yield
    torch.set_num_threads(before)


def train_and_export(tmp_path_factory, algo: str, *extra: str) -> tuple[Path, Path, Contract]:
    """A tiny run of `algo` on G1 (SMALL, plus `extra` settings) and its default export: (run, export, contract)."""
    agent_cls = get_registry().agent(algo)
    cfg = resolve_run_config(algo=algo, robot="g1", preset="tiny", presets=agent_cls.presets(),
                             agent_config=agent_cls.Config, sets=[*SMALL, *PER_ALGO[algo], *extra])
    run = tmp_path_factory.mktemp(algo) / "run"
    Trainer(cfg, run, agent_cls).run()
    with pytest.MonkeyPatch.context() as mp:  # export needs the agent and the observation layout, no motions
        mp.setattr(TrainedRun, "library", property(lambda self: pytest.fail("export built the motion library")))
        return run, *export_run(run)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, SimpleNamespace]:
    """A tiny trained run of each agent, exported with the defaults; and that run's agent on a 3-world
    evaluation environment (what the export must reproduce)."""
    out = {}
    for algo in ("fb", "tech"):
        agent_cls = get_registry().agent(algo)
        run, folder, contract = train_and_export(tmp_path_factory, algo)
        trained = TrainedRun.open(run, device="cpu")
        env = trained.env(trained.library.split("train"), 3, episode_steps=20, backend="mujoco")
        out[algo] = SimpleNamespace(algo=algo, run=run, out=folder, contract=contract, trained=trained, env=env,
                                    agent=trained.agent(agent_cls, env))
    return out


@pytest.fixture(params=["fb", "tech"])
def exported(request, runs) -> SimpleNamespace:
    return runs[request.param]


@pytest.fixture
def fb(runs) -> SimpleNamespace:
    """For what does not depend on the agent (the contract's format, file handling)."""
    return runs["fb"]


def numpy(obs: dict[str, torch.Tensor]) -> dict[str, np.ndarray]:
    return {k: v.numpy() for k, v in obs.items()}


def copy_export(exported, tmp_path: Path) -> Path:
    folder = tmp_path / "export"
    shutil.copytree(exported.out, folder)
    return folder


def edit_contract(folder: Path, edit) -> None:
    data = json.loads((folder / CONTRACT_FILE).read_text())
    edit(data)
    (folder / CONTRACT_FILE).write_text(json.dumps(data))


# ---------------------------------------------------------------------------------------------- numerics


def test_files_and_defaults(exported):
    assert exported.out == exported.run / "export" / "step_256"
    assert {p.name for p in exported.out.iterdir()} == {"policy.onnx", "encoder.onnx", "weights.safetensors",
                                                        "contract.json"}
    c = exported.contract
    assert [(p.name, p.dim) for p in c.policy.inputs] == [("state", 64), ("last_action", 29), ("history_actor", 372),
                                                         ("z", 16)]
    assert (c.policy.output.name, c.policy.output.dim) == ("action", 29)
    assert [(p.name, p.dim) for p in c.encoder.inputs] == [("state", 64), ("privileged_state", 463)]
    assert (c.latent.dim, c.latent.geometry, c.onnx_opset) == (16, "sphere", 17)
    assert (c.source.algo, c.source.env_steps, c.control.control_hz) == (exported.algo, 256, 50.0)


def test_onnx_matches_the_agent_on_random_inputs(exported):
    """Policy vs `act` and encoder vs `infer_goal`, batch 7 and 1, inputs spread over the statistics the
    normalizer learned (and raw standard-normal ones)."""
    export, agent = load_export(exported.out, exported.env.spec), exported.agent
    modules = agent.export_modules()
    assert modules["policy"].normalize.mean.abs().max() > 0.1  # the normalizer is not close to the identity
    generator = torch.Generator().manual_seed(0)
    for batch in (7, 1):
        for spread in (True, False):
            obs = random_inputs(modules["policy"], batch, generator)
            if not spread:
                obs = [torch.randn(x.shape, generator=generator) for x in obs]
            *obs, z = obs
            z = project_z(z)
            inputs = dict(zip([p.name for p in export.contract.policy.inputs if p.name != "z"], obs, strict=True))
            np.testing.assert_allclose(export.act(numpy(inputs), z.numpy()), agent.act(inputs, z).numpy(), atol=ATOL)
            states = dict(zip([p.name for p in export.contract.encoder.inputs],
                              random_inputs(modules["encoder"], batch, generator), strict=True))
            np.testing.assert_allclose(export.encode(numpy(states)), agent.infer_goal(states).numpy(),
                                       atol=ATOL)
    single = export.act({k: v[0].numpy() for k, v in inputs.items()}, z[0].numpy())
    assert single.shape == (29,)


def test_an_agent_training_in_bfloat16_exports_float32_networks(exported):
    """The exported copies run in float32 whatever the agent's hidden-layer precision: the same outputs as the
    float32 agent, bit for bit, and no network inside them left in bfloat16."""
    agent = exported.agent
    reference = agent.export_modules()
    set_compute_dtype(agent.nets, torch.bfloat16)
    try:
        modules = agent.export_modules()
    finally:
        set_compute_dtype(agent.nets, None)
    generator = torch.Generator().manual_seed(1)
    for name, module in modules.items():
        assert all(m.compute_dtype is None for m in module.modules() if isinstance(m, MixedPrecisionNetwork))
        inputs = random_inputs(module, 5, generator)
        assert torch.equal(module(*inputs), reference[name](*inputs))


def test_exported_policy_drives_the_environment_like_the_agent(exported):
    """On real observations over 10 steps: the same actions as `act`, the same goal latents as `infer_goal`,
    and `contract.joint_targets` equal to the PD targets the environment sends to the simulator."""
    env, agent = exported.env, exported.agent
    export = load_export(exported.out, env.spec, control_hz=env.cfg.control_hz, obs_dims=env.observation_dims)
    sent = []
    step = env.backend.step
    env.backend.step = lambda ctrl, substeps: (sent.append(ctrl.clone()), step(ctrl, substeps))[1]
    obs = env.reset()
    z = agent.infer_goal(obs)
    np.testing.assert_allclose(export.encode(numpy(obs)), z.numpy(), atol=ATOL)
    for _ in range(10):
        action = agent.act(obs, z)
        onnx_action = export.act(numpy(obs), z.numpy())
        np.testing.assert_allclose(onnx_action, action.numpy(), atol=ATOL)
        obs = env.step(action).obs
        np.testing.assert_allclose(export.contract.joint_targets(action.numpy()), sent[-1].numpy(), atol=1e-5)
    env.backend.step = step


def test_the_layout_describes_the_observations(exported):
    """Each contract segment holds the term it names: decoded from real observations after two steps."""
    env, contract = exported.env, exported.contract
    env.reset()
    actions = [torch.rand(3, 29) * 2 - 1, torch.rand(3, 29) * 2 - 1]
    obs = [env.step(a).obs for a in actions][-1]
    state = env.backend.state()

    def segments(key: str) -> dict[str, torch.Tensor]:
        out, at = {}, 0
        for s in contract.observations.keys[key].segments:
            width = s.size * s.frames
            out[s.term] = obs[key][:, at:at + width].reshape(3, s.frames, s.size) / s.scale
            at += width
        assert at == obs[key].shape[1]
        return out

    clip, default = contract.action.clip, torch.tensor(contract.robot.default_pos, dtype=torch.float32)
    st = segments("state")
    torch.testing.assert_close(st["dof_pos"][:, 0], state.qpos[:, env.qpos_addr] - default)
    torch.testing.assert_close(st["dof_vel"][:, 0], state.qvel[:, env.dof_addr])
    torch.testing.assert_close(st["base_ang_vel"][:, 0], state.qvel[:, 3:6])
    assert torch.allclose(st["projected_gravity"][:, 0].norm(dim=-1), torch.ones(3))
    torch.testing.assert_close(segments("last_action")["actions"][:, 0], clip * actions[1])
    history = segments("history_actor")
    torch.testing.assert_close(history["actions"][:, 0], clip * actions[0])  # t−1's last_action, newest first
    torch.testing.assert_close(history["actions"][:, 1], torch.zeros(3, 29))  # t−2: the reset's
    torch.testing.assert_close(segments("privileged_state")["root_height"][:, 0, 0], state.qpos[:, 2])
    assert contract.observations.bodies == tuple(env.robot.body_names)


def test_contract_json_onnx_metadata_and_weights_agree(exported):
    contract = Contract.read(exported.out / CONTRACT_FILE)
    assert contract == exported.contract == Contract.from_json(contract.to_json(), source="round trip")
    for role in ("policy", "encoder"):
        model = onnx.load(str(exported.out / f"{role}.onnx"))
        props = {p.key: p.value for p in model.metadata_props}
        assert props["ufo_network"] == role
        assert Contract.from_json(props[METADATA_KEY], source=role) == contract
        assert model.opset_import[0].version == 17
    with safe_open(str(exported.out / "weights.safetensors"), "pt") as f:
        assert Contract.from_json(f.metadata()[METADATA_KEY], source="weights") == contract
        weights = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (safe_open is not a mapping)
    modules = exported.agent.export_modules()
    for role, module in modules.items():
        state = {k.removeprefix(f"{role}."): v for k, v in weights.items() if k.startswith(f"{role}.")}
        assert state.keys() == module.state_dict().keys()
        for name, value in module.state_dict().items():
            torch.testing.assert_close(state[name], value)


# ---------------------------------------------------------------------------------------------- refusals


def test_a_mismatched_robot_or_runtime_is_refused(exported):
    spec = exported.env.spec
    h1 = get_registry().robot("h1")
    with pytest.raises(ContractError, match=r"robot.name: the export is for robot 'g1', this robot is 'h1'") as e:
        load_export(exported.out, h1)
    assert "the export has 29 joints, the robot 19" in str(e.value) and "Fix:" in str(e.value)

    joints = list(spec.joints)
    swapped = spec.model_copy(update={"joints": [joints[1], joints[0], *joints[2:]]})
    with pytest.raises(ContractError, match=rf"same joints in another order, first at index 0: export "
                                            rf"'{joints[0].name}', robot '{joints[1].name}'"):
        load_export(exported.out, swapped)

    stiffer = spec.model_copy(update={"joints": [*joints[:3], joints[3].model_copy(update={"kp": 123.0}),
                                                 *joints[4:]]})
    with pytest.raises(ContractError, match=rf"robot.kp: joint '{joints[3].name}' \(#3\): export [\d.]+, robot 123"):
        load_export(exported.out, stiffer)

    scaled = spec.model_copy(update={"action": spec.action.model_copy(update={"scale": 0.5})})
    with pytest.raises(ContractError, match=r"action.scale: joint .* \(and 28 more joints\)"):
        load_export(exported.out, scaled)
    with pytest.raises(ContractError, match=r"control.control_hz: the policy was trained at 50.0 Hz, the runtime "
                                            r"is set to 100 Hz"):
        load_export(exported.out, spec, control_hz=100)
    with pytest.raises(ContractError, match=r"observation 'history_actor': the networks take width 372, the "
                                            r"runtime produces 186"):
        load_export(exported.out, spec, obs_dims={**exported.env.observation_dims, "history_actor": 186})


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d.update(format_version=3), r"version 3 \(written by ufo .*\) is newer than this ufo reads \(2\): "
                                           r"upgrade ufo"),
    (lambda d: d.update(format_version=0), r"older than this ufo reads \(2\): re-export"),
    (lambda d: d.update(format="report"), r"not a ufo export contract \(format='report'"),
    (lambda d: d["robot"].pop("kp"), r"field 'robot.kp' is missing"),
    (lambda d: d["robot"].update(kp="stiff"), r"field 'robot.kp': expected a list"),
    (lambda d: d["action"].update(clip=True), r"field 'action.clip': expected a finite number"),
    (lambda d: d["robot"].update(colour="red"), r"field 'robot': unknown fields \['colour'\]"),
    (lambda d: d["robot"]["kd"].pop(), r"robot.kd has 28 values for 29 joints"),
    (lambda d: d["observations"]["keys"]["state"].update(dim=65), r"state: dim 65 but its segments add up to 64"),
    (lambda d: d["control"].update(colliders="boxes"), r"control.colliders 'boxes' is not one of \('fitted', "
                                                        r"'capsules'\) .*: re-export the run"),
    (lambda d: d["control"].update(colliders=None), r"field 'control.colliders': expected a string, found None"),
    (lambda d: d["control"].pop("colliders"), r"field 'control.colliders' is missing"),
])
def test_a_corrupt_or_newer_contract_is_refused(fb, tmp_path, edit, message):
    folder = copy_export(fb, tmp_path)
    edit_contract(folder, edit)
    with pytest.raises(ContractError, match=message):
        load_export(folder, fb.env.spec)


def test_a_contract_of_format_version_1_is_refused(fb, tmp_path):
    """What ufo wrote before the contract recorded the collider style (format version 1, no control.colliders)
    is refused as older, with the fix, not for the missing field."""
    assert FORMAT_VERSIONS["export"] == 2 and fb.contract.format_version == 2
    folder = copy_export(fb, tmp_path)

    def version_1(data):
        data["control"].pop("colliders")
        data["format_version"] = 1

    edit_contract(folder, version_1)
    with pytest.raises(ContractError, match=r"export format version 1 \(written by ufo .*\) is older than this ufo "
                                            r"reads \(2\): re-export the run with this ufo \(`ufo export RUN`\)"):
        load_export(folder, fb.env.spec)
    with pytest.raises(ContractError, match="is older than this ufo reads"):
        Contract.read(folder / CONTRACT_FILE)


def test_broken_or_mixed_up_files_are_refused(runs, tmp_path):
    fb, spec = runs["fb"], runs["fb"].env.spec
    folder = copy_export(fb, tmp_path)
    (folder / CONTRACT_FILE).write_text("{not json")
    with pytest.raises(ContractError, match="not valid JSON"):
        load_export(folder, spec)
    shutil.copy(fb.out / CONTRACT_FILE, folder / CONTRACT_FILE)
    edit_contract(folder, lambda d: d["robot"]["kp"].__setitem__(0, 1.0))  # edited by hand: ONNX still says otherwise
    with pytest.raises(ContractError, match=r"policy\.onnx was exported with a different contract"):
        load_export(folder, None)
    shutil.copy(fb.out / CONTRACT_FILE, folder / CONTRACT_FILE)
    shutil.copy(runs["tech"].out / "encoder.onnx", folder / "encoder.onnx")  # another run's, of the same shapes
    with pytest.raises(ContractError, match=r"encoder\.onnx was exported with a different contract"):
        load_export(folder, spec)
    (folder / "encoder.onnx").write_bytes(b"garbage")
    with pytest.raises(ContractError, match="ONNX Runtime cannot load it"):
        load_export(folder, spec)
    (folder / "encoder.onnx").unlink()
    with pytest.raises(ContractError, match=r"names encoder network encoder\.onnx, which is missing"):
        load_export(folder, spec)


def test_an_agent_without_export_is_refused(fb, tmp_path):
    def refuse() -> dict:
        raise UnsupportedTaskError("it acts without a network")

    with pytest.raises(ExportError, match="the 'dummy' agent does not support export: it acts without a network"):
        export_agent(SimpleNamespace(name="dummy", export_modules=refuse), fb.env, tmp_path, source=fb.contract.source)
    assert not any(tmp_path.iterdir())


# ---------------------------------------------------------------------------------------------- what export builds


def learning_agent(exported) -> Agent:
    """The run's agent built the way training builds it (initialised, with optimizers), without motions."""
    agent_cls = get_registry().agent(exported.algo)
    env = exported.env
    ctx = AgentContext(obs_dims=env.observation_dims, action_dim=env.spec.num_joints, aux_names=tuple(env.aux_names),
                       device=torch.device("cpu"), seed=0, expert=NoExpertWindows())
    return agent_cls(agent_cls.Config.from_data(exported.trained.cfg.agent, source="agent"), ctx)


def test_export_builds_no_initial_weights_optimizers_or_simulation(fb, tmp_path, monkeypatch):
    """Export rebuilds the agent only to load the checkpoint into it: with every weight initialiser, optimizer
    set-up, collider fit and simulation-model build made to fail, it writes the same contract, and the same
    weights as an agent built the way training builds one (initialised, with optimizers) and then loaded; the
    layout it reads the observations from is the real environment's."""
    trained = TrainedRun.open(fb.run, device="cpu")
    reference = learning_agent(fb)
    reference.load_state_dict(load_part(trained.checkpoint, "agent", "cpu"))

    def refuse(what: str):
        return lambda *args, **kwargs: pytest.fail(f"export ran {what}")

    monkeypatch.setattr(layers, "_orthogonal_", refuse("the orthogonal weight init"))
    monkeypatch.setattr(layers, "init_weights", refuse("init_weights"))
    monkeypatch.setattr(layers.DenseParallel, "reset_parameters", refuse("DenseParallel.reset_parameters"))
    monkeypatch.setattr(torch.optim.Optimizer, "__init__", refuse("an optimizer's set-up"))
    monkeypatch.setattr(simplify, "simplify_collisions", refuse("the collider fit"))
    monkeypatch.setattr(humanoid, "build_sim_model", refuse("a simulation model build"))
    folder, contract = export_run(fb.run, out=tmp_path / "export")
    assert contract == fb.contract
    with safe_open(str(folder / "weights.safetensors"), "pt") as f:
        weights = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (safe_open is not a mapping)
    expected = {f"{role}.{name}": value for role, module in reference.export_modules().items()
                for name, value in module.state_dict().items()}
    assert weights.keys() == expected.keys() and all(torch.equal(weights[k], expected[k]) for k in expected)

    layout = trained.layout_env()
    assert (layout.observation_dims, layout.aux_names) == (fb.env.observation_dims, fb.env.aux_names)
    assert observation_layout(layout) == observation_layout(fb.env)


def test_an_agent_rebuilt_for_export_cannot_learn_or_resume(fb):
    """The rebuilt agent has no optimizers: `update` says so, and its state, which lacks them, is refused by an
    agent that learns, instead of resuming with fresh optimizers."""
    with pytest.raises(RuntimeError, match=r"this fb agent was built not to learn \(AgentContext.learns=False\)"):
        fb.agent.update(None)
    state = fb.agent.state_dict()
    assert "optimizers" not in state and "nets" in state
    with pytest.raises(ValueError, match=r"this fb state has no optimizers .* cannot resume training"):
        learning_agent(fb).load_state_dict(state)


# ---------------------------------------------------------------------------------------------- collider style


@pytest.fixture(scope="module")
def styles(runs, tmp_path_factory) -> dict[str, SimpleNamespace]:
    """Per collider style an FB export (the default run is `capsules`; one more tiny run trained with
    `env.colliders=fitted`), the deploy model bundle written from its contract, and the training model of
    that style built independently with `build_sim_model` (what the bundle must hold)."""
    g1 = RobotModel.load(get_registry().robot("g1"))
    run, folder, contract = train_and_export(tmp_path_factory, "fb", "env.colliders=fitted")
    exports = {"capsules": (runs["fb"].run, runs["fb"].out, runs["fb"].contract), "fitted": (run, folder, contract)}
    out = {}
    for style, (run, folder, contract) in exports.items():
        bundle = write_deploy_model(contract, tmp_path_factory.mktemp(style) / "robot_model.npz")
        out[style] = SimpleNamespace(run=run, out=folder, contract=contract, bundle=bundle,
                                     reference=build_sim_model(g1, colliders=style).model)
    return out


def geoms(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    return {"type": model.geom_type, "body": model.geom_bodyid, "size": model.geom_size.round(9),
            "contype": model.geom_contype, "conaffinity": model.geom_conaffinity}


def test_the_contract_knows_every_collider_style():
    assert COLLIDERS == typing.get_args(EnvConfig.model_fields["colliders"].annotation) \
        == typing.get_args(simplify.ColliderStyle)


@pytest.mark.parametrize("style", COLLIDERS)
def test_the_deploy_model_simulates_the_run_s_collider_style(styles, style):
    """The contract (file and ONNX metadata) records the style the run trained with; the deploy model bundle
    written from it, the sim robot opened on it and the run's evaluation environment (`ufo eval`, `ufo prompt`)
    all hold that style's training model, geom for geom, and not the other style's."""
    s, other = styles[style], styles[next(c for c in COLLIDERS if c != style)]
    assert s.contract.control.colliders == style
    assert json.loads((s.out / CONTRACT_FILE).read_text())["control"]["colliders"] == style
    props = {p.key: p.value for p in onnx.load(str(s.out / "policy.onnx")).metadata_props}
    assert Contract.from_json(props[METADATA_KEY], source="policy").control.colliders == style
    with np.load(s.bundle) as bundle:
        assert set(bundle.files) == set(BUNDLE_KEYS) and str(bundle["colliders"]) == style
    robot = SimRobot.open(s.bundle, s.out / CONTRACT_FILE)
    trained = TrainedRun.open(s.run, device="cpu")
    env_model = trained.env(trained.library.split("train"), 1, episode_steps=5, backend="mujoco").sim.model
    expected = geoms(s.reference)
    for model in (DeployModel(s.bundle, s.contract).model, robot.model.model, env_model):
        got = geoms(model)
        for key in expected:
            np.testing.assert_array_equal(got[key], expected[key], err_msg=f"{style}: geom_{key}")
    assert sorted(s.reference.geom_type) != sorted(other.reference.geom_type)
    boxes_and_cylinders = np.isin(s.reference.geom_type, [mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER])
    assert boxes_and_cylinders.any() == (style == "fitted")
    for _ in range(robot.decimation):  # it steps
        robot.advance()
    assert np.isfinite(robot.state()["joint_pos"]).all()


def test_a_deploy_model_of_another_collider_style_or_an_older_ufo_is_refused(styles, tmp_path):
    fitted, capsules = styles["fitted"], styles["capsules"]
    with pytest.raises(ContractError, match=r"robot_model.npz: the deploy model has 'fitted' colliders, the policy "
                                            r"was trained with 'capsules' ones \(the contract's control.colliders\); "
                                            r"write it again from this export with `ufo deploy --write-model`"):
        DeployModel(fitted.bundle, capsules.contract)
    with pytest.raises(ContractError, match="the deploy model has 'capsules' colliders"):
        SimRobot.open(capsules.bundle, fitted.out / CONTRACT_FILE)
    with np.load(fitted.bundle) as bundle:
        older = {k: bundle[k] for k in bundle.files if k != "colliders"}
    np.savez(tmp_path / "old.npz", **older)
    with pytest.raises(ContractError, match=r"old.npz: a deploy model bundle written by an older ufo \(it does not "
                                            r"record its collider style\); write it again with `ufo deploy "
                                            r"--write-model`"):
        DeployModel(tmp_path / "old.npz", fitted.contract)


def test_a_deploy_model_built_for_another_physics_rate_is_refused(styles):
    fitted = styles["fitted"]
    faster = dataclasses.replace(fitted.contract, control=dataclasses.replace(fitted.contract.control,
                                                                              physics_hz=400.0))
    with pytest.raises(ContractError, match=r"robot_model.npz: the deploy model steps at 200 Hz, the policy was "
                                            r"trained at 400 Hz \(the contract's control.physics_hz\)"):
        DeployModel(fitted.bundle, faster)


# ---------------------------------------------------------------------------------------------- CLI, no torch


def test_cli_export(fb, tmp_path):
    result = CliRunner().invoke(app, ["export", str(fb.run), "--out", str(tmp_path / "x"),
                                      "--checkpoint", "step_000000000256"])
    assert result.exit_code == 0, result.output
    assert "policy  (state[64], last_action[29], history_actor[372], z[16]) → action[29]" in result.output
    assert "verified against torch" in result.output
    assert Contract.read(tmp_path / "x" / CONTRACT_FILE) == fb.contract
    result = CliRunner().invoke(app, ["export", str(fb.run), "--checkpoint", "step_1"])
    assert result.exit_code == 2 and "--checkpoint step_1: no such checkpoint" in result.stderr
    assert "Traceback" not in result.output


#: Run in a fresh interpreter where torch, pydantic, PyYAML, SciPy and ufo's training, model and env code
#: cannot be imported: load the export (checked against a plain robot description) and run both networks.
NO_TORCH = blocking("torch", "pydantic", "yaml", "scipy", "mujoco", *UFO_TRAINING) + """
import json
from types import SimpleNamespace
import numpy as np
from ufo_core.deploy.onnx_policy import load_export
folder, inputs = sys.argv[1], np.load(sys.argv[2])
r = json.loads(open(sys.argv[3]).read())
robot = SimpleNamespace(name=r["name"], joint_names=r["joint_names"], kp=np.array(r["kp"]), kd=np.array(r["kd"]),
                        default_pos=np.array(r["default_pos"]), effort_limit=np.array(r["effort_limit"]),
                        action_scale=np.array(r["action_scale"]), action=SimpleNamespace(clip=r["clip"]))
export = load_export(folder, robot, control_hz=50.0)
obs = {k: inputs[k] for k in inputs.files if k != "z"}
np.savez(sys.argv[4], action=export.act(obs, inputs["z"]), z=export.encode(obs),
         targets=export.contract.joint_targets(export.act(obs, inputs["z"])))
print(sorted(m for m in sys.modules if m.split(".")[0] in ("torch", "pydantic", "ufo_core")))
"""


def test_the_deploy_loader_runs_without_torch(exported, tmp_path):
    env, agent, spec = exported.env, exported.agent, exported.env.spec
    obs = env.reset()
    z = project_z(torch.randn(3, 16))
    np.savez(tmp_path / "in.npz", z=z.numpy(), **numpy(obs))
    robot = {"name": spec.name, "joint_names": spec.joint_names, "kp": spec.kp.tolist(), "kd": spec.kd.tolist(),
             "default_pos": spec.default_pos.tolist(), "effort_limit": spec.effort_limit.tolist(),
             "action_scale": spec.action_scale.tolist(), "clip": spec.action.clip}
    (tmp_path / "robot.json").write_text(json.dumps(robot))
    result = subprocess.run([sys.executable, "-c", NO_TORCH, str(exported.out), str(tmp_path / "in.npz"),
                             str(tmp_path / "robot.json"), str(tmp_path / "out.npz")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "torch" not in result.stdout and "pydantic" not in result.stdout
    got = np.load(tmp_path / "out.npz")
    action = agent.act(obs, z).numpy()
    np.testing.assert_allclose(got["action"], action, atol=ATOL)
    np.testing.assert_allclose(got["z"], agent.infer_goal(obs).numpy(), atol=ATOL)
    np.testing.assert_allclose(got["targets"], spec.default_pos + spec.action_scale * spec.action.clip * action,
                               atol=1e-4)
