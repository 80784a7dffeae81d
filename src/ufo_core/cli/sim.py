"""`ufo sim …`: the simulation model and environment of a robot, and videos of it."""

from __future__ import annotations

from pathlib import Path

import typer

from ufo_core.cli.common import console, friendly, load_robot

app = typer.Typer(help="Simulation: model summary, environment check, videos.", no_args_is_help=True)


@app.command("info")
@friendly
def info(robot: str = typer.Option("g1"), num_envs: int = typer.Option(4),
         backend: str = typer.Option("auto", help="auto, mujoco or mujoco-warp")) -> None:
    """Build the training model and the environment; print sizes, observation dims and sensors."""
    from ufo_core.env.config import EnvConfig
    from ufo_core.env.humanoid import HumanoidEnv

    model = load_robot(robot)
    env = HumanoidEnv(model, EnvConfig(num_envs=num_envs, backend=backend))
    m = env.sim.model
    console.print(f"{robot}: nq {m.nq}, nv {m.nv}, nu {m.nu}, geoms {m.ngeom}, timestep {m.opt.timestep} s, "
                  f"decimation {env.decimation}, backend {type(env.backend).__name__} on {env.device}")
    console.print(f"observations: {env.observation_dims}")
    console.print(f"contact-force sensors: {', '.join(env.sim.sensor_bodies)}")


@app.command("render")
@friendly
def render(out: Path = typer.Option(Path("runs/video.mp4")), robot: str = typer.Option("g1"),
           manifest: Path = typer.Option(None, help="Motion manifest (default: the synthetic set)."),
           clip: str = typer.Option(None, help="Clip name (default: the first)."),
           mode: str = typer.Option("reference", help="reference: play the clip; pd: simulate PD tracking of it."),
           seconds: float = typer.Option(5.0), width: int = typer.Option(480), height: int = typer.Option(360)) -> None:
    """Render a clip to MP4 offscreen: as recorded (reference) or simulated with the PD targets set to its
    joint positions (pd, open loop: shows what the physics does without a policy)."""
    if out.is_dir():
        raise typer.BadParameter(f"{out} is a folder; give the video's file name, e.g. {out / 'video.mp4'}",
                                 param_hint="--out")
    from ufo_core.sim.video import choose_gl

    choose_gl()  # before anything imports mujoco
    import numpy as np

    from ufo_core.motion.kinematics import clip_qpos
    from ufo_core.sim.video import render_qpos

    model = load_robot(robot)
    library = _library(model, manifest)
    chosen = next((c for c in library.clips if clip in (None, c.clip.name)), None)
    if chosen is None:
        raise typer.BadParameter(f"no clip '{clip}'; clips: {[c.clip.name for c in library.clips][:20]}")
    frames = min(chosen.clip.num_frames, int(seconds * library.control_hz) + 1)
    if mode == "reference":
        qpos = clip_qpos(model, chosen.clip)[:frames]
    elif mode == "pd":
        qpos = _simulate_pd(model, library, chosen, frames)
    else:
        raise typer.BadParameter("mode is 'reference' or 'pd'")
    path = render_qpos(model, np.asarray(qpos), out, fps=library.control_hz, width=width, height=height)
    console.print(f"wrote {path} ({len(qpos)} frames, {chosen.clip.name}, {mode})")


def _library(model, manifest: Path | None):
    from ufo_core.motion.cache import MotionCache
    from ufo_core.motion.library import MotionLibrary
    from ufo_core.motion.manifest import Manifest

    if manifest is None:
        return MotionLibrary.synthetic(model)
    spec, base = Manifest.read(manifest)
    return MotionLibrary.from_manifest(spec, base, model, cache=MotionCache())


def _simulate_pd(model, library, chosen, frames: int):
    import torch

    from ufo_core.env.config import DomainRandomization, EnvConfig, ObservationNoise
    from ufo_core.env.humanoid import HumanoidEnv
    from ufo_core.motion.library import MotionLibrary

    single = MotionLibrary(model, library.control_hz, [chosen], {chosen.dataset: 1.0})
    cfg = EnvConfig(num_envs=1, backend="mujoco", lie_down_prob=0.0, episode_s=frames / library.control_hz + 1,
                    noise=ObservationNoise(enabled=False), domain_rand=DomainRandomization.off())
    env = HumanoidEnv(model, cfg, single)
    env.motions.length[:] = 1  # start at frame 0
    env.reset()
    ref = torch.as_tensor(chosen.clip.joint_pos, dtype=torch.float32)
    scale = env.action_scale * env.spec.action.clip
    out = []
    for t in range(frames):
        out.append(env.backend.state().qpos[0].numpy().copy())
        action = ((ref[min(t + 1, len(ref) - 1)] - env.default_pos) / scale)[None]
        env.step(action)
    return out
