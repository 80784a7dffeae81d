"""Loading an export folder for deployment: its contract, checked against the robot, and ONNX Runtime
sessions of its policy and encoder that run on numpy arrays.

An export is refused when its networks and its contract.json disagree (each ONNX file carries the contract it
was exported with in its metadata, so files mixed from two exports are caught), when a network's inputs or
outputs are not the ones the contract names, or when the contract does not match the robot (`check_contract`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ufo_core.deploy.contract import (
    CONTRACT_FILE,
    LATENT_INPUT,
    METADATA_KEY,
    Contract,
    ContractError,
    Network,
    RobotLike,
    check_contract,
)
from ufo_core.errors import UfoError


class OnnxNetwork:
    """One exported network in an ONNX Runtime session: named float32 inputs of shape (batch, dim), or (dim,)
    for a single row, to one output of the same leading shape."""

    def __init__(self, path: Path, spec: Network, *, providers: Sequence[str], threads: int):
        try:
            import onnxruntime as ort
        except ImportError:
            raise UfoError("running an export needs ONNX Runtime: pip install onnxruntime") from None
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads  # a 50 Hz policy should not take every core of the robot's computer
        options.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(path), sess_options=options, providers=list(providers))
        except Exception as exc:  # onnxruntime raises its own untyped errors for unreadable models
            raise ContractError(f"{path}: ONNX Runtime cannot load it ({exc}); re-run `ufo export`") from None
        self.path, self.spec = path, spec
        self._check_ports()

    def _check_ports(self) -> None:
        def ports(values) -> list[tuple[str, object]]:
            return [(v.name, v.shape[-1] if len(v.shape) == 2 else tuple(v.shape)) for v in values]

        expected_in = [(p.name, p.dim) for p in self.spec.inputs]
        expected_out = [(self.spec.output.name, self.spec.output.dim)]
        found_in, found_out = ports(self.session.get_inputs()), ports(self.session.get_outputs())
        if found_in != expected_in or found_out != expected_out:
            raise ContractError(f"{self.path}: the network takes {found_in} and returns {found_out}, its contract "
                                f"says {expected_in} → {expected_out}; the export is corrupt: re-run `ufo export`")

    def contract_json(self) -> str | None:
        """The contract embedded in the ONNX file's metadata (None if it has none)."""
        return self.session.get_modelmeta().custom_metadata_map.get(METADATA_KEY)

    def __call__(self, inputs: Mapping[str, np.ndarray]) -> np.ndarray:
        """Run on the inputs the network takes (other keys are ignored, so a whole observation dict can be
        passed); every input has the same leading shape: (batch, dim) or (dim,)."""
        feed, single = {}, None
        for port in self.spec.inputs:
            if port.name not in inputs:
                raise ValueError(f"{self.path.name} needs input '{port.name}' [{port.dim}], got {sorted(inputs)}")
            x = np.asarray(inputs[port.name], dtype=np.float32)
            if x.ndim not in (1, 2) or x.shape[-1] != port.dim:
                raise ValueError(f"{self.path.name}: input '{port.name}' must have shape (batch, {port.dim}) or "
                                 f"({port.dim},), got {x.shape}")
            if single is not None and single != (x.ndim == 1):
                raise ValueError(f"{self.path.name}: mix of single-row and batched inputs")
            single = x.ndim == 1
            feed[port.name] = x[None] if single else x
        rows = {v.shape[0] for v in feed.values()}
        if len(rows) > 1:
            raise ValueError(f"{self.path.name}: inputs have different batch sizes {sorted(rows)}")
        (out,) = self.session.run(None, feed)
        return out[0] if single else out


@dataclass
class Export:
    """A loaded export: its contract and networks. `act` gives policy outputs a ∈ [−1, 1] (turn them into
    joint targets with `contract.joint_targets`); `encode` gives the latent of observed states."""

    folder: Path
    contract: Contract
    policy: OnnxNetwork
    encoder: OnnxNetwork | None

    def act(self, obs: Mapping[str, np.ndarray], z: np.ndarray) -> np.ndarray:
        return self.policy({**obs, LATENT_INPUT: z})

    def encode(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        if self.encoder is None:
            raise ContractError(f"{self.folder}: this export has no encoder")
        return self.encoder(obs)


def load_export(folder: str | Path, robot: RobotLike | None, *, control_hz: float | None = None,
                obs_dims: Mapping[str, int] | None = None, providers: Sequence[str] = ("CPUExecutionProvider",),
                threads: int = 1) -> Export:
    """Load an export folder for `robot`, refusing a contract that does not match it (and `control_hz` and
    `obs_dims`, the runtime's control rate and observation widths, when given). `robot=None` skips the robot
    check: for inspecting an export, never for driving a robot."""
    folder = Path(folder)
    path = folder / CONTRACT_FILE
    contract = Contract.read(path)
    if robot is not None:
        check_contract(contract, robot, control_hz=control_hz, obs_dims=obs_dims, source=path)
    networks = {}
    for role, spec in (("policy", contract.policy), ("encoder", contract.encoder)):
        if spec is None:
            networks[role] = None
            continue
        file = folder / spec.file
        if not file.is_file():
            raise ContractError(f"{path} names {role} network {spec.file}, which is missing from {folder}")
        net = OnnxNetwork(file, spec, providers=providers, threads=threads)
        embedded = net.contract_json()
        if embedded is None:
            raise ContractError(f"{file}: no ufo contract in its metadata; export networks with `ufo export`")
        if Contract.from_json(embedded, source=f"{file} (metadata)") != contract:
            raise ContractError(f"{file} was exported with a different contract than {path} (files from two "
                                "exports mixed, or one edited): re-export the run into a clean folder")
        networks[role] = net
    return Export(folder=folder, contract=contract, **networks)
