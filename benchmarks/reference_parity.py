"""Benchmark (not a CI test): numerical parity of our FB-CPR-aux and TeCH updates with the reference's.

The reference implementation (Roboparty/UFO, CC BY-NC) is imported at run time from the path given by
--reference; none of its code is in this repository. For each algorithm the script builds the reference
agent (`humanoidverse.agents.fb_cpr_aux` / `tldr_dist_aux`, from its preset with the networks shrunk) and
ours (`ufo_fb` / `ufo_tech`, same sizes), copies the reference's initial weights into ours through an
explicit parameter-name map (every parameter and buffer of each side covered exactly once), then feeds both
the same batches and the same random draws, and compares:

* every loss term / metric of the first update,
* the gradient each optimizer stepped on in the first update (captured at `optimizer.step`),
* every parameter and buffer (online, targets, normalizer statistics) after N updates (default 50),
  relative to its size and relative to how far it moved from the initial weights.

Each comparison runs in float32 and again in float64 from the same weights, data and draws (explicit float32
casts on either side are lifted to float64 there). In float64 any implementation difference stands far above
roundoff; each side's float32 run against its own float64 run gives its float32 rounding, the yardstick for
the float32 differences. Variant `te_pretrain` compares TeCH's TE-only phase.

Random draws. Both sides draw from torch during an update (reference: GP interpolation α, the z mixture's
random sphere points, its multinomial labels and permutations, the relabel mask, and the policy noise of
`TruncatedNormal.sample` via `nn_models._standard_normal`; ours: the same through `torch.rand/randn/randperm`
with the agent's generator). During each update the script replaces those torch functions (and the
reference's `_standard_normal`) with an oracle that hands out pre-drawn values in the order each side draws
them, checking kind and shape of every call, so both sides see identical values:

* GP α, random z, relabel uniforms: identical values (the reference relabels where u ≤ ratio, ours where
  u < ratio: identical except on a set of measure zero);
* z-mixture labels: ours draws u ~ U(0, 1) (goal if u < p_goal, expert if u < p_goal + p_expert); the
  reference's multinomial is fed the labels that u implies;
* goal / expert permutations: FB draws random permutations on both sides (fed the same); the reference TeCH
  rolls by one instead (s'_{i−1}, z_E of row i−1), so ours is fed the roll permutation;
* policy noise: the reference draws separate noise for the CPR critic's and the aux critic's TD-target
  actions, ours one shared next action for both; the reference's aux-critic draw is fed the critic's noise.

Fixes of the reference's bugs (dossier section 10) that change an update, and how the comparison handles them:

* TeCH item 1 (aux-critic target never soft-updated) and item 11 (expert observations folded into the
  normalizer statistics): our code has no switch for either, so the `aligned` variant patches the reference at
  run time to our behaviour (it soft-updates the aux target after `update`; its normalizer ignores the two
  training-mode calls on the expert batch); the variants `ref_item1` / `ref_item11` leave one of them as the
  reference has it, to quantify it.
* TeCH item 4 (actor-loss discriminator term with zero gradient): ours drops the term; its actor loss is
  compared with the reference's minus that term (`actor_loss`), and raw (`actor_loss_raw`).

  python benchmarks/reference_parity.py --reference /tmp/ufo-ref --ref-site /tmp/refsite --algo both \
      --out parity.json --markdown parity.md

`--ref-site` is a folder with the reference's extra Python dependencies (tensordict, pyvers), e.g. made by
`pip install --no-deps --target /tmp/refsite tensordict pyvers`; it is prepended to sys.path.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import platform
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

OBS_DIMS = {"state": 64, "privileged_state": 463, "last_action": 29, "history_actor": 372}  # the G1 layout
ACTION_DIM = 29
#: our aux term name -> the reference's
AUX_NAMES = {"torques": "penalty_torques", "action_rate": "penalty_action_rate", "limits_dof_pos": "limits_dof_pos",
             "limits_torque": "limits_torque", "undesired_contact": "penalty_undesired_contact",
             "feet_ori": "penalty_feet_ori", "ankle_roll": "penalty_ankle_roll", "slippage": "penalty_slippage"}
TINY = 1e-30


# ---------------------------------------------------------------------------------------------- sizes, configs
class Sizes:
    def __init__(self, a: argparse.Namespace):
        self.hidden, self.depth, self.actor_embed = a.hidden, a.depth, a.actor_embed_depth
        self.z, self.batch = a.z_dim, a.batch
        self.enc_hidden, self.enc_layers = a.encoder_hidden, a.encoder_layers
        self.disc_hidden, self.disc_layers = a.disc_hidden, a.disc_layers


def _set(d: dict, path: str, value: Any) -> None:
    *head, last = path.split(".")
    for k in head:
        d = d[k]
    if last not in d:
        raise KeyError(path)
    d[last] = value


def shrink_reference(cfg, s: Sizes):
    """The reference preset with small networks (its configs are frozen pydantic models: dump, edit, validate)."""
    d = cfg.model_dump()
    a = "model.archi"
    _set(d, f"{a}.z_dim", s.z)
    ensembles = ["critic", "aux_critic"] + (["f"] if "f" in d["model"]["archi"] else [])
    for net in ensembles:
        _set(d, f"{a}.{net}.hidden_dim", s.hidden)
        _set(d, f"{a}.{net}.hidden_layers", s.depth)  # also the embedding depth (the reference's quirk)
    _set(d, f"{a}.actor.hidden_dim", s.hidden)
    _set(d, f"{a}.actor.hidden_layers", s.depth)
    _set(d, f"{a}.actor.embedding_layers", s.actor_embed)
    enc = "b" if "b" in d["model"]["archi"] else "goal_encoder"
    _set(d, f"{a}.{enc}.hidden_dim", s.enc_hidden)
    _set(d, f"{a}.{enc}.hidden_layers", s.enc_layers)
    _set(d, f"{a}.discriminator.hidden_dim", s.disc_hidden)
    _set(d, f"{a}.discriminator.hidden_layers", s.disc_layers)
    _set(d, "train.batch_size", s.batch)
    return type(cfg).model_validate(d)


def our_overrides(s: Sizes, ensembles: list[str], encoder: str) -> dict:
    ens = {"hidden": s.hidden, "depth": s.depth, "embed_depth": s.depth, "ensemble": 2}
    return {**dict.fromkeys(ensembles, ens), "z_dim": s.z, "batch_size": s.batch,
            "actor": {"hidden": s.hidden, "depth": s.depth, "embed_depth": s.actor_embed},
            encoder: {"hidden": s.enc_hidden, "hidden_layers": s.enc_layers},
            "discriminator": {"hidden": s.disc_hidden, "hidden_layers": s.disc_layers}}


def check_hyperparameters(pairs: list[tuple[str, Any, Any]]) -> list[str]:
    """Name = (reference value, our value) for every hyperparameter an update reads; returns mismatches."""
    bad = []
    for name, ref, ours in pairs:
        same = math.isclose(ref, ours, rel_tol=1e-12) if isinstance(ref, float) or isinstance(ours, float) \
            else ref == ours
        if not same:
            bad.append(f"{name}: reference {ref!r} vs ours {ours!r}")
    return bad


# ---------------------------------------------------------------------------------------------- parameter map
ID: Callable[[Tensor], Tensor] = lambda t: t  # noqa: E731
LIN = lambda t: t.T.unsqueeze(0)  # noqa: E731  nn.Linear (out, in) -> DenseParallel(1) (1, in, out)
VEC = lambda t: t.reshape(1, 1, -1)  # noqa: E731  (d,) -> (1, 1, d)
SCALAR = lambda t: t.reshape(())  # noqa: E731  (1,) -> ()
Entry = tuple[str, str, Callable[[Tensor], Tensor]]  # (reference name, our name, reference -> our layout)


def _block(r: str, o: str, single: bool) -> list[Entry]:
    """Pre-norm dense block: reference `mlp.0` (LayerNorm), `mlp.1` (Linear/DenseParallel); ours `0`, `1`."""
    w, v = (LIN, VEC) if single else (ID, ID)
    return [(f"{r}.mlp.0.weight", f"{o}.0.weight", VEC if single else ID),
            (f"{r}.mlp.0.bias", f"{o}.0.bias", VEC if single else ID),
            (f"{r}.mlp.1.weight", f"{o}.1.weight", w), (f"{r}.mlp.1.bias", f"{o}.1.bias", v)]


def _residual(r: str, o: str, single: bool) -> list[Entry]:
    w, v = (LIN, VEC) if single else (ID, ID)
    return [(f"{r}.mlp.0.weight", f"{o}.norm.weight", VEC if single else ID),
            (f"{r}.mlp.0.bias", f"{o}.norm.bias", VEC if single else ID),
            (f"{r}.mlp.1.weight", f"{o}.dense.weight", w), (f"{r}.mlp.1.bias", f"{o}.dense.bias", v)]


def _embedding(r: str, o: str, depth: int, single: bool) -> list[Entry]:
    out = _block(f"{r}.0", f"{o}.0", single)
    for i in range(1, depth - 1):
        out += _residual(f"{r}.{i}", f"{o}.{i}", single)
    return out + _block(f"{r}.{depth - 1}", f"{o}.{depth - 1}", single)


def map_ensemble(r: str, o: str, depth: int) -> list[Entry]:
    """ResidualForwardMap (embeddings at depth `hidden_layers`, trunk `Fs`) <-> ResidualEnsemble (`trunk`)."""
    out = _embedding(f"{r}.embed_z", f"{o}.embed_z", depth, False)
    out += _embedding(f"{r}.embed_sa", f"{o}.embed_sa", depth, False)
    for i in range(depth):
        out += _residual(f"{r}.Fs.{i}", f"{o}.trunk.{i}", False)
    return out + _block(f"{r}.Fs.{depth}", f"{o}.trunk.{depth}", False)


def map_actor(r: str, o: str, depth: int, embed: int) -> list[Entry]:
    """ResidualActor of nn.Linear / nn.LayerNorm (`policy`) <-> ResidualActor of one-member DenseParallel."""
    out = _embedding(f"{r}.embed_z", f"{o}.embed_z", embed, True)
    out += _embedding(f"{r}.embed_s", f"{o}.embed_s", embed, True)
    for i in range(depth):
        out += _residual(f"{r}.policy.{i}", f"{o}.trunk.{i}", True)
    return out + _block(f"{r}.policy.{depth}", f"{o}.trunk.{depth}", True)


def map_mlp(r: str, o: str, layers: int) -> list[Entry]:
    """BackwardMap `net` / Discriminator `trunk` <-> LatentEncoder / Discriminator `net`: same indices
    (Linear, LayerNorm, Tanh, [Linear, ReLU]*(layers-1), Linear)."""
    out = [(f"{r}.0.weight", f"{o}.0.weight", ID), (f"{r}.0.bias", f"{o}.0.bias", ID),
           (f"{r}.1.weight", f"{o}.1.weight", ID), (f"{r}.1.bias", f"{o}.1.bias", ID)]
    for i in range(layers):
        idx = 3 + 2 * i
        out += [(f"{r}.{idx}.weight", f"{o}.{idx}.weight", ID), (f"{r}.{idx}.bias", f"{o}.{idx}.bias", ID)]
    return out


def map_buffers(aux: bool) -> list[Entry]:
    out = []
    for k in OBS_DIMS:
        for b in ("running_mean", "running_var", "num_batches_tracked"):
            out.append((f"_obs_normalizer._normalizers.{k}._normalizer.{b}", f"normalizer.norms.{k}.{b}", ID))
    if aux:
        out += [("_aux_reward_normalizer.mean", "aux_critic.scaler.mean", SCALAR),
                ("_aux_reward_normalizer.mean_square", "aux_critic.scaler.mean_sq", SCALAR),
                ("_aux_reward_normalizer.counter", "aux_critic.scaler.count", SCALAR)]
    return out


def actor_critics_map(s: Sizes) -> list[Entry]:
    """The networks both agents have: actor, discriminator, and the CPR and aux critics with their targets."""
    m = map_actor("_actor", "actor", s.depth, s.actor_embed)
    m += map_mlp("_discriminator.trunk", "discriminator.net", s.disc_layers)
    for r, o in (("_critic", "critic.online"), ("_target_critic", "critic.target"),
                 ("_aux_critic", "aux_critic.online"), ("_target_aux_critic", "aux_critic.target")):
        m += map_ensemble(r, o, s.depth)
    return m


def fb_param_map(s: Sizes) -> list[Entry]:
    m = map_ensemble("_forward_map", "forward_map", s.depth)
    m += map_ensemble("_target_forward_map", "target_forward_map", s.depth)
    m += map_mlp("_backward_map.net", "backward_map.net", s.enc_layers)
    m += map_mlp("_target_backward_map.net", "target_backward_map.net", s.enc_layers)
    return m + actor_critics_map(s)


def tech_param_map(s: Sizes) -> list[Entry]:
    m = map_mlp("_goal_encoder.net", "goal_encoder.net", s.enc_layers)
    m += [("agent.dual_lam_log_param", "log_lambda", ID)]
    return m + actor_critics_map(s)


def network_of(our_name: str) -> str:
    """Group a parameter by network for the report ('critic.online', 'target_forward_map', ...)."""
    parts = our_name.split(".")
    if parts[-1] == "num_batches_tracked":
        return "normalizer.batch_counts"  # unused by a BatchNorm with a momentum; kept apart from the statistics
    return ".".join(parts[:2]) if parts[0] in ("critic", "aux_critic", "normalizer") else parts[0]


class Pairing:
    """The two sides' tensors, matched by the explicit map; asserts each side is covered exactly once."""

    def __init__(self, ref_agent, ours_nets: torch.nn.Module, params: list[Entry], buffers: list[Entry]):
        ref_model = ref_agent._model
        ref_t = {n: p for n, p in ref_model.named_parameters()}
        if hasattr(ref_agent, "dual_lam_log_param"):
            ref_t["agent.dual_lam_log_param"] = ref_agent.dual_lam_log_param
        our_t = dict(ours_nets.named_parameters())
        ref_b, our_b = dict(ref_model.named_buffers()), dict(ours_nets.named_buffers())
        for kind, entries, rt, ot in (("parameter", params, ref_t, our_t), ("buffer", buffers, ref_b, our_b)):
            rn, on = [e[0] for e in entries], [e[1] for e in entries]
            for side, names, have in (("reference", rn, rt), ("ours", on, ot)):
                dup = sorted({n for n in names if names.count(n) > 1})
                missing, extra = sorted(set(have) - set(names)), sorted(set(names) - set(have))
                if dup or missing or extra:
                    raise AssertionError(f"{kind} map, {side}: duplicated {dup}, not mapped {missing}, "
                                         f"unknown {extra}")
        self.params = [(r, o, f, ref_t[r], our_t[o]) for r, o, f in params]
        self.buffers = [(r, o, f, ref_b[r], our_b[o]) for r, o, f in buffers]
        for r, o, f, rp, op in self.params + self.buffers:
            if tuple(f(rp).shape) != tuple(op.shape):
                raise AssertionError(f"shape {r} {tuple(rp.shape)} -> {tuple(f(rp).shape)} vs {o} {tuple(op.shape)}")
        self.ref_name = {id(rp): r for r, o, f, rp, op in self.params}
        self.our_name = {id(op): o for r, o, f, rp, op in self.params}
        self.to_ours = {r: (o, f) for r, o, f, rp, op in self.params}

    @torch.no_grad()
    def copy_reference_into_ours(self) -> None:
        for _, _, f, rp, op in self.params + self.buffers:
            op.copy_(f(rp).to(op.dtype))

    def reference_state(self) -> dict[str, Tensor]:
        return {r: rp.detach().clone() for r, o, f, rp, op in self.params + self.buffers}

    @torch.no_grad()
    def load_reference_state(self, state: dict[str, Tensor]) -> None:
        for r, _, _, rp, _ in self.params + self.buffers:
            rp.copy_(state[r].to(rp.dtype))

    def snapshot(self) -> dict[str, tuple[Tensor, Tensor]]:
        """our name -> (reference tensor in our layout, our tensor), both float64 copies."""
        return {o: (f(rp.detach()).double().clone(), op.detach().double().clone())
                for r, o, f, rp, op in self.params + self.buffers}


