"""Data-parallel training on torch.distributed: one process (rank) per device, each with its own worlds,
replay buffer and random streams, one agent replicated on every rank.

Launch is torchrun's (`torch.distributed.run`, which `ufo train --nproc N` calls for one host); a process
started by it finds RANK, WORLD_SIZE and LOCAL_RANK in its environment and `launch.join` joins the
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

Modules by concern: `group` (the process group and its guarded collectives), `buckets` (tensors packed into
flat collectives), `gradients` (gradient averaging overlapped with backward), `launch` (torchrun on one host,
joining its group), `replicas` (the agent state every rank holds identically), `rank_parts` (each rank's part of
a checkpoint), `priorities` (rank 0's window priorities for every rank's sampler).
"""

from ufo_core.errors import UfoError


class DistributedError(UfoError):
    """The process group cannot start as asked, or the ranks no longer agree."""
