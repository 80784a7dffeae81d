"""RobotState CSV: one row per frame, root position, root quaternion (x, y, z, w) and joint positions.

Headerless files (the LAFAN1 / mjlab layout) have 7 + n columns, or 8 + n with a leading time column, with
joints in the robot's control order. Files with a header name their columns: `root_pos_x/y/z`,
`root_quat_x/y/z/w`, an optional `time`, and joints by name (aliases allowed) or as `dof_0 … dof_{n-1}`.
"""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path
from typing import ClassVar

import numpy as np

from ufo_core.errors import MotionDataError, shorten
from ufo_core.motion.clip import RawMotion, RobotJoints
from ufo_core.motion.readers.limits import (
    MAX_CSV_LINE_CHARS,
    MAX_FRAMES,
    MAX_VALUES_PER_FRAME,
    ArrayBudget,
    regular_file_size,
)

ROOT_POS = ["root_pos_x", "root_pos_y", "root_pos_z"]
ROOT_QUAT_WXYZ = ["root_quat_w", "root_quat_x", "root_quat_y", "root_quat_z"]
_DOF = re.compile(r"^dof_(\d+)$")


class CsvSource:
    name: ClassVar[str] = "csv"
    suffixes: ClassVar[tuple[str, ...]] = (".csv",)

    def read(self, path: Path, robot: RobotJoints, *, fps: float | None = None) -> list[RawMotion]:
        lines = _lines(path)
        first = next((i for i, line in enumerate(lines) if line.strip()), None)
        if first is None:
            raise MotionDataError(path, "file is empty")
        header = _header(lines[first])
        data_start = first + (1 if header else 0)
        table, rows = _parse(path, lines, data_start)
        if header is not None and len(header) != table.shape[1]:
            raise MotionDataError(path, f"header has {len(header)} names but rows have {table.shape[1]} values",
                                  row=first + 1)
        layout = _named_layout(path, header, robot) if header else _positional_layout(path, table, robot)
        time = table[:, layout["time"]] if layout["time"] is not None else None
        labels = header or [f"{i + 1}" for i in range(table.shape[1])]
        return [RawMotion(
            name=path.stem, path=path,
            root_pos=table[:, layout["root_pos"]], root_quat=table[:, layout["root_quat"]],
            joint_pos=table[:, layout["joints"]], joint_names=layout["joint_names"],
            fps=None, given_fps=fps, time=time, rows=rows,
            labels={"root_pos": [labels[i] for i in layout["root_pos"]],
                    "root_quat": [labels[i] for i in layout["root_quat"]],
                    "joint_pos": [labels[i] for i in layout["joints"]]},
        )]


def _lines(path: Path) -> list[str]:
    """The file's lines, streamed: a line longer than `MAX_CSV_LINE_CHARS`, or with more columns or more rows
    than the readers' limits allow, is refused as soon as it is met, before the rest is read."""
    regular_file_size(path)
    lines: list[str] = []
    rows = 0
    try:
        with path.open(encoding="utf-8") as fh:
            while line := fh.readline(MAX_CSV_LINE_CHARS + 1):
                line = line.rstrip("\r\n")
                if len(line) > MAX_CSV_LINE_CHARS:
                    raise MotionDataError(path, f"line is longer than {MAX_CSV_LINE_CHARS:,} characters: not a "
                                                "motion CSV", row=len(lines) + 1)
                if line.count(",") >= MAX_VALUES_PER_FRAME:
                    raise MotionDataError(path, f"has more than {MAX_VALUES_PER_FRAME} columns: not a motion CSV",
                                          row=len(lines) + 1)
                rows += bool(line.strip())
                if rows > MAX_FRAMES + 1:  # the header
                    raise MotionDataError(path, f"has more than {MAX_FRAMES:,} rows; split the clip",
                                          row=len(lines) + 1)
                lines.append(line)
    except UnicodeDecodeError:
        raise MotionDataError(path, "not a text file (is it really a CSV?)") from None
    return lines


