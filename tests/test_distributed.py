"""Data-parallel training with 2 gloo ranks on the CPU, launched by torchrun as a user would: gradient
averaging against a one-process reference, the overlapped reduction against the synchronous one (3 ranks), a
stopped rank ending the job with a clear error, a 2-rank FB run that resumes exactly after one rank is killed,
and two "hosts" (two torchrun launchers meeting at a c10d rendezvous on 127.0.0.1) matching one host.

Every child process is bounded: a test that hangs kills its process group and fails."""

from __future__ import annotations

import copy
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from torch import nn

from ufo_core.nn import Optimizers, optim
from ufo_core.nn.normalizers import ObsNormalizer
from ufo_core.train.checkpoint import load_part, resolve_checkpoint
from ufo_core.train.distributed.gradients import GradientAverager
from ufo_core.train.distributed.group import REPORT_GRACE_S
from ufo_core.train.distributed.launch import join
from ufo_core.train.distributed.replicas import Replicas, fingerprint
from ufo_core.train.run_log import read_metrics

BATCH = 16
#: a tiny FB on 4 worlds per rank, one torch thread: a few hundred env steps in tens of seconds per run
SMALL = ["env.threads=1", "train.seed_steps=64", "train.update_every=32", "train.num_updates=1",
         "train.buffer_size=2048", "train.log_every=64", "train.checkpoint_every=128", "train.tensorboard=false",
         "train.eval_every=0", "train.dist_timeout_s=60", "agent.batch_size=32", "agent.forward.hidden=32",
         "agent.critic.hidden=32", "agent.aux_critic.hidden=32", "agent.actor.hidden=32",
         "agent.backward.hidden=32", "agent.discriminator.hidden=32", "agent.rollout_expert_length=20",
         "agent.update_z_every_step=10"]
TRAIN = ["train", "--algo", "fb", "--robot", "g1", "--preset", "tiny", "--num-envs", "4", "--env-steps", "384",
         "--seed", "3", *(x for s in SMALL for x in ("--set", s))]
TIMEOUT = 400
#: train.dist_timeout_s of the hang test: small, yet above a loaded 2-core machine's start-up skew of two ranks
HANG_TIMEOUT_S = 6


