"""What a test that needs `../shared` says when it skips: what it needs and where (README.md, "Tests")."""

from __future__ import annotations


def shared_reason(what: str, where: str) -> str:
    """The skip reason of a test that needs `what` at `../shared/<where>`."""
    return f"needs {what} in ../shared/{where} (not in a clone: README.md, Tests)"