# ---------------------------------------------------------------------------------------------- random oracle
class Oracle:
    """Hands out pre-drawn values for the torch random calls of one update, in order, checking each call."""

    def __init__(self, side: str, draws: list[tuple[str, Tensor]]):
        self.side, self.queue, self.log = side, list(draws), []

    def draw(self, kind: str, shape: tuple[int, ...]) -> Tensor:
        if not self.queue:
            raise AssertionError(f"{self.side}: unexpected random call {kind}{shape} (all planned draws used)")
        want, value = self.queue.pop(0)
        if want != kind or tuple(value.shape) != tuple(shape):
            raise AssertionError(f"{self.side}: random call {kind}{shape} where {want}{tuple(value.shape)} was "
                                 f"planned (calls so far: {self.log})")
        self.log.append(f"{kind}{tuple(shape)}")
        return value.clone()

    def done(self) -> None:
        if self.queue:
            raise AssertionError(f"{self.side}: planned draws not used: {[(k, tuple(v.shape)) for k, v in self.queue]}")


def _shape(args: tuple, kwargs: dict) -> tuple[int, ...]:
    if "size" in kwargs:
        args = (kwargs["size"],)
    if len(args) == 1 and isinstance(args[0], tuple | list | torch.Size):
        return tuple(int(a) for a in args[0])
    return tuple(int(a) for a in args)


