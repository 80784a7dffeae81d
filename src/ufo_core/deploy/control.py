"""Control messages (e-stop, release, push) and their authentication.

An e-stop is accepted from anyone who can reach the control port: stopping is always safe. A message that
changes what the robot does otherwise (`release` un-latches an e-stop, `push` moves the sim robot) must carry
an HMAC-SHA256, under the run's key, over its canonical JSON text, and a wall-clock stamp within
`MAX_AGE_S` of the robot's clock: another process on the machine (or, with the control port bound beyond
loopback, on the network) that lacks the key cannot release an e-stopped robot, and a recorded message cannot
be replayed later. `ufo deploy` makes a fresh key per run and hands it to its nodes when it starts them
(pickled through the process pipe, never on a command line), or reads it from `--control-key-file` so that
a tool on a second machine can sign too.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import os
import time
from pathlib import Path
from typing import Any

from ufo_core.errors import UfoError

KEY_BYTES = 32
MAX_AGE_S = 2.0  # a signed control message older (or newer) than this by the robot's wall clock is refused
OPS = ("estop", "release", "push")
SIGNED_OPS = ("release", "push")
#: The largest push a message may ask for (m/s linear, rad/s angular); larger is refused, not clipped.
MAX_PUSH = {"lin_vel": 3.0, "ang_vel": 6.0}


def new_key() -> bytes:
    return os.urandom(KEY_BYTES)


def read_key(path: Path) -> bytes:
    """The key in `path` (hex), written there (owner-only) when the file does not exist."""
    if not path.exists():
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(new_key().hex() + "\n")
    try:
        key = bytes.fromhex(path.read_text().strip())
    except ValueError:
        raise UfoError(f"{path}: not a control key (64 hex digits); delete it to have a new one written") from None
    if len(key) < 16:
        raise UfoError(f"{path}: a control key of {len(key)} bytes; use at least 16 (delete the file for a new one)")
    return key


def _mac(key: bytes, text: dict[str, Any]) -> str:
    body = json.dumps({k: v for k, v in text.items() if k != "mac"}, sort_keys=True, allow_nan=False)
    return hmac.new(key, body.encode(), hashlib.sha256).hexdigest()


def sign(key: bytes, op: str, **fields: Any) -> dict[str, Any]:
    """The text of a control message `op`, stamped and authenticated under `key`."""
    text = {"op": op, **fields, "stamp": time.time()}
    return text | {"mac": _mac(key, text)}


def refusal(key: bytes, text: dict[str, Any] | None) -> str | None:
    """Why the robot must not act on control text `text` (None if it may)."""
    if not isinstance(text, dict) or text.get("op") not in OPS:
        return f"unknown op {(text or {}).get('op')!r} (known: {', '.join(OPS)})"
    op = text["op"]
    if op in SIGNED_OPS:
        mac, stamp = text.get("mac"), text.get("stamp")
        if not isinstance(mac, str) or not hmac.compare_digest(mac, _mac(key, text)):
            return f"{op} without a valid signature under this run's key: ignored"
        if not isinstance(stamp, int | float) or not abs(time.time() - stamp) <= MAX_AGE_S:
            return f"{op} stamped {stamp!r}, not within {MAX_AGE_S:g} s of now: ignored"
    if op == "push":
        for name, bound in MAX_PUSH.items():
            value = text.get(name, [0.0, 0.0, 0.0])
            if not (isinstance(value, list) and len(value) == 3 and all(isinstance(v, int | float) for v in value)
                    and all(math.isfinite(v) and abs(v) <= bound for v in value)):
                return f"push {name} {value!r}: three finite numbers of at most {bound:g} each"
    return None
