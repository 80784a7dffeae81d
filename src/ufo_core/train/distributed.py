"""Data-parallel training on torch.distributed: one process (rank) per device, each with its own worlds,
replay buffer and random streams, one agent replicated on every rank.

Launch is torchrun's (`torch.distributed.run`, which `ufo train --nproc N` calls for one host); a process
started by it finds RANK, WORLD_SIZE and LOCAL_RANK in its environment and `Distributed.from_env` joins the
group: NCCL with `cuda:LOCAL_RANK` when the training device is CUDA, gloo on the CPU. Without those variables
it returns the single-process context, whose collectives do nothing, so one process trains exactly as before.

What crosses ranks, and when (docs/distributed.md):
- start and resume: rank 0's agent tensors (module parameters and buffers, optimizer states) are broadcast;
- every optimizer step: the gradients of the groups being stepped, averaged in buckets (`Optimizers.step`
  enters the `GradientAverager` installed here around its backward pass, which reduces each bucket as soon
  as backward has produced all its gradients), so the parameters stay bitwise identical;
- every `agent.update`: the change of the modules' floating buffers (observation normalizer, reward scales)
  is averaged: their running averages are linear, so that is the running average of the ranks' mean batch
  statistics, and buffers nothing changed stay exact;
- every update round: whether every metric was finite; every log row: the metric sums (averaged) and rank 0's
  wall-clock decision to stop; every evaluation: rank 0's clip priorities;
- every checkpoint: a bitwise fingerprint of the replicated tensors (ranks that diverged stop the run), then each
  rank > 0 writes its own part (`checkpoints/ranks/step_N/rank<k>/`) before rank 0 commits the checkpoint.

Every collective is bounded by `train.dist_timeout_s`; one that fails (a rank hung, stopped or gone) raises a
`DistributedError` naming the collective, the rank reporting it and the ranks that did not report it.
"""

from __future__ import annotations

import os
import re
import shutil
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import timedelta
from functools import partial
from itertools import accumulate
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import Tensor, nn

from ufo_core.errors import UfoError
from ufo_core.nn import optim
from ufo_core.train.checkpoint import checkpoint_root
from ufo_core.train.state_io import save_state

#: rank k seeds its worlds, replay sampling, expert windows and agent with seed + k·stride
RANK_SEED_STRIDE = 1000
#: elements per collective: large enough that a paper-size update is a handful of all-reduces, small enough
#: that the flattened copy stays a fraction of the gradients' memory
BUCKET_ELEMENTS = 2**26
#: elements per gradient bucket (32 MiB of float32, DDP's order of size): large enough that a collective runs
#: near the link's bandwidth, small enough that the buckets of the last layers are reduced while backward is
#: still computing the first layers' gradients
GRADIENT_BUCKET_ELEMENTS = 2**23
#: where ranks > 0 keep their part of each checkpoint, under checkpoints/
RANKS_DIR = "ranks"
#: after a collective failed, how long a rank waits for the others to report the same failure: the ranks that
#: have not by then are named as the hung (or dead) ones
REPORT_GRACE_S = 3.0
_SOURCE_LOCATION = re.compile(r"\[[^\[\]]*\.(?:c|cc|cpp|cu|h|hpp):\d+\]\s*")


class DistributedError(UfoError):
    """The process group cannot start as asked, or the ranks no longer agree."""