@contextlib.contextmanager
def feeding(oracle: Oracle, ref_nn_models=None, float64: bool = False) -> Iterator[None]:
    saved = {n: getattr(torch, n) for n in ("rand", "randn", "randperm", "multinomial")}
    torch.rand = lambda *a, **k: oracle.draw("rand", _shape(a, k))
    torch.randn = lambda *a, **k: oracle.draw("randn", _shape(a, k))
    torch.randperm = lambda n, **k: oracle.draw("randperm", (int(n),))
    torch.multinomial = lambda prob, num_samples, replacement=False, **k: oracle.draw("multinomial", (num_samples,))
    saved_normal = None
    if ref_nn_models is not None:
        saved_normal = ref_nn_models._standard_normal
        ref_nn_models._standard_normal = lambda shape, dtype, device: oracle.draw("normal", tuple(shape))
    saved_float, saved_zeros = torch.Tensor.float, torch.zeros
    if float64:  # explicit float32 casts and buffers would cap float64 runs: the reference's TE loss (.float()),
        # its aux-reward accumulator (torch.zeros(..., dtype=float32)), our discount (terminated.float())
        torch.Tensor.float = lambda self, *a, **k: self.to(torch.float64)
        torch.zeros = lambda *a, dtype=None, **k: saved_zeros(
            *a, dtype=torch.float64 if dtype == torch.float32 else dtype, **k)
    try:
        yield
    finally:
        for n, f in saved.items():
            setattr(torch, n, f)
        if ref_nn_models is not None:
            ref_nn_models._standard_normal = saved_normal
        torch.Tensor.float, torch.zeros = saved_float, saved_zeros
    oracle.done()


