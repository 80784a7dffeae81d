"""The latent encoder node: each target frame becomes the observation of that state (forward kinematics on the
deploy model for the body terms, as the training environment's `reference_observations`), and the export's
encoder turns it into z. Frames are independent, so a restarted source needs no warm-up here.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from ufo_core.deploy.contract import Contract
from ufo_core.deploy.link import Publisher, Subscriber
from ufo_core.deploy.node import Graph, Node, Timing
from ufo_core.deploy.observation import quat_rotate_inverse, reference_observation
from ufo_core.deploy.robot_model import DeployModel
from ufo_core.deploy.wire import Message, MsgType

Encoder = Callable[[Mapping[str, np.ndarray]], np.ndarray]


def load_encoder(export_dir: str | Path, threads: int = 1) -> Encoder:
    from ufo_core.deploy.onnx_policy import load_export

    return load_export(export_dir, None, threads=threads).encode


class FrameEncoder:
    """Frame → z, without sockets (the node and the in-process rollout share it)."""

    def __init__(self, contract: Contract, model: DeployModel, encoder: Encoder):
        if contract.encoder is None:
            raise ValueError("this export has no encoder: it cannot turn frames into latents")
        self.contract, self.model, self.encoder = contract, model, encoder
        self.keys = tuple(p.name for p in contract.encoder.inputs)

    def __call__(self, frame: list[np.ndarray]) -> np.ndarray:
        root_pos, root_quat, joint_pos, lin_vel, ang_vel, joint_vel = frame
        bodies = self.model.frame_bodies(root_pos, root_quat, joint_pos, lin_vel, ang_vel, joint_vel)
        local_ang = quat_rotate_inverse(root_quat, ang_vel)
        obs = {k: reference_observation(self.contract, k, joint_pos, joint_vel, root_quat, local_ang, bodies)
               for k in self.keys}
        return np.asarray(self.encoder(obs), dtype=np.float64)


class EncoderNode(Node):
    name = "encoder"

    def __init__(self, graph: Graph, timing: Timing, contract: Contract, model: Callable[[], DeployModel],
                 encoder: Callable[[], Encoder]):
        super().__init__(graph, timing)
        self.contract, self.make_model, self.make_encoder = contract, model, encoder

    def setup(self) -> None:
        self.encode = FrameEncoder(self.contract, self.make_model(), self.make_encoder())
        self.out = Publisher(self.graph.latent)
        self.frames = Subscriber("encoder ← frames", self.graph.frames, MsgType.FRAME, self.faults,
                                 timeout_s=self.timing.timeout_s,
                                 max_age_s=None if self.timing.lockstep else self.timing.max_age_s)
        self.n = len(self.contract.robot.joint_names)

    def outputs(self) -> list[tuple[str, Publisher, str]]:
        return [("latent", self.out, "policy")]

    def teardown(self) -> None:
        self.out.close()
        self.frames.close()

    def step(self) -> None:
        for msg in self.frames.poll(0.005):
            self._on_frame(msg)

    def _on_frame(self, msg: Message) -> None:
        sizes = [a.size for a in msg.arrays]
        if sizes != [3, 4, self.n, 3, 3, self.n] or not all(np.isfinite(a).all() for a in msg.arrays):
            self.faults.add("encoder: invalid frame", f"arrays {sizes}")
            return
        z = self.encode(list(msg.arrays))
        if not np.isfinite(z).all():
            self.faults.add("encoder: invalid latent", "non-finite z")
            return
        self.out.send(MsgType.LATENT, [z], ref=msg.ref)
        self.record_processing(time.monotonic() - msg.extra["arrival"])

    def status(self) -> dict:
        m = self.frames.meter
        return {"rate_hz": m.rate(), "latency_ms": {"p50": m.latency_ms(50), "p99": m.latency_ms(99)}}
