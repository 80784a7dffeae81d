"""Starting a data-parallel job: torchrun on one host (`ufo train --nproc N`), and each rank joining the group
it started (installing the gradient reducer)."""

from __future__ import annotations

import os
from datetime import timedelta
from pathlib import Path

import torch
import torch.distributed as dist

from ufo_core.nn import optim
from ufo_core.train.distributed import DistributedError
from ufo_core.train.distributed.gradients import GradientAverager
from ufo_core.train.distributed.group import Distributed


def join(device: str = "auto", *, timeout_s: float = 1800.0) -> Distributed:
    """Join the group torchrun started (RANK/WORLD_SIZE/LOCAL_RANK set), else the single-process context.
    `device` is `train.device`: "auto" or "cuda" put rank r of a host on cuda:LOCAL_RANK (of the GPUs that
    CUDA_VISIBLE_DEVICES leaves), "cpu" trains on the CPU over gloo. `timeout_s` bounds every collective,
    so a rank that hangs ends the job instead of stalling it."""
    if "RANK" not in os.environ:
        return Distributed()
    rank, world, local = (int(os.environ[k]) for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"))
    cuda = device.startswith("cuda") or (device == "auto" and torch.cuda.is_available())
    if cuda:
        if device not in ("auto", "cuda"):
            raise DistributedError(
                f"train.device={device} names one GPU, but each rank takes cuda:LOCAL_RANK; "
                "set train.device=auto (or cuda) and choose GPUs with CUDA_VISIBLE_DEVICES"
            )
        visible = torch.cuda.device_count()
        per_host = int(os.environ.get("LOCAL_WORLD_SIZE", local + 1))
        if max(local + 1, per_host) > visible:
            raise DistributedError(
                f"rank {rank}: {per_host} processes on this host but {visible} GPU(s) visible "
                f"(CUDA_VISIBLE_DEVICES={os.environ.get('CUDA_VISIBLE_DEVICES', 'unset')}); start at most "
                f"{visible} per host (--nproc / --nproc-per-node) so that no two ranks share a GPU"
            )
        torch_device = torch.device("cuda", local)
        torch.cuda.set_device(torch_device)
        os.environ.setdefault("MUJOCO_EGL_DEVICE_ID", str(local))  # offscreen rendering on the rank's GPU
        _pin_warp(torch_device)
    else:
        torch_device = torch.device("cpu")
    dist.init_process_group(
        "nccl" if cuda else "gloo", timeout=timedelta(seconds=timeout_s), device_id=torch_device if cuda else None
    )
    ctx = Distributed(rank=rank, world_size=world, local_rank=local, device=torch_device, timeout_s=timeout_s)
    optim.set_gradient_reducer(GradientAverager(ctx))
    return ctx


def launch_local(nproc: int, args: list[str], *, run_dir: Path) -> int:
    """Run `python -m ufo_core <args>` as `nproc` ranks on this host through torchrun (`torch.distributed.run`,
    standalone rendezvous). Its elastic agent ends every rank as soon as one exits with an error, and no rank is
    restarted (a restart would resume from a checkpoint without being asked); a hung rank ends the job when
    a collective times out (`train.dist_timeout_s`). Returns 0, or raises naming the rank that failed first."""
    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError
    from torch.distributed.run import main as torchrun

    try:
        torchrun(
            [
                "--standalone",
                "--nnodes",
                "1",
                "--nproc-per-node",
                str(nproc),
                "--max-restarts",
                "0",
                "--monitor-interval",
                "1",
                "-m",
                "ufo_core",
                *args,
            ]
        )
    except ChildFailedError as exc:
        rank, failure = exc.get_first_failure()
        how = f"signal {failure.signal_name()}" if failure.exitcode < 0 else f"exit code {failure.exitcode}"
        raise DistributedError(
            f"rank {rank} of {nproc} failed ({how}; its error is printed above) and every rank "
            f"was stopped. The last complete checkpoint is intact: `ufo train --resume "
            f"{run_dir} --nproc {nproc}` continues from it"
        ) from None
    return 0


def _pin_warp(device: torch.device) -> None:
    """Make `device` MuJoCo-Warp's default so that a rank's worlds live on its own GPU (the trainer checks)."""
    try:
        import warp as wp
    except ImportError:
        return
    wp.init()
    wp.set_device(f"cuda:{device.index}")