@dataclass(frozen=True)
class Distributed:
    """This process's place in the job. The default is one process without a group."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    #: the rank's training device; None without a group (then `train.device` decides, as for one process)
    device: torch.device | None = None
    #: `train.dist_timeout_s`, the bound on every collective (named in the error when one fails)
    timeout_s: float = 1800.0

    @classmethod
    def from_env(cls, device: str = "auto", *, timeout_s: float = 1800.0) -> Distributed:
        """Join the group torchrun started (RANK/WORLD_SIZE/LOCAL_RANK set), else the single-process context.
        `device` is `train.device`: "auto" or "cuda" put rank r of a host on cuda:LOCAL_RANK (of the GPUs that
        CUDA_VISIBLE_DEVICES leaves), "cpu" trains on the CPU over gloo. `timeout_s` bounds every collective,
        so a rank that hangs ends the job instead of stalling it."""
        if "RANK" not in os.environ:
            return cls()
        rank, world, local = (int(os.environ[k]) for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"))
        cuda = device.startswith("cuda") or (device == "auto" and torch.cuda.is_available())
        if cuda:
            if device not in ("auto", "cuda"):
                raise DistributedError(f"train.device={device} names one GPU, but each rank takes cuda:LOCAL_RANK; "
                                       "set train.device=auto (or cuda) and choose GPUs with CUDA_VISIBLE_DEVICES")
            visible = torch.cuda.device_count()
            per_host = int(os.environ.get("LOCAL_WORLD_SIZE", local + 1))
            if max(local + 1, per_host) > visible:
                raise DistributedError(
                    f"rank {rank}: {per_host} processes on this host but {visible} GPU(s) visible "
                    f"(CUDA_VISIBLE_DEVICES={os.environ.get('CUDA_VISIBLE_DEVICES', 'unset')}); start at most "
                    f"{visible} per host (--nproc / --nproc-per-node) so that no two ranks share a GPU")
            torch_device = torch.device("cuda", local)
            torch.cuda.set_device(torch_device)
            os.environ.setdefault("MUJOCO_EGL_DEVICE_ID", str(local))  # offscreen rendering on the rank's GPU
            _pin_warp(torch_device)
        else:
            torch_device = torch.device("cpu")
        dist.init_process_group("nccl" if cuda else "gloo", timeout=timedelta(seconds=timeout_s),
                                device_id=torch_device if cuda else None)
        ctx = cls(rank=rank, world_size=world, local_rank=local, device=torch_device, timeout_s=timeout_s)
        optim.set_gradient_reducer(GradientAverager(ctx))
        return ctx

    @property
    def group(self) -> bool:
        """Whether this process is in a process group (world size 1 under torchrun included)."""
        return self.device is not None

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def rank_seed(self, seed: int) -> int:
        return seed + RANK_SEED_STRIDE * self.rank

    def close(self) -> None:
        if self.group and dist.is_initialized():
            optim.set_gradient_reducer(None)
            dist.destroy_process_group()

    # ------------------------------------------------------------------ collectives (no-ops without a group)
    def barrier(self) -> None:
        if self.group:
            with self.guard("barrier"):
                dist.barrier()

    def all_true(self, flag: bool) -> bool:
        return self._reduce_flag(flag, dist.ReduceOp.MIN)

    def any_true(self, flag: bool) -> bool:
        return self._reduce_flag(flag, dist.ReduceOp.MAX)

    def _reduce_flag(self, flag: bool, op) -> bool:
        if not self.group:
            return flag
        t = torch.tensor([int(flag)], device=self.device)
        with self.guard("flag all_reduce"):
            dist.all_reduce(t, op=op)
        return bool(t.item())

    def broadcast_object(self, obj: Any) -> Any:
        """Rank 0's `obj` (picklable) on every rank."""
        if not self.group:
            return obj
        box = [obj]
        with self.guard(f"broadcast of rank 0's {type(obj).__name__}"):
            dist.broadcast_object_list(box, src=0)
        return box[0]

    def broadcast_(self, tensors: Sequence[Tensor]) -> None:
        """Overwrite `tensors` with rank 0's, in buckets (one collective per dtype and BUCKET_ELEMENTS)."""
        if not self.group or self.world_size == 1:
            return
        for bucket in _buckets(tensors):
            flat = _flatten(bucket, self.device)
            with self.guard("broadcast of rank 0's agent tensors"):
                dist.broadcast(flat, src=0)
            _unflatten(flat, bucket)

    def mean_(self, tensors: Sequence[Tensor]) -> None:
        """Average floating `tensors` over ranks, in place and in buckets; every rank gets the same bits."""
        if not self.group:
            return
        for bucket in _buckets(tensors):
            flat = _flatten(bucket, self.device)
            with self.guard("all_reduce of averaged values (normalizer changes, metrics)"):
                dist.all_reduce(flat)
            _unflatten(flat.div_(self.world_size), bucket)

    def gather(self, tensor: Tensor) -> list[Tensor]:
        """Every rank's `tensor` (same shape on all), in rank order."""
        if not self.group:
            return [tensor]
        tensor = tensor.to(self.device)
        out = [torch.empty_like(tensor) for _ in range(self.world_size)]
        with self.guard("all_gather of fingerprints"):
            dist.all_gather(out, tensor)
        return out

    @contextmanager
    def guard(self, what: str, *, since: float | None = None) -> Iterator[None]:
        """Turn the backend's error of a failed collective (gloo's "Timed out waiting 1800000ms for recv", a
        closed connection) into a DistributedError naming `what`, this rank, the timeout and the ranks that
        did not report the failure. `since`: when the collective was launched (time.monotonic), for one
        waited on later. NCCL's watchdog ends the process itself when a collective times out, with its own
        message naming the operation and its sequence number."""
        start = time.monotonic() if since is None else since
        try:
            yield
        except RuntimeError as exc:  # DistBackendError and gloo's errors are RuntimeErrors
            waited = time.monotonic() - start
            silent = self._silent_ranks()
            who = ("" if silent is None else "; every rank saw it fail" if not silent else
                   f"; rank(s) {', '.join(map(str, silent))} did not report it within {REPORT_GRACE_S:g} s: hung "
                   "(stopped, deadlocked, stuck in I/O), dead, or far behind")
            # without the backend's "[path/file.cc:78] " source location, which the CLI's rich markup would
            # take for a closing tag
            cause = _SOURCE_LOCATION.sub("", str(exc)).strip()
            raise DistributedError(f"rank {self.rank} of {self.world_size}: the {what} did not complete (failed "
                                   f"after {waited:.1f} s, train.dist_timeout_s={self.timeout_s:g}){who}. "
                                   f"Backend: {cause}") from exc

    def _silent_ranks(self) -> list[int] | None:
        """The ranks that have not reported a failed collective in the group's store within REPORT_GRACE_S,
        after reporting this rank's: a hung or dead rank never reports, the others fail at about the same time
        (they wait on the same collectives). None when the store cannot tell (e.g. it is gone too)."""
        keys = [f"ufo/failed/{r}" for r in range(self.world_size)]
        try:
            store = dist.distributed_c10d._get_default_store()
            store.set(keys[self.rank], "1")
            deadline = time.monotonic() + min(REPORT_GRACE_S, self.timeout_s)
            while True:
                silent = [r for r, key in enumerate(keys) if not store.check([key])]
                if not silent or time.monotonic() > deadline:
                    return silent
                time.sleep(0.1)
        except (RuntimeError, ValueError):  # no default group or store, or the store's host is gone
            return None


