"""Writing an export folder: `policy.onnx`, `encoder.onnx`, `weights.safetensors` and `contract.json`, the
contract also inside each file's metadata; then the folder is loaded back the way a robot loads it and its
networks are checked against torch, so an export that would not deploy fails here rather than on the robot.

ONNX files come from PyTorch's TorchScript-based exporter (`dynamo=False`): deprecated since torch 2.9 but
present through the supported range (≥ 2.11), exact for these MLPs, and it needs no `onnxscript`. The opset
is pinned (`OPSET`, 17: the first with a native LayerNormalization) so that an export does not depend on the
torch that wrote it; the batch axis is dynamic. Files are single ONNX files (these networks are far below
protobuf's 2 GB limit), written under a temporary name and renamed when complete.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch

from ufo_core import __version__
from ufo_core.atomic import atomic_output
from ufo_core.deploy.contract import (
    CONTRACT_FILE,
    FORMAT,
    LATENT_INPUT,
    METADATA_KEY,
    Contract,
    Control,
    Latent,
    Network,
    Port,
    Source,
    describe_robot,
)
from ufo_core.deploy.onnx_policy import Export, load_export
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.errors import UfoError
from ufo_core.export.layout import EnvLayout, observation_layout
from ufo_core.export.modules import ExportModule, InputNormalizer
from ufo_core.formats import FORMAT_VERSIONS
from ufo_core.protocols import Agent

OPSET = 17
WEIGHTS_FILE = "weights.safetensors"
#: Largest |ONNX − torch| accepted when an export is verified (float32 networks; typically ~1e-6).
ATOL = 1e-4


class ExportError(UfoError):
    """An agent or run that cannot be exported, or an export that does not reproduce its agent."""


def export_agent(agent: Agent, env: HumanoidEnv | EnvLayout, out: Path, *, source: Source,
                 opset: int = OPSET) -> Contract:
    """Write `agent`'s networks, acting in `env` (an environment or just its layout), into the folder `out`,
    verify them, and return the contract."""
    modules = _modules(agent)
    policy, encoder = modules["policy"], modules.get("encoder")
    robot, action = describe_robot(env.spec)
    contract = Contract(
        format=FORMAT, format_version=FORMAT_VERSIONS[FORMAT], ufo_version=__version__, robot=robot, action=action,
        control=Control(control_hz=env.cfg.control_hz, physics_hz=env.cfg.physics_hz, colliders=env.cfg.colliders),
        observations=observation_layout(env),
        latent=Latent(dim=policy.inputs[LATENT_INPUT], geometry=getattr(encoder, "geometry", "free")),
        policy=_network("policy.onnx", policy), encoder=_network("encoder.onnx", encoder) if encoder else None,
        onnx_opset=opset, source=source)
    out.mkdir(parents=True, exist_ok=True)
    text = contract.to_json(indent=None)
    _write_onnx(policy, out / contract.policy.file, text, "policy", opset)
    if encoder is not None:
        _write_onnx(encoder, out / contract.encoder.file, text, "encoder", opset)
    _write_weights(modules, out / WEIGHTS_FILE, text)
    _atomic_write(out / CONTRACT_FILE, (contract.to_json() + "\n").encode())
    try:
        verify_export(load_export(out, env.spec, control_hz=env.cfg.control_hz, obs_dims=env.observation_dims),
                      modules)
    except ExportError:
        (out / CONTRACT_FILE).unlink()  # leave nothing a robot would load
        raise
    return contract


def _modules(agent: Agent) -> dict[str, ExportModule]:
    try:
        modules = agent.export_modules()
    except NotImplementedError as exc:  # UnsupportedTaskError, or a LatentActorCritic without _latent_encoder
        raise ExportError(f"the '{agent.name}' agent does not support export: "
                          f"{exc or 'it does not say which network encodes a state (_latent_encoder)'}") from None
    if "policy" not in modules:
        raise ExportError(f"the '{agent.name}' agent's export_modules() has no 'policy' (it has {sorted(modules)})")
    return modules


def _network(file: str, module: ExportModule) -> Network:
    return Network(file=file, inputs=tuple(Port(name, dim) for name, dim in module.inputs.items()),
                   output=Port(*module.output))


def _atomic_write(path: Path, data: bytes) -> None:
    with atomic_output(path) as tmp:
        tmp.write_bytes(data)


def _write_onnx(module: ExportModule, path: Path, contract_json: str, role: str, opset: int) -> None:
    """The module as an ONNX graph with named inputs/outputs and a dynamic batch axis; the contract and the
    network's role in its metadata."""
    try:
        import onnx
    except ImportError:
        raise ExportError("`ufo export` needs the onnx and onnxruntime packages: pip install onnx onnxruntime") \
            from None
    names, output = list(module.inputs), module.output[0]
    example = tuple(torch.zeros(2, dim) for dim in module.inputs.values())
    with atomic_output(path) as tmp:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", "You are using the legacy TorchScript-based ONNX export",
                                    DeprecationWarning)
            warnings.filterwarnings("ignore", "The feature will be removed", DeprecationWarning)
            # √z_dim of the sphere projection is traced as a constant, which is right: z_dim is fixed
            warnings.filterwarnings("ignore", "Converting a tensor to a Python float", torch.jit.TracerWarning,
                                    "ufo_core.nn.layers")
            torch.onnx.export(module, example, str(tmp), input_names=names, output_names=[output],
                              opset_version=opset, dynamic_axes={n: {0: "batch"} for n in [*names, output]},
                              do_constant_folding=True, dynamo=False)
        model = onnx.load(str(tmp))
        model.doc_string = f"ufo {role} network; its deploy contract is in metadata_props['{METADATA_KEY}']"
        onnx.helper.set_model_props(model, {METADATA_KEY: contract_json, "ufo_network": role})
        onnx.checker.check_model(model)
        onnx.save(model, str(tmp))


