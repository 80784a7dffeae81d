"""The deploy runtime's wire format: one ZeroMQ frame per message, a fixed little-endian header and a payload
of float32 arrays (and, for control and status messages, a UTF-8 JSON text).

    offset size field
    0      4    magic b"UFOW"
    4      1    version (WIRE_VERSION)
    5      1    message type (MsgType)
    6      2    number of arrays
    8      4    epoch: random per sender instance, so a restarted node's sequence numbers start afresh
    12     8    seq: per sender, +1 per message of that type
    20     8    ref: the seq of the input this message answers (a command names the state it acts on), else 0
    28     8    stamp: the sender's time.monotonic() in seconds (one clock for every process of a host)
    36     4    text length in bytes
    40     4    CRC32 of everything after the header
    44          payload: per array a uint32 element count then that many float32; then the text

The receiver refuses a message whose magic, version, lengths or CRC do not check (corruption is detected,
never acted on), whose stamp is not finite, or whose text holds NaN or Infinity; which arrays a type carries,
and their widths, is fixed by the contract (docs/deploy.md).
"""

from __future__ import annotations

import enum
import json
import math
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

MAGIC = b"UFOW"
WIRE_VERSION = 1
_HEADER = struct.Struct("<4sBBHIQQdII")
HEADER_SIZE = _HEADER.size
_COUNT = struct.Struct("<I")
#: A message larger than this is refused before parsing (a G1 state is ~0.5 kB).
MAX_MESSAGE_BYTES = 1 << 20


class MsgType(enum.IntEnum):
    FRAME = 1  # a robot-space target frame: root_pos [3], root_quat [4] (w, x, y, z), joint_pos [n]
    LATENT = 2  # z [d]; ref = the frame's seq
    STATE = 3  # joint_pos [n], joint_vel [n], root_quat [4], base_ang_vel [3] (root frame), root_pos [3], mode [1]
    COMMAND = 4  # joint targets q* [n]; ref = the state's seq
    CONTROL = 5  # text {"op": "estop" | "release" | "push", ...}
    STATUS = 6  # text: a node's rates, latencies, mode and faults


class WireError(ValueError):
    """A message that is not a valid ufo wire message (corrupt, truncated, another version)."""


@dataclass(frozen=True)
class Message:
    type: MsgType
    seq: int
    stamp: float
    arrays: tuple[np.ndarray, ...] = ()
    text: dict[str, Any] | None = None
    ref: int = 0
    epoch: int = 0
    extra: dict[str, Any] = field(default_factory=dict, compare=False)  # receiver-side notes (arrival time)


def encode(msg_type: MsgType, seq: int, stamp: float, arrays: Sequence[np.ndarray] = (), *,
           text: dict[str, Any] | None = None, ref: int = 0, epoch: int = 0) -> bytes:
    parts = []
    for a in arrays:
        flat = np.ascontiguousarray(a, dtype="<f4").ravel()
        parts += [_COUNT.pack(flat.size), flat.tobytes()]
    body = json.dumps(text, allow_nan=False).encode() if text is not None else b""
    payload = b"".join(parts) + body
    header = _HEADER.pack(MAGIC, WIRE_VERSION, int(msg_type), len(arrays), epoch, seq, ref, stamp, len(body),
                          zlib.crc32(payload))
    return header + payload


def _refuse_constant(token: str) -> None:
    raise WireError(f"text holds {token}, which JSON does not allow")


def decode(data: bytes) -> Message:
    if len(data) < HEADER_SIZE or len(data) > MAX_MESSAGE_BYTES:
        raise WireError(f"message of {len(data)} bytes (header {HEADER_SIZE}, limit {MAX_MESSAGE_BYTES})")
    magic, version, kind, n_arrays, epoch, seq, ref, stamp, text_len, crc = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise WireError(f"bad magic {magic!r}")
    if version != WIRE_VERSION:
        raise WireError(f"wire version {version}, this runtime speaks {WIRE_VERSION}: run the same ufo on every node")
    payload = memoryview(data)[HEADER_SIZE:]
    if zlib.crc32(payload) != crc:
        raise WireError("CRC mismatch (corrupt payload)")
    if not math.isfinite(stamp):
        raise WireError(f"stamp {stamp} is not finite")
    try:
        msg_type = MsgType(kind)
    except ValueError:
        raise WireError(f"unknown message type {kind}") from None
    arrays, offset = [], 0
    for _ in range(n_arrays):
        if offset + _COUNT.size > len(payload):
            raise WireError("truncated array count")
        (count,) = _COUNT.unpack_from(payload, offset)
        offset += _COUNT.size
        if offset + 4 * count > len(payload):
            raise WireError("truncated array")
        arrays.append(np.frombuffer(payload, dtype="<f4", count=count, offset=offset).astype(np.float64))
        offset += 4 * count
    if offset + text_len != len(payload):
        raise WireError(f"payload of {len(payload)} bytes, header says {offset + text_len}")
    text = None
    if text_len:
        try:
            text = json.loads(bytes(payload[offset:]).decode(), parse_constant=_refuse_constant)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise WireError(f"unreadable text: {exc}") from None
        if not isinstance(text, dict):
            raise WireError("text is not a JSON object")
    return Message(type=msg_type, seq=seq, stamp=stamp, arrays=tuple(arrays), text=text, ref=ref, epoch=epoch)
