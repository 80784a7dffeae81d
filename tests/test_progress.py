"""Progress bars draw on a terminal and stay silent when piped; metric rows never wrap (real subprocesses,
one under a pseudo-terminal)."""

from __future__ import annotations

import os
import pty
import re
import subprocess
import sys

#: A bar of 3 items with a rate text and, inside it, another (training's training-time evaluation runs
#: episodes, which have their own bar), then a row longer than 80 columns.
SCRIPT = """
import time
from ufo_core.progress import print_row, progress_bar
with progress_bar("demo", 3, unit="frames", rate=lambda: "7.0 updates/s") as advance:
    for _ in range(3):
        time.sleep(0.15)
        advance(1)
    with progress_bar("inner", 1, unit="steps") as inner:
        inner(1)
print_row("row " + "x" * 150)
"""


def _env() -> dict[str, str]:
    return {**os.environ, "COLUMNS": "80", "TERM": "xterm"}


def test_piped_output_has_no_bar_and_rows_on_one_line() -> None:
    result = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=_env(), timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout == "row " + "x" * 150 + "\n"  # no bar, and the row whole on one line


def test_terminal_gets_a_bar_with_count_eta_and_rate() -> None:
    leader, follower = pty.openpty()
    process = subprocess.Popen(
        [sys.executable, "-c", SCRIPT], stdin=follower, stdout=follower, stderr=follower, env=_env()
    )
    os.close(follower)
    chunks = []
    while True:
        try:
            data = os.read(leader, 65536)
        except OSError:  # the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    assert process.wait(timeout=60) == 0
    os.close(leader)
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", b"".join(chunks).decode(errors="replace"))  # no ANSI codes
    assert "demo" in text and "3/3" in text and "ETA" in text and "7.0 updates/s" in text and "inner" in text
    rows = [line.strip() for line in text.splitlines() if "row x" in line]
    assert len(rows) == 1 and rows[0].endswith("…") and len(rows[0]) <= 80  # cut at the terminal's width
