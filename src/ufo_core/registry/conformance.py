"""Whether what a plugin registers fits its contract, checked when the plugin loads.

`runtime_checkable` protocols cannot check a class (agents and samplers are registered as classes) and stop at
the first missing member, so the check reads the protocols' members itself: every method and class attribute
must be present (and methods callable); an instance attribute of a class, such as a sampler's `priorities`,
exists only once it is built, so it is checked for registered instances only. A failure is one line that names
every missing member, so a plugin author fixes them all at once.
"""

from __future__ import annotations

import inspect
from typing import Any

from ufo_core.protocols import Agent, MotionSource, Sampler
from ufo_core.robot.spec import RobotSpec

#: what each registry kind holds: its contract, and whether plugins register classes (built by the core) or
#: instances; robots are plain data, so their contract is the RobotSpec model itself
CONTRACTS: dict[str, tuple[type, bool]] = {
    "agents": (Agent, True),
    "robots": (RobotSpec, False),
    "motion_sources": (MotionSource, False),
    "samplers": (Sampler, True),
}


def _members(protocol: type) -> dict[str, str]:
    """name -> "method", "class attribute" or "attribute" for the members a protocol declares."""
    out: dict[str, str] = {}
    for name, value in vars(protocol).items():
        if name.startswith("_"):
            continue  # __init__ included: every class has one, and its signature is the contract's docstring
        if isinstance(value, classmethod | staticmethod | property) or inspect.isfunction(value):
            out[name] = "method"
    for name, annotation in vars(protocol).get("__annotations__", {}).items():
        out[name] = "class attribute" if "ClassVar" in str(annotation) else "attribute"
    return out


def contract_violations(kind: str, obj: Any) -> list[str]:
    """What is wrong with `obj` as a `kind` ("agents", "robots", ...); empty when it fits."""
    contract, is_class = CONTRACTS[kind]
    if contract is RobotSpec:
        return [] if isinstance(obj, RobotSpec) else [f"is a {type(obj).__name__}, not a ufo_core.robot.RobotSpec"]
    if is_class != inspect.isclass(obj):
        want = "the class itself (the core builds it)" if is_class else "an instance"
        return [f"must be {want}, got {obj!r}"]
    missing, not_callable = [], []
    for name, what in _members(contract).items():
        if what == "attribute" and is_class:
            continue
        if not hasattr(obj, name):
            missing.append(name)
        elif what == "method" and not callable(getattr(obj, name)):
            not_callable.append(name)
    problems = []
    if missing:
        problems.append(f"lacks {', '.join(missing)}")
    if not_callable:
        problems.append(f"has {', '.join(not_callable)} but not as method(s)")
    if kind == "motion_sources" and not missing:
        suffixes = obj.suffixes
        if not (
            isinstance(suffixes, tuple) and suffixes and all(isinstance(s, str) and s.startswith(".") for s in suffixes)
        ):
            problems.append(f"suffixes must be a non-empty tuple of strings such as '.csv', got {suffixes!r}")
    return [f"{p} (the {contract.__name__} protocol in ufo_core.protocols)" for p in problems]
