"""The evaluation suites against a real tiny trained run (FB and TeCH, G1, CPU backend), checked against the
motion clips' own frames and hand-run environment rollouts: segments are cut as documented and index
exactly the library's frames, every world starts at its segment's reference, padding never changes a
segment's result, the default-pose baseline is a zero-action rollout, the evaluation environment has no
domain randomisation or noise unless asked, goals start at their clip's first frame and are held still,
user rewards score their own world, TeCH's reward suite is skipped with its reason, and the untrained
baseline is the run's seeded start.

Clips are short slices of real LAFAN1 G1 files from ../shared when present, else the project's synthetic
clips, written as CSV files at 30 fps either way and read through a manifest with a held-out test dataset.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from typer.testing import CliRunner

from ufo_core.env.config import DomainRandomization
from ufo_core.eval import metrics
from ufo_core.eval.episodes import Segment, agent_policy, cut_segments, default_pose_policy
from ufo_core.eval.goals import goal_at
from ufo_core.eval.suites import EvalSettings, Evaluator, TrackingEpisodes
from ufo_core.eval.trained import TrainedRun
from ufo_core.motion.library import LibraryClip
from ufo_core.protocols import Agent
from ufo_core.registry import get_registry
from ufo_core.robot import simplify
from ufo_core.robot.model import RobotModel
from ufo_core.train import trainer as trainer_module
from ufo_core.train.config import resolve_run_config
from ufo_core.train.trainer import Trainer

MOTIONS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "motions"
LAFAN = MOTIONS / "lafan1_g1"
CPU = torch.device("cpu")

#: role → (LAFAN1 file, first row, rows at 30 fps, synthetic stand-in); frames at 50 Hz: 151, 126, 26, 101
CLIPS = {"long": ("walk1_subject1", 200, 91, "step_in_place"), "mid": ("run1_subject2", 300, 76, "squat"),
         "brief": ("walk1_subject2", 400, 16, "wave"), "held": ("dance1_subject1", 500, 61, "arm_raise")}
FRAMES = {"long": 151, "mid": 126, "brief": 26, "held": 101}

#: A tiny run: 4 worlds, 512 env steps, one update per 128 steps, small networks.
COMMON = ["env.num_envs=4", "env.threads=2", "env.backend=mujoco", "train.env_steps=512", "train.seed_steps=256",
          "train.update_every=128", "train.num_updates=1", "train.buffer_size=4096", "train.log_every=256",
          "train.checkpoint_every=512", "train.tensorboard=false", "agent.batch_size=64",
          "agent.critic.hidden=32", "agent.aux_critic.hidden=32", "agent.actor.hidden=32",
          "agent.discriminator.hidden=32", "agent.rollout_expert_length=20"]
PER_ALGO = {"fb": ["agent.forward.hidden=32", "agent.backward.hidden=32", "agent.update_z_every_step=10"],
            "tech": ["agent.goal_encoder.hidden=32", "agent.te_pretrain_env_steps=256"]}


# ---------------------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module", autouse=True)
def fast_cpu(tmp_path_factory) -> Iterator[None]:
    """One PyTorch thread (its pool and the simulator's threads fight over 2 cores, many times slower), no
    learning-curve plots while training, the collider fit computed once (a pure function of the MJCF that
    takes 1.7 s, and every environment built here asks for it), and a motion cache of this module's own; all
    restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(trainer_module, "plot_learning_curves", lambda *args, **kwargs: None)
        mp.setattr(simplify, "simplify_collisions", functools.lru_cache(simplify.simplify_collisions))
        mp.setenv("UFO_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
        yield
    torch.set_num_threads(before)


def write_motion_csvs(folder: Path, robot: RobotModel) -> str:
    """Headerless RobotState CSVs (root xyz, quaternion xyzw, joints) at 30 fps, one per role of CLIPS:
    slices of real LAFAN1 G1 clips when ../shared has them, else synthetic clips. Returns the source."""
    from ufo_core.motion.synth import synthesize_motion

    real = all((LAFAN / f"{name}.csv").is_file() for name, *_ in CLIPS.values())
    for role, (name, first, rows, synthetic) in CLIPS.items():
        if real:
            lines = (LAFAN / f"{name}.csv").read_text().splitlines(keepends=True)[first:first + rows]
            (folder / f"{role}.csv").write_text("".join(lines))
        else:
            clip = synthesize_motion(robot, synthetic, fps=30.0, seconds=(rows - 1) / 30)
            assert clip.num_frames == rows
            table = np.concatenate([clip.root_pos, clip.root_quat[:, [1, 2, 3, 0]], clip.joint_pos], axis=1)
            np.savetxt(folder / f"{role}.csv", table, delimiter=",", fmt="%.9g")
    return "lafan1" if real else "synthetic"


@pytest.fixture(scope="module")
def manifest(tmp_path_factory, robot: RobotModel) -> Path:
    """A manifest with a training dataset of three clips and a held-out (split: test) dataset of one."""
    folder = tmp_path_factory.mktemp("motions")
    write_motion_csvs(folder, robot)
    data = {"robot": "g1", "datasets": [
        {"name": "mix", "paths": ["long.csv", "mid.csv", "brief.csv"], "fps": 30},
        {"name": "holdout", "paths": ["held.csv"], "fps": 30, "split": "test"}]}
    (folder / "manifest.yaml").write_text(yaml.safe_dump(data))
    return folder / "manifest.yaml"


def train(algo: str, run_dir: Path) -> Path:
    agent = get_registry().agent(algo)
    cfg = resolve_run_config(algo=algo, robot="g1", preset="tiny", presets=agent.presets(), agent_config=agent.Config,
                             sets=[*COMMON, *PER_ALGO[algo]])
    Trainer(cfg, run_dir, agent).run()
    return run_dir


@pytest.fixture(scope="module")
def fb_run(tmp_path_factory) -> Path:
    """A real FB run (trained on the synthetic default motions, as `ufo train` without --data)."""
    return train("fb", tmp_path_factory.mktemp("fb") / "run")


@pytest.fixture(scope="module")
def fb(fb_run: Path, manifest: Path) -> TrainedRun:
    """The FB run opened for evaluation on the manifest's clips."""
    return TrainedRun.open(fb_run, data=str(manifest))


@pytest.fixture(scope="module")
def fb_cls() -> type[Agent]:
    return get_registry().agent("fb")


def by_name(run: TrainedRun) -> dict[str, LibraryClip]:
    return {c.clip.name: c for c in run.library.clips}


def f32(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=torch.float32)


def make_env(run: TrainedRun):
    return lambda worlds, steps, clips: run.env(clips, worlds, episode_steps=steps, backend="mujoco")


def evaluator(run: TrainedRun, agent_cls: type[Agent], **settings) -> Evaluator:
    return Evaluator(run, agent_cls, EvalSettings(backend="mujoco", **settings))


# ---------------------------------------------------------------------------------------------- segments


def test_cut_segments_exact_cases():
    """Consecutive segments per clip; a tail shorter than min_steps is dropped unless it is the whole clip;
    nothing shorter than 2 frames; None cuts whole clips; segments name their clip's index."""
    assert cut_segments([25], 10, min_steps=5) == [Segment(0, 0, 10), Segment(0, 10, 10), Segment(0, 20, 5)]
    assert cut_segments([24], 10, min_steps=5) == [Segment(0, 0, 10), Segment(0, 10, 10)]  # tail 4 < 5
    assert cut_segments([20], 10, min_steps=5) == [Segment(0, 0, 10), Segment(0, 10, 10)]  # no empty tail
    assert cut_segments([3], 10, min_steps=5) == [Segment(0, 0, 3)]  # the whole clip, however short
    assert cut_segments([1, 21], 10, min_steps=1) == [Segment(1, 0, 10), Segment(1, 10, 10)]  # 1-frame pieces
    assert cut_segments([7, 1, 30], None, min_steps=50) == [Segment(0, 0, 7), Segment(2, 0, 30)]
    assert cut_segments([12, 4], 4, min_steps=3) == [Segment(0, 0, 4), Segment(0, 4, 4), Segment(0, 8, 4),
                                                      Segment(1, 0, 4)]
    assert cut_segments([], 10, min_steps=5) == []


def test_library_clips_and_splits(fb: TrainedRun):
    """The manifest's clips at 50 Hz, with the held-out dataset as the test split."""
    clips = by_name(fb)
    assert {n: c.clip.num_frames for n, c in clips.items()} == FRAMES
    assert {n: c.split for n, c in clips.items()} == {"long": "train", "mid": "train", "brief": "train",
                                                      "held": "test"}
    assert [c.clip.name for c in fb.clips("test")] == ["held"]
    assert [c.clip.name for c in fb.clips("train")] == ["long", "mid", "brief"]


def test_segments_are_exactly_the_library_clips_frames(fb: TrainedRun):
    """2 s segments (100 frames, tails of at least 1 s kept): each world's reference is the clip's own joint
    positions and root pose for the segment's frames, then its last frame repeated; labels name clip, start,
    dataset and split; one world per segment."""
    clips = fb.clips("all")
    episodes = TrackingEpisodes(clips, make_env(fb), control_hz=50.0, segment_s=2.0, max_segments=None)
    got = [(clips[s.clip].clip.name, s.start, s.length) for s in episodes.segments]
    assert got == [("long", 0, 100), ("long", 100, 51), ("mid", 0, 100), ("brief", 0, 26), ("held", 0, 100)]
    assert episodes.steps == 99 and episodes.env.num_envs == 5
    assert episodes.labels == {"clips": ["long@0", "long@100", "mid@0", "brief@0", "held@0"],
                               "datasets": ["mix", "mix", "mix", "mix", "holdout"],
                               "splits": ["train", "train", "train", "train", "test"]}
    addr = episodes.env.qpos_addr.cpu()
    for w, seg in enumerate(episodes.segments):
        clip, n = clips[seg.clip].clip, seg.length
        frames = slice(seg.start, seg.start + n)
        ref = episodes.reference[w]
        torch.testing.assert_close(ref[:n, addr], f32(clip.joint_pos[frames]), atol=0, rtol=0)
        torch.testing.assert_close(ref[:n, :3], f32(clip.root_pos[frames]), atol=0, rtol=0)
        torch.testing.assert_close(ref[:n, 3:7], f32(clip.root_quat[frames]), atol=0, rtol=0)
        assert torch.equal(ref[n:], ref[n - 1].expand(100 - n, -1))  # padding: the last frame held
        assert int(episodes.lengths[w]) == n


def test_every_world_starts_at_its_reference_and_is_scored_against_the_clip(fb: TrainedRun, fb_cls):
    """Tracking through the Evaluator: each world's first simulated state is its segment's first clip frame,
    each episode's MAE is |q − q_clip| over the segment's frames 1..L−1 (recomputed here from the clip), the
    error over time averages only the segments still running, and train and test are summarised apart."""
    clips = fb.clips("all")
    out, rec = evaluator(fb, fb_cls, segment_s=2.0).tracking("all")
    assert out["segments"] == 5 and out["steps"] == 99 and set(out["policies"]) == {"trained", "untrained",
                                                                                       "default_pose"}
    episodes = TrackingEpisodes(clips, make_env(fb), control_hz=50.0, segment_s=2.0, max_segments=None)
    addr = episodes.env.qpos_addr.cpu()
    per_step = rec.per_step.numpy()
    for w, seg in enumerate(episodes.segments):
        clip, n = clips[seg.clip].clip, seg.length
        torch.testing.assert_close(rec.qpos[w, 0, addr], f32(clip.joint_pos[seg.start]), atol=0, rtol=0)
        torch.testing.assert_close(rec.qpos[w, 0, :3], f32(clip.root_pos[seg.start]), atol=0, rtol=0)
        torch.testing.assert_close(rec.qpos[w, 0, 3:7], f32(clip.root_quat[seg.start]), atol=0, rtol=0)
        err = (rec.qpos[w, 1:n, addr].double() - torch.as_tensor(clip.joint_pos[seg.start + 1:seg.start + n]))
        episode = out["policies"]["trained"]["episodes"][w]
        assert episode["clip"] == f"{clip.name}@{seg.start}" and episode["steps"] == n - 1
        assert episode["mae"] == pytest.approx(float(err.abs().mean()), rel=1e-5)
        assert per_step[w, : n - 1] == pytest.approx(err.abs().mean(-1).numpy(), rel=1e-5, abs=1e-7)
    lengths = np.array([s.length for s in episodes.segments])
    curve = out["policies"]["trained"]["error_over_time"]
    for t in (0, 24, 25, 49, 50, 98):
        running = lengths - 1 > t
        assert curve[t] == pytest.approx(per_step[running, t].mean(), rel=1e-6)
    summary = out["policies"]["trained"]["summary"]
    assert {k: v["clips"] for k, v in summary["by_split"].items()} == {"train": 4, "test": 1}
    assert summary["by_split"]["test"]["mae"]["mean"] == pytest.approx(
        out["policies"]["trained"]["episodes"][4]["mae"])


def test_padding_never_changes_a_segments_result(fb: TrainedRun, fb_cls):
    """The 26-frame clip tracked beside the 151-frame one (125 padded steps) gives exactly the result it gets
    beside a copy of itself (no padding); alone, too, for the default-pose policy, which does not depend on
    the batch (an MLP's output for one row may change by 1e-6 with the batch size, and a falling robot
    amplifies that). Its latents for its own steps are the same in every case."""
    clips = by_name(fb)
    brief, long_ = clips["brief"], clips["long"]

    def track(clip_set, policy):
        episodes = TrackingEpisodes(clip_set, make_env(fb), control_hz=50.0, segment_s=None, max_segments=None)
        agent = fb.agent(fb_cls, episodes.env)
        z = episodes.latents(agent, CPU)
        results, rollout, _ = episodes.score(agent_policy(agent) if policy == "agent" else default_pose_policy(29),
                                             z, CPU, metrics.FallCriteria())
        return results[0], rollout.qpos[0, :26], z[0, :25], episodes.steps

    padded, unpadded = track([brief, long_], "agent"), track([brief, brief], "agent")
    assert (padded[3], unpadded[3]) == (150, 25)
    assert padded[0] == unpadded[0]
    assert padded[0].steps == 25 and padded[0].clip == "brief@0"
    assert torch.equal(padded[1], unpadded[1]) and torch.equal(padded[2], unpadded[2])
    zero_padded, zero_alone = track([brief, long_], "zero"), track([brief], "zero")
    assert zero_padded[0] == zero_alone[0] and torch.equal(zero_padded[1], zero_alone[1])


def test_default_pose_baseline_is_a_zero_action_rollout(fb: TrainedRun, fb_cls):
    """The suite's default-pose episodes equal a hand-run rollout: a fresh evaluation environment reset to
    each segment's first clip frame and stepped with zero actions, scored against the clip's frames."""
    clips = fb.clips("all")
    out, _ = evaluator(fb, fb_cls, segment_s=1.0, max_segments=3).tracking("all")
    starts = [(e["clip"].split("@")[0], int(e["clip"].split("@")[1])) for e in out["policies"]["trained"]["episodes"]]
    assert len(starts) == 3
    index = {c.clip.name: i for i, c in enumerate(clips)}
    env = fb.env(clips, 3, episode_steps=49, backend="mujoco")
    m = env.motions
    flat = m.flat_index(torch.tensor([index[n] for n, _ in starts]), torch.tensor([s for _, s in starts]))
    env.reset_to(torch.arange(3), flat)
    qpos = [env.backend.state().qpos.clone()]
    for _ in range(49):
        env.step(torch.zeros(3, env.spec.num_joints))
        qpos.append(env.backend.state().qpos.clone())
    sim = torch.stack(qpos, dim=1)
    addr = env.qpos_addr
    ref = torch.stack([f32(clips[index[n]].clip.joint_pos[s:s + 50]) for n, s in starts])
    root_ref = torch.stack([f32(clips[index[n]].clip.root_pos[s:s + 50]) for n, s in starts])
    quat_ref = torch.stack([f32(clips[index[n]].clip.root_quat[s:s + 50]) for n, s in starts])
    expected = metrics.tracking_metrics(sim[:, 1:, addr], ref[:, 1:], sim[:, 1:, :3], root_ref[:, 1:],
                                        standing_height=env.spec.standing_height, root_quat=sim[:, 1:, 3:7],
                                        root_quat_ref=quat_ref[:, 1:], dt=env.dt,
                                        clips=[f"{n}@{s}" for n, s in starts],
                                        datasets=[clips[index[n]].dataset for n, _ in starts],
                                        splits=[clips[index[n]].split for n, _ in starts])
    assert out["policies"]["default_pose"]["episodes"] == [r.to_dict() for r in expected]
    assert out["policies"]["default_pose"]["episodes"] != out["policies"]["trained"]["episodes"]


# ---------------------------------------------------------------------------------------------- environment


def test_evaluation_env_has_no_randomisation_or_noise_unless_asked(fb: TrainedRun, fb_cls):
    """The run trained with domain randomisation and observation noise; evaluation turns both off (nominal
    masses and friction in every world, no pose offset, no push, repeatable observations), and the
    --domain-rand / --noise settings bring back exactly the run's own."""
    assert fb.cfg.env.domain_rand != DomainRandomization.off() and fb.cfg.env.noise.enabled
    clips = fb.clips("train")
    frames = torch.tensor([0, 5, 10])

    def built(**flags):
        env = evaluator(fb, fb_cls, **flags)._env(clips, 3, 40)
        env.reset_to(torch.arange(3), frames)
        return env

    plain, randomised = built(), built(domain_rand=True, noise=True)
    nominal = plain.sim.model
    assert plain.cfg.domain_rand == DomainRandomization.off() and not plain.cfg.noise.enabled
    assert plain.cfg.fall_height_fraction is None and plain.cfg.max_episode_steps > 40
    assert torch.equal(plain.backend.model_field("body_mass"), torch.as_tensor(nominal.body_mass).expand(3, -1))
    assert torch.equal(plain.backend.model_field("geom_friction"),
                       torch.as_tensor(nominal.geom_friction).expand(3, -1, -1))
    assert torch.equal(plain.pose_offset, torch.zeros_like(plain.pose_offset))
    assert torch.equal(plain.observe()["state"], plain.observe()["state"])

    assert randomised.cfg.domain_rand == fb.cfg.env.domain_rand and randomised.cfg.noise == fb.cfg.env.noise
    mass = randomised.backend.model_field("body_mass")
    assert not torch.equal(mass[0], mass[1]) and not torch.equal(mass[0], torch.as_tensor(nominal.body_mass))
    assert randomised.pose_offset.abs().max() > 0
    assert not torch.equal(randomised.observe()["state"], randomised.observe()["state"])


def test_env_over_given_clips_resets_and_samples_only_them(fb: TrainedRun, robot: RobotModel):
    """HumanoidEnv(clips=...) indexes and resets into exactly those clips (here the test split), its sampler
    weighs their datasets equally, and without `clips` it keeps the training split."""
    held = by_name(fb)["held"]
    env = fb.env([held], 16, episode_steps=10, backend="mujoco")
    assert env.clips == [held] and env.motions.length.tolist() == [101]
    env.reset()
    joints = env.backend.state().qpos[:, env.qpos_addr]
    table = f32(held.clip.joint_pos)
    nearest = (joints[:, None] - table[None]).abs().amax(-1).min(-1).values
    assert torch.equal(nearest, torch.zeros(16))  # every world is at one of the held-out clip's frames
    sampler = fb.library.sampler_over(fb.clips("all"), seed=0)
    np.testing.assert_allclose(sampler.probabilities(), [1 / 6, 1 / 6, 1 / 6, 1 / 2])  # 2 datasets, equal
    from ufo_core.env.humanoid import HumanoidEnv

    default = HumanoidEnv(robot, env.cfg, fb.library)
    assert [c.clip.name for c in default.clips] == ["long", "mid", "brief"]


def test_reset_to_frames_or_default_pose_touches_only_the_given_worlds(fb: TrainedRun):
    """reset_to writes the clip frame (positions and velocities) into the given worlds, or the standing
    default pose at rest (never lying down) when no frame is given, and leaves the other worlds alone."""
    long_ = by_name(fb)["long"]
    env = fb.env([long_], 3, episode_steps=10, backend="mujoco")
    env.reset_to(torch.arange(3), torch.tensor([7, 8, 9]))
    for _ in range(3):
        env.step(torch.full((3, 29), 0.2))
    before = env.backend.state().qpos.clone()
    env.reset_to(torch.tensor([1]), torch.tensor([40]))
    state = env.backend.state()
    torch.testing.assert_close(state.qpos[1, env.qpos_addr], f32(long_.clip.joint_pos[40]), atol=0, rtol=0)
    torch.testing.assert_close(state.qvel[1, env.dof_addr], f32(long_.clip.joint_vel()[40]), atol=1e-5, rtol=0)
    assert torch.equal(state.qpos[[0, 2]], before[[0, 2]])
    assert env.episode_step.tolist() == [3, 0, 3]
    env.reset_to(torch.tensor([2]))
    state = env.backend.state()
    assert torch.equal(state.qpos[2], env.default_qpos) and torch.equal(state.qvel[2], torch.zeros_like(state.qvel[2]))
    assert torch.equal(state.qpos[0], before[0])


def test_still_reference_observation_is_the_pose_held_at_rest(fb: TrainedRun):
    """reference_observations(still=True) of a moving frame is what the simulator observes with the robot put
    in that pose at rest: positions as the moving frame's, every velocity zero."""
    long_ = by_name(fb)["long"]
    env = fb.env([long_], 1, episode_steps=10, backend="mujoco")
    frame = torch.tensor([60])
    still, moving = env.reference_observations(frame, still=True), env.reference_observations(frame)
    n = env.spec.num_joints
    assert moving["state"][0, n:2 * n].abs().max() > 0.1  # the frame is mid-motion
    assert torch.equal(still["state"][:, :n], moving["state"][:, :n])
    assert torch.equal(still["state"][:, 2 * n:2 * n + 3], moving["state"][:, 2 * n:2 * n + 3])
    assert torch.equal(still["state"][:, n:2 * n], torch.zeros(1, n))
    assert torch.equal(still["state"][:, 2 * n + 3:], torch.zeros(1, 3))
    qpos = env.default_qpos.clone()
    qpos[:3], qpos[3:7] = f32(long_.clip.root_pos[60]), f32(long_.clip.root_quat[60])
    qpos[env.qpos_addr] = f32(long_.clip.joint_pos[60])
    env.backend.set_state(torch.tensor([0]), qpos[None], torch.zeros(1, env.sim.model.nv))
    seen = env.observe()
    torch.testing.assert_close(seen["state"], still["state"], atol=1e-5, rtol=0)
    torch.testing.assert_close(seen["privileged_state"], still["privileged_state"], atol=1e-4, rtol=0)
    assert not torch.allclose(seen["privileged_state"], moving["privileged_state"], atol=1e-3)


# ---------------------------------------------------------------------------------------------- goals, rewards


def test_goal_episodes_start_at_the_goal_clips_first_frame_and_hold_the_goal(fb: TrainedRun, fb_cls):
    """One world per goal, each starting at its clip's frame 0; the reference is the goal pose throughout, and
    the final error is the mean |q_T − goal| of the recorded last state."""
    clips = by_name(fb)
    goals = [goal_at(clips["long"], 80), goal_at(clips["held"], 30), goal_at(clips["long"], 10)]
    out, rec = evaluator(fb, fb_cls, goal_steps=12).goal(goals)
    assert out["goals"] == ["long@80", "held@30", "long@10"] and rec.qpos.shape[:2] == (3, 13)
    env = fb.env([clips["long"]], 1, episode_steps=1, backend="mujoco")
    addr = env.qpos_addr
    for w, (g, name) in enumerate(zip(goals, ["long", "held", "long"], strict=True)):
        torch.testing.assert_close(rec.qpos[w, 0, addr], f32(clips[name].clip.joint_pos[0]), atol=0, rtol=0)
        torch.testing.assert_close(rec.qpos[w, 0, :3], f32(clips[name].clip.root_pos[0]), atol=0, rtol=0)
        assert torch.equal(rec.reference[w, :, addr], f32(g.joint_pos).expand(13, -1))
        final = float((rec.qpos[w, -1, addr].double() - torch.tensor(g.joint_pos)).abs().mean())
        for policy in ("trained", "untrained", "default_pose"):
            assert out["policies"][policy]["episodes"][w]["steps"] == 12
        assert out["policies"]["trained"]["episodes"][w]["final_mae"] == pytest.approx(final, rel=1e-5)
        assert rec.per_step[w, -1] == pytest.approx(final, rel=1e-5)


def test_user_rewards_score_their_own_world_from_the_default_pose(fb: TrainedRun, fb_cls, tmp_path, monkeypatch):
    """Two rewards of a user's module, one world each: every world starts at the standing default pose, the
    per-step reward of world i is reward i of the state after each step (root height, root x here), and the
    return is its sum."""
    (tmp_path / "my_eval_rewards.py").write_text(
        "def height(state):\n    return state.root_pos[:, 2]\n\n"
        "def forward(state):\n    return state.root_pos[:, 0] * 10\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    specs = ["my_eval_rewards:height", "my_eval_rewards:forward"]
    out, rec = evaluator(fb, fb_cls, reward_steps=15, reward_samples=300, rewards=specs).reward()
    assert out["rewards"] == specs and out["samples"] == 300 and rec.qpos.shape[:2] == (2, 16)
    default = fb.env(fb.clips("train"), 1, episode_steps=1, backend="mujoco").default_qpos
    assert torch.equal(rec.qpos[:, 0], default.expand(2, -1))
    torch.testing.assert_close(rec.per_step[0], rec.qpos[0, 1:, 2], atol=0, rtol=0)
    torch.testing.assert_close(rec.per_step[1], rec.qpos[1, 1:, 0] * 10, atol=1e-6, rtol=1e-6)
    returns = out["policies"]["trained"]["returns"]
    assert returns[specs[0]] == pytest.approx(float(rec.qpos[0, 1:, 2].sum()), rel=1e-5)
    assert out["policies"]["trained"]["mean_return"] == pytest.approx(np.mean(list(returns.values())))
    assert set(out["policies"]) == {"trained", "untrained", "default_pose"}


# ---------------------------------------------------------------------------------------------- baselines, TeCH


def test_untrained_baseline_is_the_runs_seeded_start_and_deterministic(fb_run: Path, fb: TrainedRun, fb_cls,
                                                                          manifest: Path, tmp_path):
    """The untrained agent has exactly the weights the trainer started this run from; two opens of the run
    give identical untrained results; the trained agent's weights and results differ from it."""
    def tensors(state: dict, prefix: str = "") -> dict[str, torch.Tensor]:
        out = {}
        for k, v in state.items():
            if isinstance(v, dict):
                out |= tensors(v, f"{prefix}{k}.")
            elif isinstance(v, torch.Tensor):
                out[f"{prefix}{k}"] = v
        return out

    env = fb.env(fb.clips("train"), 1, episode_steps=1, backend="mujoco")
    untrained, trained = tensors(fb.agent(fb_cls, env, trained=False).state_dict()), tensors(
        fb.agent(fb_cls, env).state_dict())
    start = tensors(Trainer(fb.cfg, tmp_path / "fresh", fb_cls).agent.state_dict())
    assert untrained.keys() == start.keys() and all(torch.equal(untrained[k], start[k]) for k in start)
    assert any(not torch.equal(untrained[k], trained[k]) for k in trained if "actor" in k)

    results = [evaluator(TrainedRun.open(fb_run, data=str(manifest)), fb_cls, segment_s=1.0,
                         max_segments=2).tracking("all")[0]["policies"] for _ in range(2)]
    assert results[0]["untrained"]["episodes"] == results[1]["untrained"]["episodes"]
    assert results[0]["trained"]["episodes"] == results[1]["trained"]["episodes"]
    assert results[0]["untrained"]["episodes"] != results[0]["trained"]["episodes"]

    # the untrained policy follows its own latents, not the trained agent's
    episodes = TrackingEpisodes(fb.clips("all"), make_env(fb), control_hz=50.0, segment_s=1.0, max_segments=2)
    fresh, trained_agent = fb.agent(fb_cls, episodes.env, trained=False), fb.agent(fb_cls, episodes.env)
    own = episodes.score(agent_policy(fresh), episodes.latents(fresh, CPU), CPU, metrics.FallCriteria())[0]
    borrowed = episodes.score(agent_policy(fresh), episodes.latents(trained_agent, CPU), CPU,
                              metrics.FallCriteria())[0]
    assert results[0]["untrained"]["episodes"] == [r.to_dict() for r in own]
    assert own != borrowed


@pytest.fixture(scope="module")
def tech_run(tmp_path_factory) -> Path:
    return train("tech", tmp_path_factory.mktemp("tech") / "run")


def test_tech_reward_suite_is_skipped_with_the_reason(tech_run: Path, manifest: Path, monkeypatch):
    """TeCH tracks and reaches goals, but its reward suite is skipped saying why, and `ufo prompt --reward`
    on a TeCH run is a one-line error (exit 2) with that reason."""
    tech = TrainedRun.open(tech_run, data=str(manifest))
    ev = evaluator(tech, get_registry().agent("tech"), segment_s=1.0, max_segments=2, reward_steps=5,
                   reward_samples=100, goal_steps=5)
    result, recording = ev.reward()
    assert recording is None and set(result) == {"skipped"}
    assert "reward prompting is FB's, not TeCH's" in result["skipped"] and "--algo fb" in result["skipped"]
    tracking, _ = ev.tracking("all")
    assert tracking["segments"] == 2 and set(tracking["policies"]) == {"trained", "untrained", "default_pose"}
    goal, _ = ev.goal([goal_at(by_name(tech)["mid"], 20)])
    assert goal["policies"]["trained"]["episodes"][0]["steps"] == 5

    from ufo_core.cli.main import app

    monkeypatch.setenv("COLUMNS", "300")
    result = CliRunner().invoke(app, ["prompt", str(tech_run), "--reward", "stand-still", "--steps", "5",
                                      "--no-video", "--backend", "mujoco"])
    assert result.exit_code == 2 and isinstance(result.exception, SystemExit), result.output
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "not TeCH's" in errors[0] and "Traceback" not in result.output
