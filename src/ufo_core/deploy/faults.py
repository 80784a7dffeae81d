"""Every fault a deploy node sees, with a timestamp: kept for the status line and tests, and written to the
`ufo.deploy` logger (wall-clock time and monotonic time, so a log lines up with the nodes' message stamps).

The log is rate-limited per kind of fault (`LOG_EVERY_S`): a fault that repeats every tick would otherwise
bury the status line; the next line of that kind says how many were not logged. Every fault is still counted.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass

log = logging.getLogger("ufo.deploy")
#: At most one log line per kind of fault this often (s); the rest are counted.
LOG_EVERY_S = 1.0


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
        self._logged: dict[str, tuple[float, int]] = {}  # kind → (last logged, count then)
        self._lock = threading.Lock()

    def add(self, kind: str, detail: str = "") -> None:
        fault = Fault(time.monotonic(), time.time(), kind, detail)
        with self._lock:
            self.recent.append(fault)
            self.counts[kind] += 1
            last, then = self._logged.get(kind, (-LOG_EVERY_S, 0))
            if fault.monotonic - last < LOG_EVERY_S:
                return
            self._logged[kind] = (fault.monotonic, self.counts[kind])
            skipped = self.counts[kind] - then - 1
        more = f" (+{skipped} more since the last line)" if skipped > 0 else ""
        log.warning("%s fault [%s] %s%s (t=%.6f)", self.node, kind, detail, more, fault.monotonic)

    def count(self, prefix: str = "") -> int:
        with self._lock:
            return sum(n for k, n in self.counts.items() if k.startswith(prefix))

    def summary(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)