class GradientAverager:
    """The reducer that `Optimizers.step` enters around `loss.backward(inputs=params)`: on leaving, every
    parameter holds the mean gradient over ranks. Overlap, as torch DDP does it: the stepped parameters are
    split into buckets of at most `bucket_elements` per dtype, in reverse order (backward produces the last
    layers' gradients first), and each bucket's all_reduce is launched asynchronously as soon as backward has
    accumulated all its gradients, while backward goes on with earlier layers.

    Every rank issues the same collectives in the same order, whatever gradients its backward produced: the
    buckets follow from the parameters being stepped only, and they are launched strictly in bucket order (a
    bucket ready early waits for the ones before it). A bucket with a parameter that this backward did not
    reach is launched when backward returns, its missing gradients as zeros. Each bucket also carries one
    slot per parameter that says which ranks had its gradient: a parameter that got one on any rank gets the
    mean on every rank (missing ones count as zero, as in DDP), one that got none keeps `grad = None` (Adam
    skips it, as in one process). The averaged gradients are views into the buckets (no copy back).

    The hooks live for one `step` call, so they never fire for another step's parameters nor for a backward
    outside `Optimizers.step`. `overlap=False` launches every bucket after backward returns: the same
    buckets and the same collectives, so the same bits (tested); it is the reference for measuring overlap."""

    def __init__(self, ctx: Distributed, *, bucket_elements: int = GRADIENT_BUCKET_ELEMENTS, overlap: bool = True):
        self.ctx, self.bucket_elements, self.overlap = ctx, bucket_elements, overlap
        #: buckets reduced so far, and how many of them were launched before their backward returned
        self.buckets_reduced = 0
        self.buckets_overlapped = 0

    @contextmanager
    def __call__(self, params: Sequence[nn.Parameter]) -> Iterator[None]:
        reduction = _GradientReduction(self.ctx, _unique(params)[::-1], self.bucket_elements)
        hooks = [p.register_post_accumulate_grad_hook(partial(reduction.ready, b, i))
                 for b, bucket in enumerate(reduction.buckets) for i, p in enumerate(bucket)] if self.overlap else []
        try:
            yield
        finally:
            for hook in hooks:
                hook.remove()
        self.buckets_overlapped += reduction.launched
        self.buckets_reduced += len(reduction.buckets)
        reduction.finish()


