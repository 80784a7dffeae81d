"""A restricted unpickler: admits containers, numpy arrays and the few record classes of known motion
layouts (mapped onto inert local stand-ins), and refuses every other global, so loading a pickle can never
run code named by the file. The array constructors it admits are bounded by the readers' memory budget
(`limits.ArrayBudget`): a few bytes of pickle can otherwise call `numpy.ndarray((7e6, 36))`."""

from __future__ import annotations

import collections
import io
import pickle
import pickletools
from typing import Any

import numpy as np

from ufo_core.motion.readers.limits import ArrayBudget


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
    """The pickle names a global outside `ALLOWED`, or asks an admitted constructor for too large an array."""


class RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file: io.BytesIO) -> None:
        super().__init__(file)
        self.budget = ArrayBudget()

    def find_class(self, module: str, name: str) -> Any:
        key = (module, name)
        if key not in ALLOWED:
            raise RefusedGlobal(f"the pickle names '{module}.{name}', which is not a type motion files need; "
                                "refused without loading it")
        found = ALLOWED[key]
        if found is None:
            multiarray = np._core.multiarray if hasattr(np, "_core") else np.core.multiarray
            found = getattr(multiarray, name)
        if found is np.ndarray:
            return self._ndarray
        if name == "_reconstruct":
            return self._bounded(found)
        return found

    def _reserve(self, shape: Any, dtype: Any, what: str) -> None:
        try:
            itemsize = np.dtype(dtype).itemsize
        except (TypeError, ValueError) as exc:
            raise RefusedGlobal(f"{what} names an invalid dtype ({type(exc).__name__})") from None
        reason = self.budget.take(shape, itemsize, what)
        if reason is not None:
            raise RefusedGlobal(reason)

    def _ndarray(self, shape: Any, dtype: Any = float, *args: Any, **kwargs: Any) -> np.ndarray:
        """`numpy.ndarray(shape, dtype, ...)`, allocated only within the budget."""
        self._reserve(shape, dtype, "a numpy.ndarray call")
        return np.ndarray(shape, dtype, *args, **kwargs)

    def _bounded(self, reconstruct: Any) -> Any:
        def bounded(subtype: Any, shape: Any, dtype: Any) -> Any:
            """numpy's `_reconstruct(ndarray, shape, dtype)` (how numpy pickles an array), within the budget:
            it allocates `shape` before the array's bytes are set."""
            if subtype != self._ndarray:
                raise RefusedGlobal("the pickle rebuilds an array of a type other than numpy.ndarray; refused")
            self._reserve(shape, dtype, "a pickled array")
            return reconstruct(np.ndarray, shape, dtype)

        return bounded


MAX_EXPANDED_OBJECTS = 10_000_000
_MARK = object()
_GETS, _PUTS = {"GET", "BINGET", "LONG_BINGET"}, {"PUT", "BINPUT", "LONG_BINPUT"}


def check_expansion(data: bytes, limit: int = MAX_EXPANDED_OBJECTS) -> None:
    """Refuse a pickle whose objects, counted through every shared reference, exceed `limit`: 40 levels of
    `(t, t)` are a few hundred bytes but 2^40 items to hash (as a dict key) or to print, which hangs in C
    code that cannot be interrupted. The count runs over the opcodes (`pickletools`) without building
    anything: each object weighs one plus what it was built from, and a memo reference weighs its object."""
    stack: list[Any] = []
    memo: dict[int, int] = {}
    for op, arg, _ in pickletools.genops(data):
        if op.name == "MARK":
            stack.append(_MARK)
            continue
        if op.name in _GETS:
            stack.append(memo[arg])
            continue
        if op.name in _PUTS or op.name == "MEMOIZE":
            memo[arg if op.name in _PUTS else len(memo)] = stack[-1]
            continue
        before, weight = op.stack_before, 1
        if pickletools.markobject in before:
            while stack[-1] is not _MARK:
                weight += stack.pop()
            stack.pop()
            before = before[: before.index(pickletools.markobject)]
        for _ in before:
            weight += stack.pop()
        if weight > limit:
            raise RefusedGlobal(f"the pickle expands to more than {limit:,} objects through shared references; "
                                "not a motion file")
        stack.extend([weight] * len(op.stack_after))


def safe_loads(data: bytes) -> Any:
    check_expansion(data)
    return RestrictedUnpickler(io.BytesIO(data)).load()