def _write_weights(modules: dict[str, ExportModule], path: Path, contract_json: str) -> None:
    """Every exported module's parameters and buffers as `<role>.<name>`, for loading back into torch."""
    from safetensors.torch import save

    tensors = {f"{role}.{name}": t.detach().contiguous()
               for role, module in modules.items() for name, t in module.state_dict().items()}
    _atomic_write(path, save(tensors, metadata={METADATA_KEY: contract_json}))


def random_inputs(module: ExportModule, batch: int, generator: torch.Generator) -> list[torch.Tensor]:
    """Inputs in `module.inputs` order: observations whose normalised values are standard normal (raw values
    of the statistics the normalizer learned: what a deployed network sees, rather than raw noise that a tiny
    variance blows up) and a standard-normal z."""
    obs_dims = [dim for name, dim in module.inputs.items() if name != LATENT_INPUT]
    raw = torch.randn(batch, sum(obs_dims), generator=generator)
    normalize = getattr(module, "normalize", None)
    if isinstance(normalize, InputNormalizer):
        raw = raw / normalize.inv_std + normalize.mean
    obs = iter(raw.split(obs_dims, dim=-1))
    return [torch.randn(batch, dim, generator=generator) if name == LATENT_INPUT else next(obs)
            for name, dim in module.inputs.items()]


def verify_export(export: Export, modules: dict[str, ExportModule], *, seed: int = 0) -> None:
    """Refuse an export whose ONNX networks differ from the torch modules by more than ATOL on random inputs
    (batched and single rows)."""
    generator = torch.Generator().manual_seed(seed)
    for role, net in (("policy", export.policy), ("encoder", export.encoder)):
        if net is None:
            continue
        module = modules[role]
        for batch in (5, 1):
            inputs = random_inputs(module, batch, generator)
            with torch.no_grad():
                expected = module(*inputs).numpy()
            got = net({name: x.numpy() for name, x in zip(module.inputs, inputs, strict=True)})
            error = float(np.abs(got - expected).max())
            if not error <= ATOL:
                raise ExportError(f"{net.path}: ONNX Runtime differs from torch by {error:.3g} (> {ATOL}) on random "
                                  "inputs; the exporter mistranslated a layer: report this with the run's config")