class _GradientReduction:
    """The bucketed all_reduce of one backward pass (see GradientAverager)."""

    def __init__(self, ctx: Distributed, params: list[nn.Parameter], bucket_elements: int):
        self.ctx = ctx
        self.buckets = _buckets(params, bucket_elements)
        self.offsets = [list(accumulate((p.numel() for p in bucket), initial=0)) for bucket in self.buckets]
        # each bucket: its gradients, then one presence slot per parameter
        self.flats = [torch.empty(o[-1] + len(b), dtype=b[0].dtype, device=ctx.device)
                      for o, b in zip(self.offsets, self.buckets, strict=True)]
        self.packed = [[False] * len(b) for b in self.buckets]
        self.waiting = [len(b) for b in self.buckets]  # gradients each bucket still waits for
        self.launched = 0  # buckets [0, launched) have their all_reduce in flight
        self.works: list[tuple[dist.Work, float]] = []

    def ready(self, b: int, i: int, param: nn.Parameter) -> None:
        """Post-accumulate-grad hook: `param` (bucket b, slot i) has its gradient of this backward."""
        if self.packed[b][i]:
            raise DistributedError(f"a parameter of shape {tuple(param.shape)} received its gradient twice in one "
                                   "backward pass (reentrant backward?); data-parallel training reduces each "
                                   "gradient once, when it is accumulated")
        self._pack(b, i)
        self.waiting[b] -= 1
        while self.launched < len(self.buckets) and self.waiting[self.launched] == 0:
            self._launch()

    def _pack(self, b: int, i: int) -> None:
        param, flat, (start, end) = self.buckets[b][i], self.flats[b], self.offsets[b][i:i + 2]
        if param.grad is None:
            flat[start:end].zero_()
            flat[self.offsets[b][-1] + i].fill_(0)
        else:
            flat[start:end].copy_(param.grad.reshape(-1))
        self.packed[b][i] = True

    def _launch(self) -> None:
        b, flat = self.launched, self.flats[self.launched]
        flat[self.offsets[b][-1]:].fill_(1)  # every gradient present; _pack zeroes the slot of a missing one
        for i, done in enumerate(self.packed[b]):
            if not done:
                self._pack(b, i)
        self.works.append((dist.all_reduce(flat, async_op=True), time.monotonic()))
        self.launched += 1

    def finish(self) -> None:
        """After backward: launch the buckets still waiting (in order), then give each parameter its mean."""
        while self.launched < len(self.buckets):
            self._launch()
        n = len(self.buckets)
        for b, (work, since) in enumerate(self.works):
            with self.ctx.guard(f"gradient all_reduce (bucket {b + 1} of {n}, {self.flats[b].numel():,} elements)",
                                since=since):
                work.wait()
            flat = self.flats[b].div_(self.ctx.world_size)
            grads, present = flat[:self.offsets[b][-1]], flat[self.offsets[b][-1]:]
            for i, p in enumerate(self.buckets[b]):
                # A rank without this gradient asks whether any rank had one (a host read, only in that case).
                if p.grad is not None or bool(present[i] > 0):
                    p.grad = grads[self.offsets[b][i]:self.offsets[b][i + 1]].view_as(p)


def launch_local(nproc: int, args: list[str], *, run_dir: Path) -> int:
    """Run `python -m ufo_core <args>` as `nproc` ranks on this host through torchrun (`torch.distributed.run`,
    standalone rendezvous). Its elastic agent ends every rank as soon as one exits with an error, and no rank is
    restarted (a restart would resume from a checkpoint without being asked); a hung rank ends the job when
    a collective times out (`train.dist_timeout_s`). Returns 0, or raises naming the rank that failed first."""
    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError
    from torch.distributed.run import main as torchrun

    try:
        torchrun(["--standalone", "--nnodes", "1", "--nproc-per-node", str(nproc), "--max-restarts", "0",
                  "--monitor-interval", "1", "-m", "ufo_core", *args])
    except ChildFailedError as exc:
        rank, failure = exc.get_first_failure()
        how = f"signal {failure.signal_name()}" if failure.exitcode < 0 else f"exit code {failure.exitcode}"
        raise DistributedError(f"rank {rank} of {nproc} failed ({how}; its error is printed above) and every rank "
                               f"was stopped. The last complete checkpoint is intact: `ufo train --resume "
                               f"{run_dir} --nproc {nproc}` continues from it") from None
    return 0


