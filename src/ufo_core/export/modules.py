"""The networks of an agent as they are exported: self-contained CPU modules with named 2-D inputs, the
observation normalizer inside, that compute exactly what the agent computes for acting and goal encoding.

They are copies (exporting never touches the agent) and take observation keys as separate inputs rather than
one flat vector: the deploy contract then names each input, and a runtime cannot feed them in a wrong order
without the ONNX session refusing it.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence

import torch
from torch import Tensor, nn

from ufo_core.deploy.contract import ACTION_OUTPUT, LATENT_INPUT
from ufo_core.nn import LatentEncoder, ObsNormalizer
from ufo_core.nn.precision import eager_float32


class ExportModule(nn.Module):
    """A network as exported: float inputs of shape (batch, width), in the order of `inputs` (name → width),
    to one output `output` = (name, width)."""

    def __init__(self, inputs: Mapping[str, int], output: tuple[str, int]) -> None:
        super().__init__()
        self.inputs = dict(inputs)
        self.output = output


class InputNormalizer(nn.Module):
    """The observation normalizer's fixed map (x − mean) / √(var + eps) over the concatenated inputs `keys`.

    Written out instead of calling `ObsNormalizer`: its flattening reshape hides the feature count from the
    ONNX tracer, which then refuses BatchNorm. Keys the normalizer does not hold pass through, as there."""

    mean: Tensor
    inv_std: Tensor

    def __init__(self, normalizer: ObsNormalizer, keys: Sequence[str], dims: Mapping[str, int]) -> None:
        super().__init__()
        mean, inv_std = [], []
        for k in keys:
            if k in normalizer.norms:
                bn = normalizer.norms[k]
                mean.append(bn.running_mean.detach().float().cpu())
                inv_std.append(torch.rsqrt(bn.running_var.detach().float().cpu() + bn.eps))
            else:
                mean.append(torch.zeros(dims[k]))
                inv_std.append(torch.ones(dims[k]))
        self.register_buffer("mean", torch.cat(mean).clone())
        self.register_buffer("inv_std", torch.cat(inv_std).clone())

    def forward(self, x: Tensor) -> Tensor:
        return (x - self.mean) * self.inv_std


def _frozen(module: nn.Module) -> nn.Module:
    """An eager float32 CPU copy: a policy trained with bfloat16 hidden layers or compiled ones deploys in
    float32 (ONNX Runtime's CPU kernels, and the torch check of the export, are float32)."""
    frozen = copy.deepcopy(module).cpu().eval().requires_grad_(False)
    eager_float32(frozen)
    return frozen


class PolicyExport(ExportModule):
    """(observation keys…, z) → the actor's mean action in [−1, 1]: the agent's deterministic `act`, before
    the environment's clip and scale."""

    def __init__(self, normalizer: ObsNormalizer, actor: nn.Module, keys: Sequence[str], dims: Mapping[str, int],
                 z_dim: int, action_dim: int) -> None:
        if LATENT_INPUT in keys:
            raise ValueError(f"an observation key named '{LATENT_INPUT}' would clash with the policy's latent input")
        super().__init__({**{k: dims[k] for k in keys}, LATENT_INPUT: z_dim}, (ACTION_OUTPUT, action_dim))
        self.normalize = InputNormalizer(normalizer, keys, dims)
        self.actor = _frozen(actor)

    def forward(self, *inputs: Tensor) -> Tensor:
        *obs, z = inputs
        return self.actor(self.normalize(torch.cat(obs, dim=-1)), z)


class EncoderExport(ExportModule):
    """(observation keys of a state…) → its latent z: the agent's `infer_goal` (FB's B, TeCH's φ),
    on the sphere of radius √z_dim when the encoder projects there."""

    def __init__(self, normalizer: ObsNormalizer, encoder: LatentEncoder, keys: Sequence[str],
                 dims: Mapping[str, int], z_dim: int) -> None:
        super().__init__({k: dims[k] for k in keys}, (LATENT_INPUT, z_dim))
        self.normalize = InputNormalizer(normalizer, keys, dims)
        self.encoder = _frozen(encoder)
        self.geometry = "sphere" if encoder.norm else "free"

    def forward(self, *obs: Tensor) -> Tensor:
        return self.encoder(self.normalize(torch.cat(obs, dim=-1)))