# ---------------------------------------------------------------------- gradient averaging
class _PairAgent:
    """Two encoders on a contrastive loss that pairs every sample with every other of its batch (as FB's and
    TeCH's losses do), behind an observation normalizer: what data-parallel averaging must get right. No
    biases: g's would get an exactly-zero gradient, whose rounding noise Adam scales up to a full step."""

    def __init__(self, seed: int):
        torch.manual_seed(seed)
        self.nets = nn.ModuleDict({"normalizer": ObsNormalizer({"x": 4}), "f": nn.Linear(4, 8, bias=False),
                                   "g": nn.Linear(4, 8, bias=False)})
        self.optimizers = Optimizers({"f": (self.nets.f.parameters(), 1e-2), "g": (self.nets.g.parameters(), 1e-2)})

    def loss(self, batch: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        x, y = batch
        self.nets.normalizer.update({"x": torch.cat([x, y])})
        norm = self.nets.normalizer
        logits = self.nets.f(norm({"x": x})["x"]) @ self.nets.g(norm({"x": y})["x"]).T
        return nn.functional.cross_entropy(logits, torch.arange(x.shape[0]))

    def update(self, batch) -> dict[str, torch.Tensor]:
        loss = self.loss(batch)
        self.optimizers.step(["f", "g"], loss)
        return {"loss": loss.detach()}


def _batch(rank: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(100 + rank)
    x = torch.randn(BATCH, 4, generator=g) * (1 + rank)
    return x, x + 0.1 * torch.randn(BATCH, 4, generator=g)


def _gradient_worker(out: Path) -> None:
    """One rank (under torchrun): a differently initialised agent, rank 0's broadcast, one update."""
    torch.set_num_threads(1)
    ctx = join("cpu", timeout_s=60)
    agent = _PairAgent(seed=ctx.rank_seed(0))
    replicas = Replicas(agent, ctx)
    replicas.broadcast()
    replicas.update(_batch(ctx.rank))
    grads = {k: p.grad for k, p in agent.nets.named_parameters()}  # the averaged gradient that was stepped
    torch.save({"state": agent.nets.state_dict(), "grads": grads}, out / f"rank{ctx.rank}.pt")
    ctx.close()


def _reference(batches) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """One process: rank 0's initial agent, the mean of the gradients (and of the normalizer's changes) of
    each batch on its own; and, for contrast, the update on the batches joined into one."""
    start = _PairAgent(seed=0)
    buffers0 = [b.clone() for b in start.nets.buffers()]
    grads, changes = [], []
    for batch in batches:
        agent = copy.deepcopy(start)
        agent.loss(batch).backward()
        grads.append([p.grad for p in agent.nets.parameters()])
        changes.append([b - b0 for b, b0 in zip(agent.nets.buffers(), buffers0, strict=True)])
    mean = copy.deepcopy(start)
    for p, *gs in zip(mean.nets.parameters(), *grads, strict=True):
        p.grad = sum(gs) / len(gs)
    for opt in mean.optimizers.optimizers.values():
        opt.step()
    with torch.no_grad():
        for b, b0, *ds in zip(mean.nets.buffers(), buffers0, *changes, strict=True):
            if b.is_floating_point():
                b.copy_(b0 + sum(ds) / len(ds))
            else:
                b.copy_(b0 + ds[0])
    joined = copy.deepcopy(start)
    joined.update(tuple(torch.cat(parts) for parts in zip(*batches, strict=True)))
    grads = {k: p.grad for k, p in mean.nets.named_parameters()}
    return mean.nets.state_dict(), grads, joined.nets.state_dict()


def _torchrun(nproc: int, worker: str, out: Path) -> list[str]:
    """The command that runs `worker` (a key of WORKERS) as `nproc` ranks on this host."""
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(nproc),
            "--max-restarts", "0", "--monitor-interval", "1", __file__, worker, str(out)]


def test_two_ranks_average_gradients_of_their_own_batches_bitwise_alike(tmp_path: Path):
    result = _run(_torchrun(2, "gradients", tmp_path), cwd=tmp_path, timeout=120)
    assert result.returncode == 0, result.stdout[-3000:]
    saved0, saved1 = (torch.load(tmp_path / f"rank{r}.pt") for r in (0, 1))
    rank0, rank1 = saved0["state"], saved1["state"]
    assert all(torch.equal(rank0[k], rank1[k]) for k in rank0), "ranks differ after the update"
    assert not torch.equal(rank0["f.weight"], _PairAgent(seed=0).nets.f.weight), "no update happened"
    mean, grads, joined = _reference([_batch(0), _batch(1)])
    for k, g in grads.items():
        torch.testing.assert_close(saved0["grads"][k], g, rtol=1e-5, atol=1e-7)
    for k in rank0:
        torch.testing.assert_close(rank0[k], mean[k], rtol=1e-5, atol=1e-6)
    # Not one 2B batch: the loss pairs samples within a batch, so joining the batches is another update.
    assert not torch.allclose(rank0["f.weight"], joined["f.weight"], atol=1e-4)


class _ActorCritic:
    """Stepped as the real agents are: a critic step, then an actor step whose loss reaches through the critic
    (backward into the actor only); a head that only rank 0 uses and one that no rank uses; buckets of at most
    300 elements, so that every step has several."""

    def __init__(self):
        torch.manual_seed(0)
        self.nets = nn.ModuleDict({
            "critic": nn.Sequential(nn.Linear(6, 32), nn.Tanh(), nn.Linear(32, 32), nn.Tanh(), nn.Linear(32, 1)),
            "actor": nn.Sequential(nn.Linear(4, 32), nn.Tanh(), nn.Linear(32, 2)),
            "rank0_only": nn.Linear(4, 2), "unused": nn.Linear(4, 2)})
        heads = [p for k in ("actor", "rank0_only", "unused") for p in self.nets[k].parameters()]
        self.optimizers = Optimizers({"critic": (self.nets.critic.parameters(), 1e-2), "actor": (heads, 1e-2)},
                                     clip_grad_norm=1.0)

    def q(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.nets.critic(torch.cat([obs, action], -1))

    def update(self, obs: torch.Tensor, target: torch.Tensor, rank: int) -> None:
        self.optimizers.step(["critic"], ((self.q(obs, self.nets.actor(obs).detach()) - target) ** 2).mean())
        action = self.nets.actor(obs) + (self.nets.rank0_only(obs) if rank == 0 else 0)
        self.optimizers.step(["actor"], -self.q(obs, action).mean())


def _overlap_worker(out: Path) -> None:
    """One rank: three updates of the same agent on the rank's own batches, with the synchronous reduction,
    then with the overlapped one; rank 0 also runs a backward of its own (outside any step) before each."""
    torch.set_num_threads(1)
    ctx = join("cpu", timeout_s=30)
    g = torch.Generator().manual_seed(ctx.rank)
    batches = [(torch.randn(BATCH, 4, generator=g), torch.randn(BATCH, 1, generator=g)) for _ in range(3)]
    saved = {}
    for overlap in (False, True):
        reducer = GradientAverager(ctx, bucket_elements=300, overlap=overlap)
        optim.set_gradient_reducer(reducer)
        agent = _ActorCritic()
        for obs, target in batches:
            if ctx.rank == 0:  # would launch a collective on rank 0 alone if a step's hooks outlived it
                agent.q(obs, agent.nets.actor(obs)).sum().backward()
            agent.update(obs, target, ctx.rank)
        saved["overlap" if overlap else "sync"] = {
            "state": agent.nets.state_dict(), "optim": agent.optimizers.state_dict(),
            "grads": {k: p.grad for k, p in agent.nets.named_parameters()},
            "buckets": (reducer.buckets_reduced, reducer.buckets_overlapped)}
    torch.save(saved, out / f"rank{ctx.rank}.pt")
    ctx.close()


def _assert_bitwise(a, b, where: str = "") -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _assert_bitwise(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), where
    else:
        assert a == b, where


def test_overlapped_reduction_equals_the_synchronous_one_bit_for_bit(tmp_path: Path):
    """3 ranks, so that the summation order is not trivially symmetric as with 2."""
    result = _run(_torchrun(3, "overlap", tmp_path), cwd=tmp_path, timeout=120)
    assert result.returncode == 0, result.stdout[-3000:]
    saved = [torch.load(tmp_path / f"rank{r}.pt") for r in range(3)]
    for rank, s in enumerate(saved):
        _assert_bitwise(s["overlap"]["state"], s["sync"]["state"], f"rank {rank} state")
        _assert_bitwise(s["overlap"]["optim"], s["sync"]["optim"], f"rank {rank} optimizer")
        _assert_bitwise(s["overlap"]["grads"], s["sync"]["grads"], f"rank {rank} grads")
        reduced, overlapped = s["overlap"]["buckets"]
        # the critic's buckets are reduced during backward; the actor's first bucket holds the parameters that
        # no backward reaches, so its buckets wait for backward to return
        assert 0 < overlapped < reduced, s["overlap"]["buckets"]
        assert s["sync"]["buckets"] == (reduced, 0)
    for s in saved[1:]:
        _assert_bitwise(s["overlap"], saved[0]["overlap"], "ranks differ")
    grads, state = saved[1]["overlap"]["grads"], saved[1]["overlap"]["state"]
    assert grads["unused.weight"] is None and grads["unused.bias"] is None  # no rank had one: Adam skipped it
    torch.testing.assert_close(state["unused.weight"], _ActorCritic().nets.unused.weight, rtol=0, atol=0)
    assert grads["rank0_only.weight"].abs().sum() > 0  # rank 0's gradient, averaged with rank 1's and 2's zeros


def _hang_worker(out: Path) -> None:
    """One rank training until stopped from outside (bounded at 2 minutes), with every collective a gradient
    all_reduce; it says that it is under way after 3 updates."""
    torch.set_num_threads(1)
    ctx = join("cpu", timeout_s=HANG_TIMEOUT_S)
    agent = _PairAgent(seed=0)
    end = time.monotonic() + 120
    updates = 0
    while time.monotonic() < end:
        agent.update(_batch(ctx.rank))
        updates += 1
        if updates == 3:
            (out / f"rank{ctx.rank}.training").touch()
    ctx.close()


def _wait_for(condition: Callable[[], bool], timeout: float, what: str) -> float:
    """Poll `condition` until it holds (returns the time it did) or fail after `timeout` s."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"{what} within {timeout} s")
        time.sleep(0.05)
    return time.monotonic()


def test_a_stopped_rank_ends_the_job_with_the_collective_and_rank_named(tmp_path: Path):
    proc = subprocess.Popen(_torchrun(2, "hang", tmp_path), cwd=tmp_path, env=_env(tmp_path),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines: list[tuple[float, str]] = []

    def read() -> None:
        for line in proc.stdout:
            lines.append((time.monotonic(), line))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    victim = None
    try:
        _wait_for(lambda: (tmp_path / "rank1.training").exists() or proc.poll() is not None, 90, "no training")
        victim = _worker_pid(proc.pid, 1)
        assert victim is not None, "rank 1 not found"
        os.kill(victim, signal.SIGSTOP)
        stopped_at = time.monotonic()
        bound = HANG_TIMEOUT_S + REPORT_GRACE_S + 20
        failed_at = _wait_for(lambda: any("DistributedError" in line for _, line in lines) or proc.poll() is not None,
                              bound, "rank 0 did not fail")
        # rank 0 exits by itself, and torchrun starts stopping the others (SIGTERM, then SIGKILL after 30 s for a
        # stopped rank, which the test does not wait for)
        _wait_for(lambda: any("closing signal SIGTERM" in line for _, line in lines), 30, "rank 0 did not exit")
        os.kill(victim, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if victim is not None and proc.poll() is None:
            os.kill(victim, signal.SIGKILL)  # also ends a stopped process
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        reader.join(timeout=10)
    out = " ".join("".join(line for _, line in lines).split())
    assert proc.returncode != 0, out[-3000:]
    assert HANG_TIMEOUT_S - 1 < failed_at - stopped_at < bound, (failed_at - stopped_at, out[-3000:])
    assert ("rank 0 of 2: the gradient all_reduce (bucket 1 of 1, 66 elements) did not complete (failed after "
            in out), out[-3000:]
    assert f"train.dist_timeout_s={HANG_TIMEOUT_S}); rank(s) 1 did not report it within" in out, out[-3000:]
    root_cause = out.split("Root Cause (first observed failure):")[1]
    assert "rank : 0 (local_rank: 0) exitcode : 1 " in root_cause, root_cause


def test_fingerprint_sees_a_single_bit():
    t = torch.randn(1000)
    flipped = t.clone()
    flipped.view(torch.int32)[517] ^= 1
    assert torch.equal(fingerprint([t]), fingerprint([t.clone()]))
    assert not torch.equal(fingerprint([t]), fingerprint([flipped]))


# ---------------------------------------------------------------------- training runs
def _env(tmp_path: Path) -> dict[str, str]:
    return {**os.environ, "UFO_CACHE_DIR": str(tmp_path.parent / "cache"), "OMP_NUM_THREADS": "1",
            "COLUMNS": "200"}


def _run(cmd: list[str], *, cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    """`cmd` in its own process group, killed with all its children when it outlives `timeout`."""
    proc = subprocess.Popen(cmd, cwd=cwd, env=_env(cwd), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        pytest.fail(f"{cmd[:6]} ran past {timeout} s:\n{out[-3000:]}")
    return subprocess.CompletedProcess(cmd, proc.returncode, out, "")


def _ufo(*args: str, cwd: Path, timeout: float = TIMEOUT) -> subprocess.CompletedProcess:
    return _run([sys.executable, "-m", "ufo_core", *args], cwd=cwd, timeout=timeout)


def comparable(rows: list[dict[str, float]]) -> list[dict[str, float]]:
    return [{k: v for k, v in r.items() if not k.startswith("time/")} for r in rows]


@pytest.fixture(scope="module")
def one_host(tmp_path_factory) -> Path:
    """An uninterrupted 2-rank run on one host (`ufo train --nproc 2`)."""
    cwd = tmp_path_factory.mktemp("one_host")
    result = _ufo(*TRAIN, "--nproc", "2", "--out", "run", cwd=cwd)
    assert result.returncode == 0, result.stdout[-3000:]
    return cwd / "run"


def test_two_rank_run_writes_rank_parts_and_checks_replicas(one_host: Path):
    rows = read_metrics(one_host / "metrics.csv")
    assert [int(r["env_steps"]) for r in rows] == [64, 128, 192, 256, 320, 384]  # global: 2 ranks × 4 worlds
    assert rows[-1]["updates"] == 4  # per rank: 1 per 32 of its own 192 transitions after its 64 seed steps
    latest = resolve_checkpoint(one_host)
    part = latest.parent / "ranks" / latest.name / "rank1"
    assert {p.name for p in part.iterdir()} >= {"agent.json", "trainer.json", "replay.json"}
    assert set(load_part(part, "agent", "cpu")) == {"generator", "z_buffer", "rollout"}  # rank 1's own state only
    assert load_part(latest, "trainer", "cpu")["world_size"] == 2


def _worker_pid(launcher: int, rank: int) -> int | None:
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1]) == launcher \
                    and f"RANK={rank}".encode() in (proc / "environ").read_bytes().split(b"\0"):
                return int(proc.name)
        except (OSError, IndexError, ValueError):
            continue
    return None


def test_killing_one_rank_ends_the_job_and_the_checkpoint_resumes_exactly(one_host: Path, tmp_path: Path):
    proc = subprocess.Popen([sys.executable, "-m", "ufo_core", *TRAIN, "--nproc", "2", "--out", "run"],
                            cwd=tmp_path, env=_env(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    try:
        latest = tmp_path / "run" / "checkpoints" / "latest"
        deadline = time.monotonic() + TIMEOUT
        while not latest.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        victim = _worker_pid(proc.pid, 1)
        assert victim is not None, "rank 1 not found"
        os.kill(victim, signal.SIGKILL)
        killed_at = time.monotonic()
        out, _ = proc.communicate(timeout=90)
        assert time.monotonic() - killed_at < 60, "the job outlived its dead rank"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode != 0
    assert "rank 1 of 2 failed (signal SIGKILL" in " ".join(out.split()), out[-3000:]
    assert latest.read_text().strip() == "step_000000000128", "the kill should land between checkpoints"
    checkpoint = resolve_checkpoint(tmp_path / "run")
    assert load_part(checkpoint, "agent", "cpu")["nets"]
    resumed = _ufo("train", "--resume", "run", "--nproc", "2", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stdout[-3000:]
    assert "resumed at env step 128" in resumed.stdout
    assert comparable(read_metrics(tmp_path / "run" / "metrics.csv")) == \
        comparable(read_metrics(one_host / "metrics.csv"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_hosts_at_a_c10d_rendezvous_match_one_host(one_host: Path, tmp_path: Path):
    port = _free_port()
    launchers = []
    for is_host in (1, 0):
        cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "2", "--nproc-per-node", "1",
               "--rdzv-backend", "c10d", "--rdzv-endpoint", f"127.0.0.1:{port}", "--rdzv-id", "ufo-test",
               "--rdzv-conf", f"is_host={is_host}", "--local-addr", "127.0.0.1", "--max-restarts", "0",
               "-m", "ufo_core", *TRAIN, "--out", "run"]
        launchers.append(subprocess.Popen(cmd, cwd=tmp_path, env=_env(tmp_path), stdout=subprocess.PIPE,
                                          stderr=subprocess.STDOUT, text=True, start_new_session=True))
    outputs = []
    try:
        for proc in launchers:
            outputs.append(proc.communicate(timeout=TIMEOUT)[0])
    finally:
        for proc in launchers:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.communicate()
    assert [p.returncode for p in launchers] == [0, 0], "\n".join(o[-2000:] for o in outputs)
    assert comparable(read_metrics(tmp_path / "run" / "metrics.csv")) == \
        comparable(read_metrics(one_host / "metrics.csv"))


WORKERS = {"gradients": _gradient_worker, "overlap": _overlap_worker, "hang": _hang_worker}

if __name__ == "__main__":  # a rank of a test, started by torchrun: WORKER OUT_DIR
    WORKERS[sys.argv[1]](Path(sys.argv[2]))