# ---------------------------------------------------------------------------------------------- data
class Data:
    """Synthetic batches in the G1 observation layout, with offsets and scales so normalization matters."""

    def __init__(self, seed: int, batch: int, z_dim: int, dtype: torch.dtype):
        self.g = torch.Generator().manual_seed(seed)
        self.batch, self.z_dim, self.dtype = batch, z_dim, dtype
        self.mu = {k: 2 * self._n(d) for k, d in OBS_DIMS.items()}
        self.sigma = {k: 0.5 + 1.5 * self._u(d) for k, d in OBS_DIMS.items()}

    def _n(self, *shape) -> Tensor:
        return torch.randn(*shape, generator=self.g, dtype=torch.float32).to(self.dtype)

    def _u(self, *shape) -> Tensor:
        return torch.rand(*shape, generator=self.g, dtype=torch.float32).to(self.dtype)

    def _obs(self, shift: float, expert: bool) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        b = self.batch
        obs = {k: self.mu[k] + shift + self.sigma[k] * self._n(b, d) for k, d in OBS_DIMS.items()}
        nxt = {k: v + 0.1 * self.sigma[k] * self._n(b, v.shape[1]) for k, v in obs.items()}
        if expert:  # motion frames carry no action: the reference's expert batches have last_action = 0
            obs["last_action"] = torch.zeros_like(obs["last_action"])
            nxt["last_action"] = torch.zeros_like(nxt["last_action"])
        return obs, nxt

    def _sphere(self, n: int) -> Tensor:
        z = self._n(n, self.z_dim)
        return math.sqrt(self.z_dim) * z / z.norm(dim=-1, keepdim=True)

    def batch_pair(self) -> tuple[dict, dict, dict]:
        """(reference train batch, reference expert batch, our inputs), the same tensors."""
        b = self.batch
        obs, nxt = self._obs(0.0, False)
        eobs, enxt = self._obs(0.3, True)
        action = (1.9 * self._u(b, ACTION_DIM) - 0.95)
        terminated = self._u(b) < 0.1
        z = self._sphere(b)
        aux = {k: 0.1 * self._n(b).abs() for k in AUX_NAMES}
        ref_train = {"observation": obs, "action": action, "z": z,
                     "next": {"observation": nxt, "terminated": terminated[:, None]},
                     "aux_rewards": {AUX_NAMES[k]: v[:, None] for k, v in aux.items()}}
        ref_expert = {"observation": eobs, "next": {"observation": enxt}}
        ours = {**{f"obs/{k}": v for k, v in obs.items()}, **{f"next/obs/{k}": v for k, v in nxt.items()},
                "action": action, "z": z, "terminated": terminated, **{f"aux/{k}": v for k, v in aux.items()},
                **{f"expert/obs/{k}": v for k, v in eobs.items()}, **{f"expert/next/{k}": v for k, v in enxt.items()}}
        return ref_train, ref_expert, ours

    def draws(self, goal_ratio: float, expert_ratio: float, roll: bool) -> dict[str, Tensor]:
        b = self.batch
        u = self._u(b)
        labels = torch.where(u < goal_ratio, 0, torch.where(u < goal_ratio + expert_ratio, 1, 2)).long()
        if roll:
            perm_goal = perm_expert = (torch.arange(b) - 1) % b  # x[perm] == roll(x, 1)
        else:
            perm_goal, perm_expert = torch.randperm(b, generator=self.g), torch.randperm(b, generator=self.g)
        return {"alpha": self._u(b, 1), "mix_u": u, "labels": labels, "rand_z": self._n(b, self.z_dim),
                "perm_goal": perm_goal, "perm_expert": perm_expert, "relabel_u": self._u(b),
                "noise_fb": self._n(b, ACTION_DIM), "noise_critic": self._n(b, ACTION_DIM),
                "noise_actor": self._n(b, ACTION_DIM)}


class _Sampler:
    def __init__(self):
        self.batch = None

    def sample(self, n: int, seq_length: int | None = None):
        return self.batch

    def __len__(self) -> int:
        return 1


# ---------------------------------------------------------------------------------------------- comparisons
def rel(a: Tensor | float, b: Tensor | float) -> float:
    """‖a − b‖∞ / max(‖a‖∞, ‖b‖∞)."""
    a, b = torch.as_tensor(a, dtype=torch.float64), torch.as_tensor(b, dtype=torch.float64)
    d = (a - b).abs().max().item() if a.numel() else 0.0
    return d / max(a.abs().max().item(), b.abs().max().item(), TINY) if d else 0.0


def capture_steps(optimizers: dict[str, torch.optim.Optimizer], names: dict[int, str], store: dict) -> None:
    """Wrap each optimizer's step to record the gradient of each of its parameters (keyed by `names`)."""
    for group_name, opt in optimizers.items():
        original = opt.step

        def step(*a, _orig=original, _opt=opt, _g=group_name, **k):
            if store.get("enabled"):
                for group in _opt.param_groups:
                    for p in group["params"]:
                        store.setdefault(_g, {})[names[id(p)]] = None if p.grad is None else p.grad.detach().clone()
            return _orig(*a, **k)

        opt.step = step


# ---------------------------------------------------------------------------------------------- the two algorithms
def _ctx(seed: int):
    from ufo_core.env.aux_terms import AUX_NAMES as ENV_AUX
    from ufo_core.protocols import AgentContext
    return AgentContext(obs_dims=dict(OBS_DIMS), action_dim=ACTION_DIM, aux_names=ENV_AUX,
                        device=torch.device("cpu"), seed=seed, expert=object())  # expert: not sampled here


def _space():
    import gymnasium
    import numpy as np
    return gymnasium.spaces.Dict({k: gymnasium.spaces.Box(-np.inf, np.inf, (d,), dtype=np.float32)
                                  for k, d in OBS_DIMS.items()})


def build_fb(s: Sizes, seed: int):
    from humanoidverse.agents.presets.fb import build_fb_agent
    from ufo_fb.agent import FBAgent
    from ufo_fb.config import FBConfig

    torch.manual_seed(seed)
    rcfg = shrink_reference(build_fb_agent(device="cpu", compile=False), s)
    ref = rcfg.build(_space(), ACTION_DIM)
    cfg = FBConfig(**our_overrides(s, ["forward", "critic", "aux_critic"], "backward"))
    ours = FBAgent(cfg, _ctx(seed))
    t, m = rcfg.train, rcfg.model
    bad = check_hyperparameters([
        ("lr_f", t.lr_f, cfg.lr_f), ("lr_b", t.lr_b, cfg.lr_b), ("lr_actor", t.lr_actor, cfg.lr_actor),
        ("lr_critic", t.lr_critic, cfg.lr_critic), ("lr_aux_critic", t.lr_aux_critic, cfg.lr_aux_critic),
        ("lr_discriminator", t.lr_discriminator, cfg.lr_discriminator), ("fb_target_tau", t.fb_target_tau,
                                                                           cfg.fb_target_tau),
        ("critic_target_tau", t.critic_target_tau, cfg.critic_target_tau), ("ortho_coef", t.ortho_coef,
                                                                             cfg.ortho_coef),
        ("discount", t.discount, cfg.discount), ("fb_pessimism", t.fb_pessimism_penalty, cfg.fb_pessimism),
        ("actor_pessimism", t.actor_pessimism_penalty, cfg.actor_pessimism),
        ("critic_pessimism", t.critic_pessimism_penalty, cfg.critic_pessimism),
        ("aux_critic_pessimism", t.aux_critic_pessimism_penalty, cfg.aux_critic_pessimism),
        ("stddev_clip", t.stddev_clip, cfg.stddev_clip), ("actor_std", m.actor_std, cfg.actor_std),
        ("seq_length", m.seq_length, cfg.seq_length), ("train_goal_ratio", t.train_goal_ratio, cfg.train_goal_ratio),
        ("expert_asm_ratio", t.expert_asm_ratio, cfg.expert_asm_ratio), ("relabel_ratio", t.relabel_ratio,
                                                                          cfg.relabel_ratio),
        ("reg_coeff", t.reg_coeff, cfg.reg_coeff), ("reg_coeff_aux", t.reg_coeff_aux, cfg.reg_coeff_aux),
        ("scale_reg", t.scale_reg, cfg.scale_reg), ("grad_penalty", t.grad_penalty_discriminator, cfg.grad_penalty),
        ("q_loss_coef (ours: none)", t.q_loss_coef, 0.0), ("weight_decay (ours: none)", t.weight_decay, 0.0),
        ("weight_decay_discriminator (ours: none)", t.weight_decay_discriminator, 0.0),
        ("clip_grad_norm", t.clip_grad_norm, cfg.clip_grad_norm),
        ("normalizer momentum", m.obs_normalizer.normalizers["state"].momentum, cfg.normalizer_momentum),
        ("aux reward scaling", {k: rcfg.aux_rewards_scaling[v] for k, v in AUX_NAMES.items()},
         dict(cfg.aux_reward_scaling)),
        ("aux reward EMA tau", ref._model._aux_reward_normalizer.tau, cfg.aux_reward_tau),
        ("aux reward normalizer: scale only", (m.norm_aux_reward.translate, m.norm_aux_reward.scale), (False, True)),
    ])
    maps = (fb_param_map(s), map_buffers(True))
    ref_opts = {k: getattr(ref, k) for k in ("forward_optimizer", "backward_optimizer", "actor_optimizer",
                                              "critic_optimizer", "discriminator_optimizer",
                                              "aux_critic_optimizer")}
    group_map = {"forward_optimizer": "forward", "backward_optimizer": "backward", "actor_optimizer": "actor",
                 "critic_optimizer": "critic", "discriminator_optimizer": "discriminator",
                 "aux_critic_optimizer": "aux_critic"}
    return ref, ours, cfg, maps, ref_opts, group_map, bad


