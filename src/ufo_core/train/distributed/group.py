"""The process group of a data-parallel job and its collectives, each bounded by `train.dist_timeout_s` and
turned into a `DistributedError` naming what failed and which ranks went silent. Without a group every
collective does nothing, so one process trains exactly as before."""

from __future__ import annotations

import re
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import Tensor

from ufo_core.nn import optim
from ufo_core.train.distributed import DistributedError
from ufo_core.train.distributed.buckets import buckets, flatten, unflatten

#: rank k seeds its worlds, replay sampling, expert windows and agent with seed + k·stride
RANK_SEED_STRIDE = 1000
#: after a collective failed, how long a rank waits for the others to report the same failure: the ranks that
#: have not by then are named as the hung (or dead) ones
REPORT_GRACE_S = 3.0
_SOURCE_LOCATION = re.compile(r"\[[^\[\]]*\.(?:c|cc|cpp|cu|h|hpp):\d+\]\s*")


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
        for bucket in buckets(tensors):
            flat = flatten(bucket, self.device)
            with self.guard("broadcast of rank 0's agent tensors"):
                dist.broadcast(flat, src=0)
            unflatten(flat, bucket)

    def mean_(self, tensors: Sequence[Tensor]) -> None:
        """Average floating `tensors` over ranks, in place and in buckets; every rank gets the same bits."""
        if not self.group:
            return
        for bucket in buckets(tensors):
            flat = flatten(bucket, self.device)
            with self.guard("all_reduce of averaged values (normalizer changes, metrics)"):
                dist.all_reduce(flat)
            unflatten(flat.div_(self.world_size), bucket)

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
            who = (
                ""
                if silent is None
                else "; every rank saw it fail"
                if not silent
                else f"; rank(s) {', '.join(map(str, silent))} did not report it within {REPORT_GRACE_S:g} s: hung "
                "(stopped, deadlocked, stuck in I/O), dead, or far behind"
            )
            # without the backend's "[path/file.cc:78] " source location, which the CLI's rich markup would
            # take for a closing tag
            cause = _SOURCE_LOCATION.sub("", str(exc)).strip()
            raise DistributedError(
                f"rank {self.rank} of {self.world_size}: the {what} did not complete (failed "
                f"after {waited:.1f} s, train.dist_timeout_s={self.timeout_s:g}){who}. "
                f"Backend: {cause}"
            ) from exc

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
