"""Data-parallel training with 2 gloo ranks on the CPU, launched by torchrun as a user would: gradient
averaging against a one-process reference, a 2-rank FB run that resumes exactly after one rank is killed,
and two "hosts" (two torchrun launchers meeting at a c10d rendezvous on 127.0.0.1) matching one host.

Every child process is bounded: a test that hangs kills its process group and fails."""

from __future__ import annotations

import copy
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from torch import nn

from ufo_core.nn import Optimizers
from ufo_core.nn.normalizers import ObsNormalizer
from ufo_core.train.checkpoint import load_part, resolve_checkpoint
from ufo_core.train.distributed import Distributed, Replicas, fingerprint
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
    ctx = Distributed.from_env("cpu", timeout_s=60)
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


def test_two_ranks_average_gradients_of_their_own_batches_bitwise_alike(tmp_path: Path):
    result = _run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
                   "--max-restarts", "0", __file__, str(tmp_path)], cwd=tmp_path, timeout=120)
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


if __name__ == "__main__":  # a rank of the gradient test, started by torchrun
    _gradient_worker(Path(sys.argv[1]))
