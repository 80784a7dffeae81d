"""A restricted unpickler: admits containers, numpy arrays and the few record classes of known motion
layouts (mapped onto inert local stand-ins), and refuses every other global, so loading a pickle can never
run code named by the file."""

from __future__ import annotations

import collections
import io
import pickle
from typing import Any

import numpy as np


class RecordStandIn:
    """Takes the place of a foreign record class (e.g. MimicKit's `anim.motion.Motion`): keeps its state."""

    def __init__(self, *args: Any) -> None:
        self.args = args

    def __setstate__(self, state: Any) -> None:
        self.__dict__.update(state if isinstance(state, dict) else {"state": state})


def _enum_value(value: Any) -> Any:
    """Stand-in for a pickled enum class: `LoopMode(1)` becomes 1."""
    return value


_NUMPY_CORE = ("numpy.core.multiarray", "numpy._core.multiarray")
ALLOWED: dict[tuple[str, str], Any] = {
    # numpy internals, resolved from the installed numpy (1.x names them numpy.core, 2.x numpy._core)
    **{(mod, name): None for mod in _NUMPY_CORE for name in ("_reconstruct", "scalar")},
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("builtins", "set"): set,
    ("builtins", "frozenset"): frozenset,
    ("builtins", "complex"): complex,
    # MimicKit motion files
    ("anim.motion", "Motion"): RecordStandIn,
    ("anim.motion", "LoopMode"): _enum_value,
}


class RefusedGlobal(pickle.UnpicklingError):
    pass


class RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        key = (module, name)
        if key not in ALLOWED:
            raise RefusedGlobal(f"the pickle names '{module}.{name}', which is not a type motion files need; "
                                "refused without loading it")
        found = ALLOWED[key]
        if found is None:
            multiarray = np._core.multiarray if hasattr(np, "_core") else np.core.multiarray
            found = getattr(multiarray, name)
        return found


def safe_loads(data: bytes) -> Any:
    return RestrictedUnpickler(io.BytesIO(data)).load()
