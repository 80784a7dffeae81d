"""ZeroMQ links between deploy nodes: a publisher that numbers and stamps what it sends, and a subscriber
that refuses what must not be acted on and watches its link.

A subscriber drops (and logs as a fault) a message that does not decode (corruption), that is not newer than
the last one of its sender (duplicate or out of order; a new sender epoch, i.e. a restarted node, starts
afresh), that is older than `max_age_s` (stale: delayed in a queue or on the network) or stamped more than
`max_age_s` in the future (every node of a host stamps with one monotonic clock, so that is a forged or broken
stamp, which would otherwise never go stale). Every socket refuses a message larger than `MAX_MESSAGE_BYTES`
before reading it (`ZMQ_MAXMSGSIZE`: the sender is disconnected), so a flood cannot stall a node. Its watchdog says
whether a valid message arrived within `timeout_s`; every node turns an expired watchdog into its safe
behaviour (docs/deploy.md, "Faults").

PUB/SUB rather than request/reply: a node that dies or stalls never blocks the others, and the newest
message is the only one that matters (high-water marks are small, so a slow reader gets recent data). The
publisher is an XPUB socket, which also hears subscriptions: that is the start-up handshake's "ready" signal
(`Publisher.has_subscriber`), since a message sent before its subscriber joined is lost.
"""

from __future__ import annotations

import errno
import os
import time
from collections import deque

import numpy as np
import zmq

from ufo_core.deploy.faults import FaultLog
from ufo_core.deploy.wire import MAX_MESSAGE_BYTES, Message, MsgType, WireError, decode, encode
from ufo_core.errors import UfoError

_HWM = 16


class PortInUse(UfoError):
    """A link's port is taken (another `ufo deploy`, or another program)."""


def _attach(socket: zmq.Socket, address: str, bind: bool) -> None:
    """Bind or connect `socket`; a taken port is one line naming it and the option that moves the ports."""
    if not bind:
        socket.connect(address)
        return
    try:
        socket.bind(address)
    except zmq.ZMQError as exc:
        if exc.errno == errno.EADDRINUSE:
            socket.close(0)
            raise PortInUse(f"port {address.rpartition(':')[2]} ({address}) is in use (another ufo deploy?): "
                            "choose free ports with --base-port") from None
        raise


def context() -> zmq.Context:
    return zmq.Context.instance()


class Publisher:
    def __init__(self, address: str, *, bind: bool = True):
        self.address = address
        self.socket = context().socket(zmq.XPUB)
        self.socket.setsockopt(zmq.MAXMSGSIZE, MAX_MESSAGE_BYTES)
        self.socket.setsockopt(zmq.SNDHWM, _HWM)
        self.socket.setsockopt(zmq.LINGER, 0)
        _attach(self.socket, address, bind)
        self.epoch = int.from_bytes(os.urandom(4), "little")
        self._seq: dict[MsgType, int] = {}
        self._subscriptions = 0

    def has_subscriber(self) -> bool:
        """Whether a subscriber is connected and subscribed, so that what is sent now arrives. (XPUB passes
        up the first subscription to a topic and the last unsubscription, so this counts 0 or 1.)"""
        while True:
            try:
                event = self.socket.recv(zmq.NOBLOCK)
            except zmq.Again:
                return self._subscriptions > 0
            self._subscriptions += 1 if event[:1] == b"\x01" else -1

    def send(self, msg_type: MsgType, arrays=(), *, text=None, ref: int = 0, seq: int | None = None) -> int:
        """Send and return the message's seq (the next one of its type unless `seq` repeats an earlier one)."""
        if seq is None:
            seq = self._seq.get(msg_type, 0) + 1
            self._seq[msg_type] = seq
        self.socket.send(encode(msg_type, seq, time.monotonic(), arrays, text=text, ref=ref, epoch=self.epoch),
                         zmq.NOBLOCK)
        return seq

    def close(self) -> None:
        self.socket.close(0)


#: The window over which a rate is counted (s).
RATE_WINDOW_S = 1.0


