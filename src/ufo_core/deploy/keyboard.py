"""The keyboard e-stop: keys read from a terminal without waiting for Enter. Space or `e` sends an e-stop,
`r` a release, `q` an e-stop then quit. It reads a file descriptor, so tests drive it through a pseudo-terminal
(CI has no stdin)."""

from __future__ import annotations

import os
import select
import termios
import tty
from collections.abc import Callable

ESTOP_KEYS, RELEASE_KEYS, QUIT_KEYS = b" eE", b"rR", b"qQ"


class Keyboard:
    """Raw (cbreak) mode on `fd` while open; `poll` handles the keys typed since the last call."""

    def __init__(self, fd: int, send: Callable[..., None]):
        self.fd, self.send = fd, send
        self.saved = termios.tcgetattr(fd) if os.isatty(fd) else None
        if self.saved is not None:
            tty.setcbreak(fd)
        self.quit = False

    def poll(self, timeout_s: float = 0.0) -> None:
        while select.select([self.fd], [], [], timeout_s)[0]:
            data = os.read(self.fd, 64)
            if not data:
                return
            for key in data:
                if key in ESTOP_KEYS or key in QUIT_KEYS:
                    self.send("estop", by="keyboard")
                if key in RELEASE_KEYS:
                    self.send("release", by="keyboard")
                if key in QUIT_KEYS:
                    self.quit = True
            timeout_s = 0.0

    def close(self) -> None:
        if self.saved is not None:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self.saved)