def build_tech(s: Sizes, seed: int):
    from humanoidverse.agents.presets.tldr import build_tldr_agent
    from ufo_tech.agent import TeCHAgent
    from ufo_tech.config import TeCHConfig

    torch.manual_seed(seed)
    rcfg = shrink_reference(build_tldr_agent(device="cpu", compile=False), s)
    ref = rcfg.build(_space(), ACTION_DIM)
    cfg = TeCHConfig(**our_overrides(s, ["critic", "aux_critic"], "goal_encoder"))
    ours = TeCHAgent(cfg, _ctx(seed))
    ours.rl_started = True  # the RL phase (the reference: step ≥ tldr_pretrain_env_steps)
    t, m = rcfg.train, rcfg.model
    bad = check_hyperparameters([
        ("lr_goal_encoder", t.lr_goal_encoder, cfg.lr_goal_encoder), ("lr_actor", t.lr_actor, cfg.lr_actor),
        ("lr_critic", t.lr_critic, cfg.lr_critic), ("lr_aux_critic", t.lr_aux_critic, cfg.lr_aux_critic),
        ("lr_discriminator", t.lr_discriminator, cfg.lr_discriminator), ("lr_dual", t.lr_dual_lam, cfg.lr_dual),
        ("critic_target_tau", t.critic_target_tau, cfg.critic_target_tau), ("discount", t.discount, cfg.discount),
        ("actor_pessimism", t.actor_pessimism_penalty, cfg.actor_pessimism),
        ("critic_pessimism", t.critic_pessimism_penalty, cfg.critic_pessimism),
        ("aux_critic_pessimism", t.aux_critic_pessimism_penalty, cfg.aux_critic_pessimism),
        ("stddev_clip", t.stddev_clip, cfg.stddev_clip), ("actor_std", m.actor_std, cfg.actor_std),
        ("seq_length", m.seq_length, cfg.seq_length), ("train_goal_ratio", t.train_goal_ratio, cfg.train_goal_ratio),
        ("expert_asm_ratio", t.expert_asm_ratio, cfg.expert_asm_ratio),
        ("relabel_ratio", t.relabel_ratio, cfg.relabel_ratio), ("reg_coeff_aux", t.reg_coeff_aux, cfg.reg_coeff_aux),
        ("disc_reward_coef", t.disc_reward_coef, cfg.disc_reward_coef), ("scale_reg", t.scale_reg, cfg.scale_reg),
        ("grad_penalty", t.grad_penalty_discriminator, cfg.grad_penalty), ("dual_reg", t.dual_reg, cfg.dual_reg),
        ("dual_lam_init", t.dual_lam_init, cfg.dual_lam_init), ("dual_slack", t.dual_slack, cfg.dual_slack),
        ("te_scale", t.tldr_softplus_scale, cfg.te_scale), ("te_beta", t.tldr_softplus_beta, cfg.te_beta),
        ("te_during_rl", t.tldr_te_during_rl, cfg.te_during_rl),
        ("freeze_goal_encoder (ours: none)", t.freeze_goal_encoder_after_pretrain, False),
        ("goal_encoder_lr_schedule (ours: none)", t.goal_encoder_lr_schedule, "none"),
        ("progress reward scale", t.tldr_reward_scale, cfg.progress_reward_scale),
        ("latent geometry / pseudo-goals", ("hypersphere", True), (m.archi.z_geometry, m.archi.norm_z)),
        ("ours: sphere, in-batch goals", (cfg.latent_geometry, cfg.pseudo_goals), ("sphere", "in_batch")),
        ("weight_decay (ours: none)", t.weight_decay, 0.0), ("clip_grad_norm", t.clip_grad_norm, cfg.clip_grad_norm),
        ("normalizer momentum", m.obs_normalizer.normalizers["state"].momentum, cfg.normalizer_momentum),
        ("aux reward scaling", {k: rcfg.aux_rewards_scaling[v] for k, v in AUX_NAMES.items()},
         dict(cfg.aux_reward_scaling)),
        ("aux reward EMA tau", ref._model._aux_reward_normalizer.tau, cfg.aux_reward_tau),
    ])
    maps = (tech_param_map(s), map_buffers(True))
    ref_opts = {k: getattr(ref, k) for k in ("goal_encoder_optimizer", "dual_lam_optimizer", "actor_optimizer",
                                              "critic_optimizer", "discriminator_optimizer",
                                              "aux_critic_optimizer")}
    group_map = {"goal_encoder_optimizer": "goal_encoder", "dual_lam_optimizer": "dual",
                 "actor_optimizer": "actor", "critic_optimizer": "critic",
                 "discriminator_optimizer": "discriminator", "aux_critic_optimizer": "aux_critic"}
    return ref, ours, cfg, maps, ref_opts, group_map, bad


def fb_plans(d: dict[str, Tensor]) -> tuple[list, list]:
    ref = [("rand", d["alpha"]), ("randn", d["rand_z"]), ("multinomial", d["labels"]),
           ("randperm", d["perm_goal"]), ("randperm", d["perm_expert"]), ("rand", d["relabel_u"][:, None]),
           ("normal", d["noise_fb"]), ("normal", d["noise_critic"]), ("normal", d["noise_critic"]),
           ("normal", d["noise_actor"])]
    ours = [("rand", d["alpha"]), ("rand", d["mix_u"]), ("randn", d["rand_z"]), ("randperm", d["perm_goal"]),
            ("randperm", d["perm_expert"]), ("rand", d["relabel_u"]), ("randn", d["noise_fb"]),
            ("randn", d["noise_critic"]), ("randn", d["noise_actor"])]
    return ref, ours


def tech_plans(d: dict[str, Tensor]) -> tuple[list, list]:
    ref = [("randn", d["rand_z"]), ("multinomial", d["labels"]), ("rand", d["relabel_u"][:, None]),
           ("rand", d["alpha"]), ("normal", d["noise_critic"]), ("normal", d["noise_critic"]),
           ("normal", d["noise_actor"])]
    ours = [("rand", d["mix_u"]), ("randn", d["rand_z"]), ("randperm", d["perm_goal"]),
            ("randperm", d["perm_expert"]), ("rand", d["relabel_u"]), ("rand", d["alpha"]),
            ("randn", d["noise_critic"]), ("randn", d["noise_actor"])]
    return ref, ours


