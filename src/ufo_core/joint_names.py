"""How a motion file's joint name is matched to a robot's joint, in one place for the robot spec (training) and
the deploy contract (a robot's computer, where the spec's pydantic model is not installed): exact, alias, then
case-insensitive with or without a `_joint` suffix, which is how exporters and retargeters differ in practice."""

from __future__ import annotations

from collections.abc import Mapping, Sequence


def fold(name: str) -> str:
    n = name.lower()
    return n[: -len("_joint")] if n.endswith("_joint") else n


def canonical_joint_name(name: str, joint_names: Sequence[str], aliases: Mapping[str, str] | None = None) -> str | None:
    """The joint of `joint_names` that a file's `name` means, or None if nothing matches."""
    aliases = aliases or {}
    if name in aliases:
        return aliases[name]
    if name in set(joint_names):
        return name
    folded = {fold(j): j for j in joint_names}
    folded.update({fold(a): t for a, t in aliases.items()})
    return folded.get(fold(name))