class RateMeter:
    """Arrivals counted over the last `RATE_WINDOW_S` (a missed message lowers the rate, unlike 1/median gap),
    the p99 gap between arrivals, and latency (receive time − send stamp), over the last `window` messages."""

    def __init__(self, window: int = 1000):
        self.arrivals: deque[float] = deque(maxlen=window)
        self.latencies: deque[float] = deque(maxlen=window)

    def record(self, arrival: float, latency: float) -> None:
        self.arrivals.append(arrival)
        self.latencies.append(latency)

    def rate(self, now: float | None = None) -> float:
        now = time.monotonic() if now is None else now
        return sum(1 for t in self.arrivals if now - t <= RATE_WINDOW_S) / RATE_WINDOW_S

    def gap_ms(self, q: float, now: float | None = None) -> float:
        """The q-th percentile gap between arrivals in the window, and the gap since the last one."""
        now = time.monotonic() if now is None else now
        recent = [t for t in self.arrivals if now - t <= RATE_WINDOW_S]
        if not recent:
            return 1000.0 * RATE_WINDOW_S
        gaps = np.diff(np.asarray([*recent, now]))
        return 1000.0 * float(np.percentile(gaps, q))

    def latency_ms(self, q: float) -> float:
        return 1000.0 * float(np.percentile(self.latencies, q)) if self.latencies else 0.0


class Subscriber:
    """Receives one message type from one or more publishers (`addresses`), with a watchdog."""

    def __init__(self, name: str, addresses: str | list[str], msg_type: MsgType, faults: FaultLog, *,
                 timeout_s: float, max_age_s: float | None = None, bind: bool = False):
        self.name, self.msg_type, self.faults = name, msg_type, faults
        self.timeout_s, self.max_age_s = timeout_s, max_age_s
        self.socket = context().socket(zmq.SUB)
        self.socket.setsockopt(zmq.MAXMSGSIZE, MAX_MESSAGE_BYTES)
        self.socket.setsockopt(zmq.RCVHWM, _HWM)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.SUBSCRIBE, b"")
        for address in [addresses] if isinstance(addresses, str) else addresses:
            _attach(self.socket, address, bind)
        self._last: dict[int, int] = {}  # epoch → newest seq accepted
        self.last_valid: float | None = None  # monotonic time of the last accepted message
        self.meter = RateMeter()
        self.dropped = 0

    def poll(self, timeout_s: float = 0.0) -> list[Message]:
        """The valid messages waiting (after at most `timeout_s` for the first), oldest first."""
        out = []
        if not self.socket.poll(int(timeout_s * 1000)):
            return out
        while True:
            try:
                data = self.socket.recv(zmq.NOBLOCK)
            except zmq.Again:
                return out
            msg = self._accept(data)
            if msg is not None:
                out.append(msg)

    def _accept(self, data: bytes) -> Message | None:
        now = time.monotonic()
        try:
            msg = decode(data)
        except WireError as exc:
            return self._drop("corrupt", str(exc))
        if msg.type != self.msg_type:
            return self._drop("wrong type", f"{msg.type.name} on the {self.msg_type.name} link")
        last = self._last.get(msg.epoch)
        if last is not None and msg.seq <= last:
            kind = "duplicate" if msg.seq == last else "out of order"
            return self._drop(kind, f"seq {msg.seq} after {last}")
        age = now - msg.stamp
        if self.max_age_s is not None and age < -self.max_age_s:
            self._last[msg.epoch] = msg.seq
            return self._drop("from the future", f"seq {msg.seq} stamped {-1000 * age:.0f} ms ahead of this clock")
        if self.max_age_s is not None and age > self.max_age_s:
            self._last[msg.epoch] = msg.seq
            return self._drop("stale", f"seq {msg.seq} is {1000 * age:.0f} ms old (limit {1000 * self.max_age_s:.0f})")
        if last is None and len(self._last) > 8:
            self._last.clear()  # only the current senders matter
        self._last[msg.epoch] = msg.seq
        self.last_valid = now
        self.meter.record(now, age)
        msg.extra["arrival"] = now
        return msg

    def _drop(self, kind: str, detail: str) -> None:
        self.dropped += 1
        self.faults.add(f"{self.name}: {kind}", detail)
        return None

    def alive(self, now: float | None = None) -> bool:
        """The watchdog: a valid message arrived within the timeout."""
        now = time.monotonic() if now is None else now
        return self.last_valid is not None and now - self.last_valid <= self.timeout_s

    def close(self) -> None:
        self.socket.close(0)