def fb_terms(r: dict, o: dict, cfg) -> list[tuple[str, Any, Any]]:
    c = cfg.ortho_coef
    return [("disc_loss", r["disc_loss"], o["disc_loss"]), ("disc_gp", r["disc_wgan_gp_loss"], o["disc_gp"]),
            ("fb_offdiag", r["fb_offdiag"], o["fb_offdiag"]), ("fb_diag", r["fb_diag"], -o["fb_diag"]),
            ("fb_loss (measure)", r["fb_offdiag"] + r["fb_diag"], o["fb_loss"]),
            ("ortho_loss", r["orth_loss"], o["ortho_loss"]),
            ("fb_loss + ortho_coef·ortho", r["fb_loss"], o["fb_loss"] + c * o["ortho_loss"]),
            ("B_norm", r["B_norm"], o["b_norm"]), ("disc_reward", r["mean_disc_reward"], o["disc_reward"]),
            ("critic_loss", r["critic_loss"], o["critic_loss"]), ("critic Q", r["Q1"], o["critic_q"]),
            ("aux_reward", r["mean_aux_reward"], o["aux_reward"]),
            ("aux_critic_loss", r["aux_critic_loss"], o["aux_critic_loss"]), ("aux Q", r["auxQ1"], o["aux_critic_q"]),
            ("actor_loss", r["actor_loss"], o["actor_loss"]), ("actor Q_fb", r["Q_fb"], o["q_fb"]),
            ("actor Q_disc", r["Q_discriminator"], o["q_disc"]), ("actor Q_aux", r["Q_aux"], o["q_aux"])]


def te_terms(r: dict, o: dict, cfg) -> list[tuple[str, Any, Any]]:
    return [("te_loss", r["tldr_te_loss"], o["te_loss"]), ("te_distance", r["tldr_dist_mean"], o["te_distance"]),
            ("te_slack", r["tldr_cst_penalty_mean"], o["te_slack"]),
            ("dual_lambda", r["tldr_dual_lam"], o["dual_lambda"])]


def tech_terms(r: dict, o: dict, cfg) -> list[tuple[str, Any, Any]]:
    disc_term = r["weight/disc_actor"] * r["disc_reward_actor"]
    return [("te_loss", r["tldr_te_loss"], o["te_loss"]), ("te_distance", r["tldr_dist_mean"], o["te_distance"]),
            ("te_slack", r["tldr_cst_penalty_mean"], o["te_slack"]),
            ("dual_lambda", r["tldr_dual_lam"], o["dual_lambda"]),
            ("progress_reward", r["mean_total_reward"] - cfg.disc_reward_coef * r["mean_disc_reward"],
             o["progress_reward"]),
            ("disc_reward", r["mean_disc_reward"], o["disc_reward"]), ("reward", r["mean_total_reward"], o["reward"]),
            ("disc_loss", r["disc_loss"], o["disc_loss"]), ("disc_gp", r["disc_wgan_gp_loss"], o["disc_gp"]),
            ("disc_expert_logit", r["disc_expert_logit"], o["disc_expert_logit"]),
            ("disc_train_logit", r["disc_train_logit"], o["disc_train_logit"]),
            ("critic_loss", r["critic_loss"], o["critic_loss"]), ("critic Q", r["Q1"], o["critic_q"]),
            ("aux_reward", r["mean_aux_reward"], o["aux_reward"]),
            ("aux_critic_loss", r["aux_critic_loss"], o["aux_critic_loss"]), ("aux Q", r["auxQ1"], o["aux_critic_q"]),
            ("actor_loss (ref. minus its zero-gradient disc term)", r["actor_loss"] + disc_term, o["actor_loss"]),
            ("actor_loss_raw (ref. with the disc term, item 4)", r["actor_loss"], o["actor_loss"]),
            ("actor Q", r["Q_actor"], o["q"]), ("actor Q_aux", r["Q_aux"], o["q_aux"])]


def run(algo: str, variant: str, s: Sizes, a: argparse.Namespace, dtype: torch.dtype,
        ref_init: dict[str, Tensor] | None = None) -> dict:
    """One comparison: both agents from the same weights (the reference's initialisation, or `ref_init`), the
    same batches and draws for `a.updates` updates. Returns raw results (tensors) for `report`."""
    import humanoidverse.agents.nn_models as ref_nn
    from humanoidverse.agents.nn_models import _soft_update_params

    torch.set_default_dtype(dtype)
    f64 = dtype == torch.float64
    try:
        build = build_fb if algo == "fb" else build_tech
        ref, ours, cfg, maps, ref_opts, group_map, bad = build(s, a.seed)
        if bad:
            raise AssertionError("hyperparameters differ: " + "; ".join(bad))
        if f64:  # built under the float64 default; these two are float32 explicitly in the reference
            ref._model._aux_reward_normalizer.double()
            if algo == "tech":
                ref.dual_lam_log_param.data = ref.dual_lam_log_param.data.double()
        assert all(p.dtype == dtype for p in ours.nets.parameters()), "our networks are not in the run dtype"
        pair = Pairing(ref, ours.nets, *maps)  # after any dtype change (that replaces buffer tensors)
        if ref_init is not None:
            pair.load_reference_state(ref_init)
        pair.copy_reference_into_ours()
        initial = pair.snapshot()
        ref_state = pair.reference_state() if ref_init is None else None
        mismatch = max(rel(o, r) for r, o in initial.values())
        assert mismatch == 0.0, f"weights differ after the copy ({mismatch})"

        ref_store: dict = {"enabled": True}
        our_store: dict = {"enabled": True}
        capture_steps(ref_opts, pair.ref_name, ref_store)
        capture_steps(ours.optimizers.optimizers, pair.our_name, our_store)

        # our fixes that the reference lacks, patched into the reference at run time (TeCH; dossier section 10)
        expert_ids: set[int] = set()
        pretrain = variant == "te_pretrain"
        if pretrain:  # the TE-only phase: the reference's env step below tldr_pretrain_env_steps
            ours.rl_started = False
        if algo == "tech" and variant in ("aligned", "ref_item1"):  # item 11: no expert obs in the statistics
            norm = ref._model._obs_normalizer
            original_forward = norm.forward

            def forward(x, _orig=original_forward, _norm=norm):
                if _norm.training and isinstance(x, dict) and id(x.get("state")) in expert_ids:
                    return None  # a statistics update on an expert batch (the reference discards the output)
                return _orig(x)

            norm.forward = forward
        if algo == "tech" and variant in ("aligned", "ref_item11"):  # item 1: soft-update the aux-critic target
            original_update = ref.update

            def update(replay, step, _orig=original_update, _ref=ref):
                metrics = _orig(replay, step)
                with torch.no_grad():
                    _soft_update_params(_ref._aux_critic_map_paramlist, _ref._aux_target_critic_map_paramlist,
                                        _ref.cfg.train.critic_target_tau)
                return metrics

            ref.update = update

        data = Data(a.seed + 1, s.batch, s.z, dtype)
        replay = {"train": _Sampler(), "expert_slicer": _Sampler()}
        plans = fb_plans if algo == "fb" else (lambda d: ([], [])) if pretrain else tech_plans
        terms_of = fb_terms if algo == "fb" else te_terms if pretrain else tech_terms
        terms_all = []
        for i in range(a.updates):
            ref_train, ref_expert, inputs = data.batch_pair()
            replay["train"].batch, replay["expert_slicer"].batch = ref_train, ref_expert
            expert_ids.clear()
            expert_ids.update({id(ref_expert["observation"]["state"]), id(ref_expert["next"]["observation"]["state"])})
            draws = data.draws(cfg.train_goal_ratio, cfg.expert_asm_ratio, roll=algo == "tech")
            ref_plan, our_plan = plans(draws)
            with feeding(Oracle("reference", ref_plan), ref_nn, f64):
                rm = ref.update(replay, 0 if pretrain else 10**9)
            with feeding(Oracle("ours", our_plan), None, f64):
                om = ours._learn(inputs)
            scalar = lambda x: float(torch.as_tensor(x).detach().double().mean())  # noqa: E731
            terms_all.append([(n, scalar(r), scalar(o)) for n, r, o in terms_of(rm, om, cfg)])
            if i == 0:
                ref_store["enabled"] = our_store["enabled"] = False
        grads = grads_in_our_layout(pair, ref_store, our_store, group_map)
        final = pair.snapshot()
    finally:
        torch.set_default_dtype(torch.float32)
    return {"algo": algo, "variant": variant, "dtype": str(dtype).replace("torch.", ""), "terms": terms_all,
            "grads": grads, "initial": initial, "final": final, "ref_init": ref_state}