def _header(line: str) -> list[str] | None:
    """The first line is a header when none of its cells is a number (a data row with one bad cell is data,
    so its error names that cell)."""
    cells = [c.strip() for c in line.split(",")]
    for cell in cells:
        try:
            float(cell)
            return None
        except ValueError:
            continue
    return cells


def _parse(path: Path, lines: list[str], start: int) -> tuple[np.ndarray, np.ndarray]:
    """The numeric table and the 1-based file row of each of its rows (blank lines are skipped)."""
    numbers = np.array([i + 1 for i in range(start, len(lines)) if lines[i].strip()], dtype=int)
    if numbers.size == 0:
        raise MotionDataError(path, "no data rows")
    ArrayBudget().check(path, (numbers.size, lines[numbers[0] - 1].count(",") + 1), 8, "the table")
    try:
        table = np.loadtxt([lines[i - 1] for i in numbers], delimiter=",", dtype=np.float64, ndmin=2)
    except ValueError:
        _diagnose(path, lines, start)
        raise
    return table, numbers


def _diagnose(path: Path, lines: list[str], start: int) -> None:
    """Find the first bad cell on numpy's failure path, to name its row and column."""
    width = None
    for i in range(start, len(lines)):
        if not lines[i].strip():
            continue
        cells = lines[i].split(",")
        if width is None:
            width = len(cells)
        elif len(cells) != width:
            raise MotionDataError(path, f"has {len(cells)} columns, the rows above have {width}", row=i + 1)
        for j, cell in enumerate(cells):
            try:
                float(cell)
            except ValueError:
                raise MotionDataError(path, f"'{shorten(cell.strip(), 40)}' is not a number", row=i + 1,
                                      column=j + 1) from None
    raise MotionDataError(path, "could not be parsed as a numeric CSV")


def _positional_layout(path: Path, table: np.ndarray, robot: RobotJoints) -> dict:
    n, width = robot.num_joints, table.shape[1]
    if width == 7 + n:
        offset, time = 0, None
    elif width == 8 + n:
        offset, time = 1, 0
    else:
        raise MotionDataError(path, f"has {width} columns; a headerless CSV for robot '{robot.name}' needs {7 + n} "
                                    f"(root position 3 + quaternion xyzw 4 + {n} joints) or {8 + n} (with a "
                                    "leading time column). Wrong robot, or add a header naming the columns.",
                              row=1)
    return {"time": time, "root_pos": [offset, offset + 1, offset + 2],
            # the file stores x, y, z, w; ufo holds w, x, y, z
            "root_quat": [offset + 6, offset + 3, offset + 4, offset + 5],
            "joints": list(range(offset + 7, offset + 7 + n)), "joint_names": None}


def _named_layout(path: Path, header: list[str], robot: RobotJoints) -> dict:
    index = {name: i for i, name in enumerate(header)}
    if len(index) != len(header):  # counted, not header.count per name: 20 k names must not take seconds
        dup = sorted(h for h, n in Counter(header).items() if n > 1)
        raise MotionDataError(path, f"duplicate column names {shorten(dup)} ({len(dup)} names)", row=1)
    missing = [c for c in ROOT_POS + ROOT_QUAT_WXYZ if c not in index]
    if missing:
        raise MotionDataError(path, f"header lacks columns {missing} (expected root_pos_x/y/z and "
                                    "root_quat_x/y/z/w)", row=1)
    used = set(ROOT_POS + ROOT_QUAT_WXYZ + ["time"])
    joint_cols = [h for h in header if h not in used]
    dof = [_DOF.match(h) for h in joint_cols]
    if joint_cols and all(dof):
        order = sorted(range(len(joint_cols)), key=lambda k: int(dof[k].group(1)))
        joint_cols = [joint_cols[k] for k in order]
        names = None
    else:
        names = joint_cols
    return {"time": index.get("time"), "root_pos": [index[c] for c in ROOT_POS],
            "root_quat": [index[c] for c in ROOT_QUAT_WXYZ],
            "joints": [index[c] for c in joint_cols], "joint_names": names}
