"""The export of a trained run: its checkpoint's agent, rebuilt on a one-world CPU environment of the run's
robot and settings without motions (the source of the observation layout), written by `export_agent`. No
motion library is built: for a run on the embedded default that would solve its motions again."""

from __future__ import annotations

from pathlib import Path

from ufo_core.deploy.contract import Contract, Source
from ufo_core.eval.trained import TrainedRun
from ufo_core.export.writer import OPSET, ExportError, export_agent
from ufo_core.registry import get_registry


def export_run(run: Path, *, out: Path | None = None, checkpoint: str | None = None,
               opset: int = OPSET) -> tuple[Path, Contract]:
    """Export `run` (a run folder or a checkpoint folder) into `out` (default `<run>/export/step_<N>`);
    `checkpoint`: one of the run's checkpoints by folder name (e.g. step_000000000512) instead of the latest.
    Returns the export folder and its contract."""
    if checkpoint is not None:
        run = run / "checkpoints" / checkpoint
        if not run.is_dir():
            have = sorted(p.name for p in run.parent.glob("step_*")) if run.parent.is_dir() else []
            raise ExportError(f"--checkpoint {checkpoint}: no such checkpoint in {run.parent} (there: {have})")
    trained = TrainedRun.open(run, device="cpu")
    agent_cls = get_registry().agent(trained.cfg.algo)
    env = trained.layout_env()
    agent = trained.agent(agent_cls, env)
    out = out or trained.checkpoint.parent.parent / "export" / f"step_{trained.step}"
    source = Source(algo=trained.cfg.algo, checkpoint=trained.checkpoint.name, env_steps=trained.step)
    return out, export_agent(agent, env, out, source=source, opset=opset)