def _pin_warp(device: torch.device) -> None:
    """Make `device` MuJoCo-Warp's default so that a rank's worlds live on its own GPU (the trainer checks)."""
    try:
        import warp as wp
    except ImportError:
        return
    wp.init()
    wp.set_device(f"cuda:{device.index}")


def _buckets(tensors: Iterable[Tensor], limit: int = BUCKET_ELEMENTS) -> list[list[Tensor]]:
    """`tensors` in their order, split by dtype into buckets of at most `limit` elements (a larger tensor
    gets a bucket of its own): the same on every rank for the same tensor shapes."""
    by_dtype: dict[torch.dtype, list[list[Tensor]]] = {}
    filled: dict[torch.dtype, int] = {}
    for t in tensors:
        groups = by_dtype.setdefault(t.dtype, [[]])
        if groups[-1] and filled[t.dtype] + t.numel() > limit:
            groups.append([])
            filled[t.dtype] = 0
        groups[-1].append(t)
        filled[t.dtype] = filled.get(t.dtype, 0) + t.numel()
    return [b for groups in by_dtype.values() for b in groups if b]


def _flatten(bucket: list[Tensor], device: torch.device) -> Tensor:
    return torch.cat([t.detach().reshape(-1).to(device) for t in bucket])


def _unflatten(flat: Tensor, bucket: list[Tensor]) -> None:
    offset = 0
    for t in bucket:
        n = t.numel()
        t.detach().copy_(flat[offset:offset + n].view_as(t))
        offset += n


# ---------------------------------------------------------------------- the replicated agent
class Replicas:
    """The part of an agent that every rank holds identically: the parameters and buffers of the modules
    and the states of the optimizers it keeps as attributes (the Agent protocol exposes nothing more, so
    they are found there). The rest of its state (random streams, latent buffers) is the rank's own."""

    def __init__(self, agent: Any, ctx: Distributed):
        self.agent, self.ctx = agent, ctx
        self.modules = _unique(v for v in vars(agent).values() if isinstance(v, nn.Module))
        self.optimizers = _unique(o for v in vars(agent).values() for o in _optimizers_of(v))
        self.float_buffers = _unique(b for m in self.modules for b in m.buffers() if b.is_floating_point())
        if ctx.group and ctx.world_size > 1:
            self._check_coverage(agent)

    def _check_coverage(self, agent: Any) -> None:
        """Refuse an agent whose training would silently differ across ranks: a torch optimizer outside
        `Optimizers` (its gradients would not be averaged) or optimized parameters outside the modules found
        (they would not be broadcast)."""
        if any(isinstance(v, torch.optim.Optimizer) for v in vars(agent).values()):
            raise DistributedError(f"{type(agent).__name__} steps a torch optimizer of its own: data-parallel "
                                   "training averages gradients in ufo_core.nn.Optimizers; use it instead")
        known = {id(p) for m in self.modules for p in m.parameters()}
        stray = [p for o in self.optimizers for g in o.param_groups for p in g["params"] if id(p) not in known]
        if stray:
            raise DistributedError(f"{type(agent).__name__} optimizes {len(stray)} parameter(s) outside the modules "
                                   "it holds as attributes, which rank 0 could not broadcast: keep every network "
                                   "in an nn.Module attribute of the agent")

    def tensors(self) -> list[Tensor]:
        """Every replicated tensor, in an order that is the same on every rank."""
        out = [t for m in self.modules for t in m.state_dict().values()]
        for opt in self.optimizers:
            for group in opt.param_groups:
                for p in group["params"]:
                    out += [v for _, v in sorted(opt.state.get(p, {}).items()) if isinstance(v, Tensor)]
        return _unique(out)

    def broadcast(self) -> None:
        self.ctx.broadcast_(self.tensors())

    def update(self, replay) -> dict[str, Tensor]:
        """`agent.update(replay)`, then every floating buffer set to its value before plus the ranks' mean change."""
        if not self.ctx.group or self.ctx.world_size == 1 or not self.float_buffers:
            return self.agent.update(replay)
        before = [b.detach().clone() for b in self.float_buffers]
        metrics = self.agent.update(replay)
        change = [b - b0 for b, b0 in zip(self.float_buffers, before, strict=True)]
        self.ctx.mean_(change)
        for b, b0, d in zip(self.float_buffers, before, change, strict=True):
            b.copy_(b0 + d)
        return metrics

    def private(self, state: dict[str, Any]) -> dict[str, Any]:
        """The top-level entries of `agent.state_dict()` that are this rank's own: those holding a tensor
        outside the replicated ones, or no tensor at all (numbers). An agent whose state_dict copies its
        tensors has everything classed as its own: its rank checkpoints get bigger, never wrong."""
        shared = {t.data_ptr() for t in self.tensors()}

        def own(tree: Any) -> bool:
            found = list(_tensors(tree))
            return not found or any(t.data_ptr() not in shared for t in found)

        return {k: v for k, v in state.items() if own(v)}

    def check(self) -> None:
        """Raise on every rank if any rank's replicated tensors differ from rank 0's in any bit."""
        if not self.ctx.group or self.ctx.world_size == 1:
            return
        prints = self.ctx.gather(fingerprint(self.tensors()))
        bad = [r for r, p in enumerate(prints) if not torch.equal(p, prints[0])]
        if bad:
            raise DistributedError(f"ranks {bad} hold different agent parameters than rank 0 (bitwise fingerprint); "
                                   "an update ran differently on some rank (e.g. a data-dependent set of gradients)")


