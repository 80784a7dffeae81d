"""Ensemble-friendly network blocks shared by the FB and TeCH plugins.

An ensemble of ``n`` members is stored as stacked weights with a leading member axis, so one batched matmul
evaluates every member at once; members share no parameters, which keeps their errors independent (the point
of an ensemble for pessimistic value estimates).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.profiler import record_function

from ufo_core.nn.precision import MixedPrecisionNetwork, widen

_skip_init = False


@contextmanager
def skip_init() -> Iterator[None]:
    """Build this package's networks without their initial weights (parameters keep `torch.empty`'s memory,
    no random numbers drawn), for networks a checkpoint then overwrites whole (`ufo export`, `ufo eval`): the
    orthogonal init's QR of every layer costs seconds on a CPU, all of it thrown away by the load. Only
    construction is affected; training always builds outside it, so its init draws stay the same."""
    global _skip_init
    before, _skip_init = _skip_init, True
    try:
        yield
    finally:
        _skip_init = before


def initialise(module: nn.Module) -> None:
    """`init_weights` over `module` at construction, unless inside `skip_init`."""
    if not _skip_init:
        module.apply(init_weights)


@torch.no_grad()
def _orthogonal_(weight: Tensor, gain: float) -> None:
    """Fill the last two dims of ``weight`` with a scaled orthogonal matrix, one per leading index.

    QR of a Gaussian with the columns multiplied by sign(diag(R)) makes the result Haar-distributed
    (without the fix QR's sign convention biases it). Batched so a whole ensemble costs one QR call.
    """
    rows, cols = weight.shape[-2:]
    gauss = torch.randn(*weight.shape[:-2], max(rows, cols), min(rows, cols), device=weight.device)
    q, r = torch.linalg.qr(gauss)
    q = q * torch.diagonal(r, dim1=-2, dim2=-1).sign().unsqueeze(-2)
    if rows < cols:
        q = q.transpose(-2, -1)
    weight.copy_(gain * q)


#: elements (16 bytes of bfloat16): cuBLAS runs a half-precision GEMM on Hopper's sm90 kernels only when every
#: leading dimension is a multiple of this; otherwise it falls back to sm75-era CUTLASS kernels, 3-4x slower
#: per FLOP. Observation widths (957 = 928 + 29 joints for the G1's F and critics) and 29-wide action heads miss it.
ALIGN = 8


def _padded(x: Tensor, weight: Tensor, bias: Tensor | None, *, in_axis: int, out_axis: int):
    """(x, weight, bias, cut): the inputs of `x·W + b` with the contracted width (`weight`'s `in_axis`, `x`'s last)
    and the output width (`out_axis`, `bias`'s last) zero-padded to multiples of `ALIGN`; `cut` is how many padded
    output columns to drop."""
    def pad(t: Tensor, axis: int, n: int) -> Tensor:
        return F.pad(t, (0, 0) * (t.dim() - 1 - axis % t.dim()) + (0, n))

    pad_in, pad_out = -weight.shape[in_axis] % ALIGN, -weight.shape[out_axis] % ALIGN
    if pad_in:
        x, weight = pad(x, -1, pad_in), pad(weight, in_axis, pad_in)
    if pad_out:
        weight = pad(weight, out_axis, pad_out)
        bias = None if bias is None else pad(bias, -1, pad_out)
    return x, weight, bias, pad_out


def _uncut(out: Tensor, cut: int) -> Tensor:
    return out[..., : out.shape[-1] - cut] if cut else out


def aligned_baddbmm(bias: Tensor, x: Tensor, weight: Tensor) -> Tensor:
    """`torch.baddbmm(bias, x, weight)` with the contracted and output widths zero-padded to multiples of
    `ALIGN`: the padded rows and columns add exact zeros, so the values are the unpadded ones, while every
    GEMM of the forward and backward (x·W, xᵀ·g, g·Wᵀ) has aligned leading dimensions. The gradients flow
    back to the unpadded tensors through the pads."""
    x, weight, bias, cut = _padded(x, weight, bias, in_axis=-2, out_axis=-1)
    return _uncut(torch.baddbmm(bias, x, weight), cut)


def aligned_linear(x: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
    """`F.linear` with the same padding as `aligned_baddbmm` (`weight` is (out, in))."""
    x, weight, bias, cut = _padded(x, weight, bias, in_axis=-1, out_axis=-2)
    return _uncut(F.linear(x, weight, bias), cut)


class AlignedLinear(nn.Linear):
    """`nn.Linear` whose GEMMs are padded to aligned widths on CUDA (`aligned_linear`). Same parameters and
    state-dict keys as `nn.Linear`; on a CPU (and so in ONNX export, which traces on the CPU) it is `nn.Linear`."""

    def forward(self, x: Tensor) -> Tensor:
        if x.is_cuda:
            return aligned_linear(x, self.weight, self.bias)
        return super().forward(x)


class DenseParallel(nn.Module):
    """``n`` independent affine maps applied in one ``baddbmm``: (n, B, in_dim) -> (n, B, out_dim)."""

    def __init__(self, n: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.n, self.in_dim, self.out_dim = n, in_dim, out_dim
        self.weight = nn.Parameter(torch.empty(n, in_dim, out_dim))
        self.bias = nn.Parameter(torch.empty(n, 1, out_dim))
        if not _skip_init:
            self.reset_parameters()

    def reset_parameters(self) -> None:
        """Orthogonal with gain sqrt(2) (suits the ReLU-like Mish that follows) for an ensemble, gain 1 for a
        single member, zero bias: the reference builds a one-member layer (the actor's) as a plain Linear and
        initialises those with gain 1, and a gain of sqrt(2) there saturates twice as many initial actions."""
        _orthogonal_(self.weight, math.sqrt(2.0) if self.n > 1 else 1.0)
        nn.init.zeros_(self.bias)

    def forward(self, x: Tensor) -> Tensor:
        if x.dim() == 2:  # a shared input: every member sees the same batch
            x = x.unsqueeze(0).expand(self.n, -1, -1)
        if x.is_cuda:  # padded where a width is misaligned (the first layers and the heads); exact either way
            return aligned_baddbmm(self.bias, x, self.weight)
        return torch.baddbmm(self.bias, x, self.weight)

    def extra_repr(self) -> str:
        return f"n={self.n}, in_dim={self.in_dim}, out_dim={self.out_dim}"


class ParallelLayerNorm(nn.Module):
    """LayerNorm over the last dim with a separate affine per member; a 2-D input broadcasts to (n, B, dim)."""

    def __init__(self, n: int, dim: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.n, self.dim, self.eps = n, dim, eps
        self.weight = nn.Parameter(torch.ones(n, 1, dim))
        self.bias = nn.Parameter(torch.zeros(n, 1, dim))

    def reset_parameters(self) -> None:
        nn.init.ones_(self.weight)
        nn.init.zeros_(self.bias)

    def forward(self, x: Tensor) -> Tensor:
        # statistics in float32 also when a bfloat16 activation comes in (autocast does not cover CPUs here)
        return F.layer_norm(widen(x), (self.dim,), eps=self.eps) * self.weight + self.bias

    def extra_repr(self) -> str:
        return f"n={self.n}, dim={self.dim}, eps={self.eps}"


@torch.no_grad()
def init_weights(module: nn.Module) -> None:
    """Re-initialise one module (use with ``model.apply``): orthogonal Linear (gain 1) and DenseParallel
    (gain sqrt 2, or 1 for a single member), zero biases, unit/zero norms. Every model in this package is
    built already initialised so."""
    if isinstance(module, nn.Linear):
        _orthogonal_(module.weight, 1.0)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, DenseParallel | ParallelLayerNorm):
        module.reset_parameters()
    elif isinstance(module, nn.LayerNorm) and module.elementwise_affine:
        nn.init.ones_(module.weight)
        if module.bias is not None:
            nn.init.zeros_(module.bias)


class Block(nn.Sequential):
    """Pre-norm dense layer: LayerNorm -> DenseParallel -> Mish (no Mish for an output layer)."""

    def __init__(self, n: int, in_dim: int, out_dim: int, activation: bool = True) -> None:
        layers: list[nn.Module] = [ParallelLayerNorm(n, in_dim), DenseParallel(n, in_dim, out_dim)]
        if activation:
            layers.append(nn.Mish())
        super().__init__(*layers)


class ResidualBlock(nn.Module):
    """x + Mish(Dense(LN(x))): the skip path keeps deep, wide trunks trainable."""

    def __init__(self, n: int, dim: int) -> None:
        super().__init__()
        self.norm = ParallelLayerNorm(n, dim)
        self.dense = DenseParallel(n, dim, dim)
        self.act = nn.Mish()

    def forward(self, x: Tensor) -> Tensor:
        return x + self.act(self.dense(self.norm(x)))


def residual_embedding(n: int, in_dim: int, hidden: int, depth: int) -> nn.Sequential:
    """Block(in -> hidden), (depth - 2) residual blocks, Block(hidden -> hidden // 2): ``depth`` dense layers.

    The half-width output lets two embeddings be concatenated back to ``hidden`` for the trunk.
    """
    if depth < 2:
        raise ValueError(f"residual_embedding needs depth >= 2, got {depth}")
    return nn.Sequential(
        Block(n, in_dim, hidden),
        *(ResidualBlock(n, hidden) for _ in range(depth - 2)),
        Block(n, hidden, hidden // 2),
    )


class ResidualEnsemble(MixedPrecisionNetwork):
    """Forward map F(s, a, z) or critic Q(s, a, z) for an ensemble: (ensemble, B, out_dim).

    (s, z) and (s, a) are embedded separately, concatenated and passed through a residual trunk.
    """

    def __init__(
        self,
        obs_dim: int,
        z_dim: int,
        action_dim: int,
        out_dim: int,
        *,
        hidden: int,
        depth: int,
        embed_depth: int,
        ensemble: int,
    ) -> None:
        super().__init__()
        self.ensemble = ensemble
        self.embed_z = residual_embedding(ensemble, obs_dim + z_dim, hidden, embed_depth)
        self.embed_sa = residual_embedding(ensemble, obs_dim + action_dim, hidden, embed_depth)
        self.trunk = nn.Sequential(
            *(ResidualBlock(ensemble, hidden) for _ in range(depth)),
            Block(ensemble, hidden, out_dim, activation=False),
        )

    def compute(self, obs: Tensor, z: Tensor, action: Tensor) -> Tensor:
        """Inputs are (B, ·) and shared by all members (per-member (ensemble, B, ·) inputs also work)."""
        *hidden, head = self.trunk
        with self.hidden_precision(obs):
            z_emb = self.embed_z(torch.cat([obs, z], dim=-1))
            sa_emb = self.embed_sa(torch.cat([obs, action], dim=-1))
            x = torch.cat([sa_emb, z_emb], dim=-1)
            for layer in hidden:
                x = layer(x)
        with self.output_precision(x):
            return head(widen(x))


class ResidualActor(MixedPrecisionNetwork):
    """Deterministic policy mean pi(s, z) in (-1, 1): the single-member twin of :class:`ResidualEnsemble`."""

    def __init__(self, obs_dim: int, z_dim: int, action_dim: int, *, hidden: int, depth: int, embed_depth: int) -> None:
        super().__init__()
        self.embed_z = residual_embedding(1, obs_dim + z_dim, hidden, embed_depth)
        self.embed_s = residual_embedding(1, obs_dim, hidden, embed_depth)
        self.trunk = nn.Sequential(
            *(ResidualBlock(1, hidden) for _ in range(depth)),
            Block(1, hidden, action_dim, activation=False),
        )

    def compute(self, obs: Tensor, z: Tensor) -> Tensor:
        *hidden, head = self.trunk
        with self.hidden_precision(obs):
            x = torch.cat([self.embed_s(obs), self.embed_z(torch.cat([obs, z], dim=-1))], dim=-1)
            for layer in hidden:
                x = layer(x)
        with self.output_precision(x):
            return torch.tanh(head(widen(x)).squeeze(0))


def sample_action(mean: Tensor, std: float, clip: float | None, generator: torch.Generator | None = None) -> Tensor:
    """Gaussian exploration noise around ``mean``, kept strictly inside (-1, 1).

    The final clamp is straight-through so the actor still gets a gradient (identity w.r.t. ``mean``)
    for actions that hit the bounds. Written as clamped + (x - x.detach()) rather than x + (clamped - x).detach()
    so the value is the clamped one exactly; the latter can round one ulp past the bound in float32.
    """
    noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype) * std
    if clip is not None:
        noise = noise.clamp(-clip, clip)
    x = mean + noise
    return x.detach().clamp(-1.0 + 1e-6, 1.0 - 1e-6) + (x - x.detach())


def pessimistic(values: Tensor, kappa: float) -> Tensor:
    """Ensemble mean minus ``kappa`` times the mean pairwise absolute disagreement over members (dim 0).

    With two members and kappa = 0.5 this is min(v1, v2), the usual clipped double-Q target.
    """
    n = values.shape[0]
    mean = values.mean(dim=0)
    if n == 1:
        return mean
    unc = (values.unsqueeze(0) - values.unsqueeze(1)).abs().sum(dim=(0, 1)) / (n * n - n)
    return mean - kappa * unc


@torch.no_grad()
def soft_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """Polyak-average parameters into the target network (theta_bar <- (1 - tau) theta_bar + tau theta);
    buffers (e.g. normalizer statistics) are copied outright."""
    target_params = list(target.parameters())
    online_params = list(online.parameters())
    if len(target_params) != len(online_params):
        raise ValueError("soft_update: target and online networks have different parameter lists")
    with record_function("ufo/polyak"):  # a profiler range (benchmarks/learner_profile.py), free without one
        torch._foreach_lerp_(target_params, online_params, tau)
        for tb, ob in zip(target.buffers(), online.buffers(), strict=True):
            tb.copy_(ob)


def project_z(z: Tensor) -> Tensor:
    """Project onto the sphere of radius sqrt(d) along the last dim, so each latent coordinate is O(1)."""
    return math.sqrt(z.shape[-1]) * F.normalize(z, dim=-1)


class LatentEncoder(MixedPrecisionNetwork):
    """Backward map B(s) / goal encoder: an MLP whose output lies on the sqrt(z_dim) sphere (if ``norm``)."""

    def __init__(self, in_dim: int, z_dim: int, *, hidden: int, hidden_layers: int = 1, norm: bool = True) -> None:
        super().__init__()
        if hidden_layers < 1:
            raise ValueError(f"LatentEncoder needs hidden_layers >= 1, got {hidden_layers}")
        layers: list[nn.Module] = [AlignedLinear(in_dim, hidden), nn.LayerNorm(hidden), nn.Tanh()]
        for _ in range(hidden_layers - 1):
            layers += [AlignedLinear(hidden, hidden), nn.ReLU()]
        layers.append(AlignedLinear(hidden, z_dim))
        self.net = nn.Sequential(*layers)
        self.norm = norm
        initialise(self)

    def compute(self, x: Tensor) -> Tensor:
        *hidden, head = self.net
        with self.hidden_precision(x):
            for layer in hidden:
                x = layer(x)
        with self.output_precision(x):
            z = head(widen(x))
        return project_z(z) if self.norm else z
