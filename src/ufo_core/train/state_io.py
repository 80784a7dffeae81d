"""Nested training state (dicts of tensors, arrays, numbers and strings) as a safetensors file plus a JSON
skeleton: optimizer states, random streams and simulator snapshots go in without pickle.

`save_state(path, tree)` writes `path.safetensors` (every tensor and numpy array) and `path.json` (the
structure, the scalars and a format stamp); `load_state` rebuilds the same tree.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from ufo_core import formats
from ufo_core.config import atomic_write_text

_TENSOR, _ARRAY, _TUPLE, _DICT = "__tensor__", "__ndarray__", "__tuple__", "__dict__"


def save_state(path: Path, tree: Any) -> None:
    tensors: dict[str, torch.Tensor] = {}

    def encode(node: Any) -> Any:
        if isinstance(node, torch.Tensor):
            key = f"t{len(tensors)}"
            tensors[key] = node.detach().to("cpu", copy=True).contiguous()
            return {_TENSOR: key}
        if isinstance(node, np.ndarray):
            key = f"t{len(tensors)}"
            tensors[key] = torch.from_numpy(node.copy(order="C"))
            return {_ARRAY: key}
        if isinstance(node, dict):
            if all(isinstance(k, str) and not k.startswith("__") for k in node):
                return {k: encode(v) for k, v in node.items()}
            return {_DICT: [[k, encode(v)] for k, v in node.items()]}
        if isinstance(node, tuple):
            return {_TUPLE: [encode(v) for v in node]}
        if isinstance(node, list):
            return [encode(v) for v in node]
        if isinstance(node, np.generic):
            return node.item()
        if node is None or isinstance(node, bool | int | float | str):
            return node
        raise TypeError(f"cannot save a {type(node).__name__} in training state")

    skeleton = encode(tree)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        save_file(tensors, str(path.with_suffix(".safetensors")))
    except SafetensorError as exc:  # its I/O errors come as text: "... (os error 28)"; callers handle OSError
        code = re.search(r"os error (\d+)", str(exc))
        if code is None:
            raise
        raise OSError(int(code.group(1)), os.strerror(int(code.group(1))), str(path.with_suffix(".safetensors"))) \
            from exc
    atomic_write_text(path.with_suffix(".json"), json.dumps({**formats.stamp("checkpoint"), "tree": skeleton}))


def load_state(path: Path, device: torch.device | str = "cpu") -> Any:
    header = json.loads(path.with_suffix(".json").read_text())
    formats.check("checkpoint", header, path.with_suffix(".json"))
    tensors = load_file(str(path.with_suffix(".safetensors")), device=str(device))

    def decode(node: Any) -> Any:
        if isinstance(node, dict):
            if _TENSOR in node:
                return tensors[node[_TENSOR]]
            if _ARRAY in node:
                return tensors[node[_ARRAY]].cpu().numpy()
            if _TUPLE in node:
                return tuple(decode(v) for v in node[_TUPLE])
            if _DICT in node:
                return {k: decode(v) for k, v in node[_DICT]}
            return {k: decode(v) for k, v in node.items()}
        if isinstance(node, list):
            return [decode(v) for v in node]
        return node

    return decode(header["tree"])