def fingerprint(tensors: Sequence[Tensor]) -> Tensor:
    """(2,) int64 sums of every tensor's raw bits and of their squares (wrapping): equal for bitwise-equal
    tensors, and different for any realistic divergence; computed on the tensors' device, in chunks."""
    acc = torch.zeros(2, dtype=torch.int64, device=tensors[0].device if tensors else "cpu")
    ints = {1: torch.uint8, 2: torch.int16, 4: torch.int32, 8: torch.int64}
    for t in tensors:
        flat = t.detach().reshape(-1)
        if flat.dtype == torch.bool:
            flat = flat.to(torch.uint8)
        bits = flat.view(ints[flat.element_size()])
        for chunk in bits.split(2**24):
            c = chunk.to(device=acc.device, dtype=torch.int64)
            acc += torch.stack([c.sum(), (c * c).sum()])
    return acc


def _optimizers_of(value: Any) -> list[torch.optim.Optimizer]:
    if isinstance(value, torch.optim.Optimizer):
        return [value]
    if isinstance(value, optim.Optimizers):
        return list(value.optimizers.values())
    return []


def _unique(items: Iterable[Any]) -> list[Any]:
    seen: set[int] = set()
    out = []
    for x in items:
        if id(x) not in seen:
            seen.add(id(x))
            out.append(x)
    return out


def _tensors(tree: Any):
    if isinstance(tree, Tensor):
        yield tree
    elif isinstance(tree, dict):
        for v in tree.values():
            yield from _tensors(v)
    elif isinstance(tree, list | tuple):
        for v in tree:
            yield from _tensors(v)


# ---------------------------------------------------------------------- checkpoints of several ranks
def rank_folder(checkpoint: Path, rank: int) -> Path:
    """Where rank `rank` > 0 keeps its part of `checkpoint` (checkpoints/step_N)."""
    return checkpoint.parent / RANKS_DIR / checkpoint.name / f"rank{rank}"


def save_rank_part(run_dir: Path, step: int, rank: int, parts: dict[str, Any]) -> None:
    """Write rank `rank`'s parts, complete or not at all (temporary folder, then rename), before rank 0
    commits the checkpoint: `checkpoints/latest` then never names a checkpoint with a rank part missing."""
    final = rank_folder(checkpoint_root(run_dir) / f"step_{step:012d}", rank)
    tmp = final.with_name(f".{final.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name, tree in parts.items():
        save_state(tmp / name, tree)
    shutil.rmtree(final, ignore_errors=True)
    tmp.rename(final)


def prune_rank_parts(run_dir: Path) -> None:
    """Drop the rank parts of checkpoints that no longer exist (rank 0 keeps `keep_checkpoints`)."""
    root = checkpoint_root(run_dir)
    for folder in (root / RANKS_DIR).glob("step_*"):
        if not (root / folder.name).is_dir():
            shutil.rmtree(folder)


def priorities_from_rank0(ctx: Distributed, priorities: np.ndarray) -> np.ndarray:
    """Rank 0's clip priorities (after its evaluation) for every rank's sampler."""
    if not ctx.group:
        return priorities
    t = torch.as_tensor(priorities, dtype=torch.float64, device=ctx.device)
    with ctx.guard("broadcast of rank 0's clip priorities"):
        dist.broadcast(t, src=0)
    return t.cpu().numpy()