def grads_in_our_layout(pair: Pairing, ref_store: dict, our_store: dict, group_map: dict[str, str]) -> dict:
    """{our optimizer group: {our param name: (reference gradient, our gradient)}} of update 1, float64."""
    out = {}
    for ref_group, our_group in group_map.items():
        rg, og = ref_store.get(ref_group, {}), our_store.get(our_group, {})
        if not rg and not og:
            continue  # not stepped by either side (the TE-only phase)
        if not rg or not og:
            raise AssertionError(f"gradients captured for only one of {ref_group} / {our_group}")
        if {pair.to_ours[r][0] for r in rg} != set(og):
            raise AssertionError(f"optimizer groups {ref_group} / {our_group} hold different parameters")
        group = {}
        for rname, g in rg.items():
            oname, f = pair.to_ours[rname]
            mine = og[oname]
            if (g is None) != (mine is None):
                raise AssertionError(f"gradient of {rname} / {oname}: one side has none")
            if g is not None:
                group[oname] = (f(g).double(), mine.double())
        out[our_group] = group
    return out


# ---------------------------------------------------------------------------------------------- report
def fmt(x: float | None) -> str:
    return "–" if x is None else "0" if x == 0 else f"{x:.1e}"


def run_rel(pairs: list[tuple[float, float]]) -> float:
    """max_t |a_t − b_t| / max_t max(|a_t|, |b_t|): differences over a run relative to the term's scale in that run
    (a per-update ratio blows up where a mean crosses zero)."""
    num = max(abs(a - b) for a, b in pairs)
    return num / max(max(abs(a), abs(b)) for a, b in pairs) if num else 0.0


def _max_named(pairs) -> tuple[float, str]:
    best, name = 0.0, ""
    for n, v in pairs:
        if v > best:
            best, name = v, n
    return best, name


def compare(r32: dict, r64: dict | None, updates: int) -> dict:
    """Relative differences ours vs reference in float32 and float64, and each side's own float32 rounding
    (its float32 run vs its float64 run from the same weights, data and draws)."""
    names = [n for n, _, _ in r32["terms"][0]]
    terms = []
    for j, n in enumerate(names):
        first = r32["terms"][0][j]
        row = {"term": n, "reference": first[1], "ours": first[2], "f32": rel(first[2], first[1]),
               "f32_all": run_rel([(u[j][2], u[j][1]) for u in r32["terms"]])}
        if r64:
            both = list(zip(r32["terms"], r64["terms"], strict=True))
            row |= {"f64": rel(r64["terms"][0][j][2], r64["terms"][0][j][1]),
                    "f64_all": run_rel([(u[j][2], u[j][1]) for u in r64["terms"]]),
                    "ref_f32_all": run_rel([(u32[j][1], u64[j][1]) for u32, u64 in both]),
                    "ours_f32_all": run_rel([(u32[j][2], u64[j][2]) for u32, u64 in both])}
        terms.append(row)
    grads = {}
    for g, tensors in r32["grads"].items():
        worst, where = _max_named((n, rel(o, r)) for n, (r, o) in tensors.items())
        row = {"tensors": len(tensors), "f32": worst, "worst": where}
        if r64:
            t64 = r64["grads"][g]
            row |= {"f64": _max_named((n, rel(o, r)) for n, (r, o) in t64.items())[0],
                    "ref_f32": _max_named((n, rel(tensors[n][0], t64[n][0])) for n in tensors)[0],
                    "ours_f32": _max_named((n, rel(tensors[n][1], t64[n][1])) for n in tensors)[0]}
        grads[g] = row
    params: dict[str, dict] = {}
    for n, (r, o) in r32["final"].items():
        net = params.setdefault(network_of(n), {"tensors": 0, "f32": 0.0, "worst": "", "change": 0.0,
                                                "f64": 0.0, "ref_f32": 0.0, "ours_f32": 0.0, "ref_f32_change": 0.0})
        net["tensors"] += 1
        v = rel(o, r)
        if v > net["f32"]:
            net["f32"], net["worst"] = v, n
        moved = (r - r32["initial"][n][0]).abs().max().item()
        if moved > 0:
            net["change"] = max(net["change"], (o - r).abs().max().item() / moved)
        if r64:
            r6, o6 = r64["final"][n]
            net["f64"] = max(net["f64"], rel(o6, r6))
            net["ref_f32"] = max(net["ref_f32"], rel(r, r6))
            net["ours_f32"] = max(net["ours_f32"], rel(o, o6))
            moved64 = (r6 - r64["initial"][n][0]).abs().max().item()
            if moved64 > 0:
                net["ref_f32_change"] = max(net["ref_f32_change"], (r - r6).abs().max().item() / moved64)
    return {"algo": r32["algo"], "variant": r32["variant"], "updates": updates, "float64": r64 is not None,
            "terms": terms, "grads": grads, "params": params}


