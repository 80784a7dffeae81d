"""Every fault a deploy node sees, with a timestamp: kept for the status line and tests, and written to the
`ufo.deploy` logger (wall-clock time and monotonic time, so a log lines up with the nodes' message stamps)."""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass

log = logging.getLogger("ufo.deploy")


@dataclass(frozen=True)
class Fault:
    monotonic: float
    wall: float
    kind: str
    detail: str


class FaultLog:
    def __init__(self, node: str, keep: int = 1000):
        self.node = node
        self.recent: deque[Fault] = deque(maxlen=keep)
        self.counts: Counter[str] = Counter()
        self._lock = threading.Lock()

    def add(self, kind: str, detail: str = "") -> None:
        fault = Fault(time.monotonic(), time.time(), kind, detail)
        with self._lock:
            self.recent.append(fault)
            self.counts[kind] += 1
        log.warning("%s fault [%s] %s (t=%.6f)", self.node, kind, detail, fault.monotonic)

    def count(self, prefix: str = "") -> int:
        with self._lock:
            return sum(n for k, n in self.counts.items() if k.startswith(prefix))

    def summary(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)