def markdown(res: dict) -> str:
    n = res["updates"]
    out = [f"### {res['algo'].upper()}, variant `{res['variant']}`", "",
           f"Loss terms and metrics: values of update 1 (float32); relative differences ours vs reference at update 1 "
           f"and over all {n} updates (max_t |Δ_t| / max_t |value_t|), in float32 and float64; last columns: each "
           f"side's own float32 rounding (its float32 vs its float64 run, over all {n} updates).", "",
           "| term | reference | ours | f32 upd 1 | f32 max | f64 upd 1 | f64 max | ref f32 rounding | "
           "ours f32 rounding |",
           "|---|---|---|---|---|---|---|---|---|"]
    for t in res["terms"]:
        out.append(f"| {t['term']} | {t['reference']:.6g} | {t['ours']:.6g} | {fmt(t['f32'])} | {fmt(t['f32_all'])} | "
                   f"{fmt(t.get('f64'))} | {fmt(t.get('f64_all'))} | {fmt(t.get('ref_f32_all'))} | "
                   f"{fmt(t.get('ours_f32_all'))} |")
    out += ["", "Gradients each optimizer stepped on in update 1: max over its tensors of "
            "‖g_ours − g_ref‖∞/max(‖g_ours‖∞, ‖g_ref‖∞).",
            "", "| optimizer | tensors | f32 | f64 | ref f32 rounding | ours f32 rounding | worst tensor (f32) |",
            "|---|---|---|---|---|---|---|"]
    for k, v in res["grads"].items():
        out.append(f"| {k} | {v['tensors']} | {fmt(v['f32'])} | {fmt(v.get('f64'))} | {fmt(v.get('ref_f32'))} | "
                   f"{fmt(v.get('ours_f32'))} | {v['worst']} |")
    out += ["", f"Parameters and buffers after {n} updates: max over the network's tensors of "
            "‖θ_ours − θ_ref‖∞/max(‖θ_ours‖∞, ‖θ_ref‖∞); '/ change' divides by ‖θ_ref − θ_0‖∞ instead (how much "
            "of the learned change differs); 'ref f32 rounding': the reference's float32 run vs its float64 run.", "",
            "| network | tensors | f32 | f32 / change | f64 | ref f32 rounding | ref f32 rounding / change | "
            "ours f32 rounding | worst tensor (f32) |", "|---|---|---|---|---|---|---|---|---|"]
    for k, v in res["params"].items():
        f64 = v["f64"] if res["float64"] else None
        rf = v["ref_f32"] if res["float64"] else None
        of = v["ours_f32"] if res["float64"] else None
        rc = v["ref_f32_change"] if res["float64"] else None
        out.append(f"| {k} | {v['tensors']} | {fmt(v['f32'])} | {fmt(v['change'])} | {fmt(f64)} | {fmt(rf)} | "
                   f"{fmt(rc)} | {fmt(of)} | {v['worst']} |")
    return "\n".join(out) + "\n"


def summary(results: list[dict]) -> str:
    rows = ["| algo | variant | loss terms f32 (max over updates) | f64 | gradients f32 | f64 | params f32 | f64 | "
            "ref's own f32 rounding, params |", "|---|---|---|---|---|---|---|---|---|"]
    for res in results:
        terms = [t for t in res["terms"] if "raw" not in t["term"]]
        t32 = max(terms, key=lambda t: t["f32_all"])
        t64 = max(terms, key=lambda t: t.get("f64_all", 0.0))
        g32 = max(res["grads"].items(), key=lambda kv: kv[1]["f32"])
        g64 = max(res["grads"].items(), key=lambda kv: kv[1].get("f64", 0.0))
        p32 = max(res["params"].items(), key=lambda kv: kv[1]["f32"])
        p64 = max(res["params"].items(), key=lambda kv: kv[1]["f64"])
        pr = max(res["params"].items(), key=lambda kv: kv[1]["ref_f32"])
        f = res["float64"]
        rows.append(f"| {res['algo']} | {res['variant']} | {fmt(t32['f32_all'])} ({t32['term']}) | "
                    f"{fmt(t64.get('f64_all')) if f else '–'} ({t64['term']}) | {fmt(g32[1]['f32'])} ({g32[0]}) | "
                    f"{fmt(g64[1].get('f64')) if f else '–'} ({g64[0]}) | {fmt(p32[1]['f32'])} ({p32[0]}) | "
                    f"{fmt(p64[1]['f64']) if f else '–'} ({p64[0]}) | "
                    f"{fmt(pr[1]['ref_f32']) if f else '–'} ({pr[0]}) |")
    return "\n".join(rows)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--reference", required=True, type=Path, help="checkout of Roboparty/UFO (has humanoidverse/)")
    p.add_argument("--ref-site", type=Path, action="append", default=[],
                   help="extra sys.path entry for the reference's dependencies (repeatable)")
    p.add_argument("--algo", choices=("fb", "tech", "both"), default="both")
    p.add_argument("--variants", default="aligned,te_pretrain,ref_item1,ref_item11",
                   help="TeCH variants: aligned (the reference patched to our fixes of items 1 and 11), te_pretrain "
                        "(the TE-only phase), ref_item1 (the aux target as the reference has it: never updated), "
                        "ref_item11 (expert observations in the reference's normalizer statistics)")
    p.add_argument("--no-float64", action="store_true", help="skip the float64 runs (and the rounding columns)")
    p.add_argument("--updates", type=int, default=50)
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--depth", type=int, default=3, help="trunk depth, also the ensembles' embedding depth")
    p.add_argument("--actor-embed-depth", type=int, default=3)
    p.add_argument("--z-dim", type=int, default=16)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--encoder-hidden", type=int, default=32)
    p.add_argument("--encoder-layers", type=int, default=2)
    p.add_argument("--disc-hidden", type=int, default=32)
    p.add_argument("--disc-layers", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, help="JSON results")
    p.add_argument("--markdown", type=Path, help="markdown tables")
    a = p.parse_args()
    if not (a.reference / "humanoidverse" / "agents" / "fb_cpr_aux").is_dir():
        p.error(f"{a.reference} has no humanoidverse/agents/fb_cpr_aux: pass the reference checkout")
    sys.path[:0] = [str(x) for x in a.ref_site] + [str(a.reference)]
    torch.set_num_threads(a.threads)
    s = Sizes(a)
    start = time.time()
    jobs = ([("fb", "aligned")] if a.algo in ("fb", "both") else []) + \
        ([("tech", v) for v in a.variants.split(",")] if a.algo in ("tech", "both") else [])
    results = []
    for algo, variant in jobs:
        r32 = run(algo, variant, s, a, torch.float32)
        r64 = None if a.no_float64 else run(algo, variant, s, a, torch.float64, ref_init=r32["ref_init"])
        results.append(compare(r32, r64, a.updates))
        print(f"{algo} {variant}: done ({time.time() - start:.0f} s)", file=sys.stderr)
    report = ("## Summary: largest relative differences, ours vs reference\n\n" + summary(results) + "\n\n" +
              "\n".join(markdown(r) for r in results))
    print(report)
    meta = {"torch": torch.__version__, "python": platform.python_version(), "threads": a.threads,
            "sizes": vars(s), "obs_dims": OBS_DIMS, "action_dim": ACTION_DIM, "updates": a.updates,
            "seconds": round(time.time() - start, 1)}
    if a.out:
        a.out.write_text(json.dumps({"meta": meta, "results": results}, indent=1))
    if a.markdown:
        a.markdown.write_text(report + "\n")


if __name__ == "__main__":
    main()
