"""Plain-words comparisons of a policy with its baselines, for the reports: "falls later than the untrained
policy (2.10 s vs 0.90 s) but earlier than the default pose (2.10 s vs 3.00 s)".

Each metric has a verb, the words for better, worse and about the same, whether higher is better, a tolerance
under which two values count as the same, and a format. `sentence` joins the comparisons with "and" while
they go the same way and "but" where the direction changes.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass


def _pct(x: float) -> str:
    return f"{100 * x:.0f} %"


@dataclass(frozen=True)
class Phrase:
    verb: str
    better: str
    worse: str
    same: str
    higher_is_better: bool
    tolerance: float
    fmt: Callable[[float], str]
    label: str = ""  # said once before the two values, e.g. "MAE "


PHRASES: dict[str, Phrase] = {
    "time_to_fall_s": Phrase("falls", "later than", "earlier than", "at about the same time as", True, 0.02,
                             lambda x: f"{x:.2f} s"),
    "fall_rate": Phrase("falls in", "fewer episodes than", "more episodes than", "as many episodes as", False,
                        0.005, _pct),
    "upright_share": Phrase("is upright in", "more of its frames than", "fewer of its frames than",
                            "as many of its frames as", True, 0.005, _pct),
    "mae": Phrase("tracks the joints", "better than", "worse than", "about as well as", False, 0.002,
                  lambda x: f"{x:.3f} rad", "MAE "),
    "root_height_err": Phrase("keeps its root height", "closer to the reference than", "further from the "
                              "reference than", "as close to the reference as", False, 0.002, lambda x: f"{x:.3f} m"),
    "root_rot_err": Phrase("keeps its root orientation", "closer to the reference than", "further from the "
                           "reference than", "as close to the reference as", False, 0.005, lambda x: f"{x:.2f} rad"),
    "reached": Phrase("reaches", "more goals upright than", "fewer goals upright than", "as many goals upright as",
                      True, 0.5, lambda x: f"{x:.0f}"),
    "final_mae": Phrase("ends", "closer to its goals' joints than", "further from its goals' joints than",
                        "as close to its goals' joints as", False, 0.002, lambda x: f"{x:.3f} rad", "final MAE "),
    "mean_return": Phrase("collects", "more reward than", "less reward than", "about as much reward as", True, 0.5,
                          lambda x: f"{x:.1f}", "mean return "),
}

#: how the reports name the policies
POLICY_NAMES = {"trained": "the trained policy", "untrained": "the untrained policy",
                "default_pose": "the default pose"}


def direction(metric: str, value: float, other: float) -> str:
    """"better", "worse" or "same" for `value` against `other`."""
    p = PHRASES[metric]
    if abs(value - other) <= p.tolerance:
        return "same"
    return "better" if (value > other) == p.higher_is_better else "worse"


def sentence(metric: str, value: float | None, others: Mapping[str, float | None]) -> str | None:
    """"<verb> <better|worse|same> <name> (<value> vs <other>)" for each named baseline that has a value, joined
    by "and" / "but"; None when nothing can be compared. `others`: baseline name (as the text says it) → value."""
    if value is None:
        return None
    p = PHRASES[metric]
    parts, last = [], None
    for name, other in others.items():
        if other is None:
            continue
        d = direction(metric, value, other)
        words = {"better": p.better, "worse": p.worse, "same": p.same}[d]
        text = f"{words} {name} ({p.label}{p.fmt(value)} vs {p.fmt(other)})"
        parts.append(text if last is None else f"{'and' if d == last else 'but'} {text}")
        last = d
    return f"{p.verb} {' '.join(parts)}" if parts else None


def paragraph(subject: str, values: Mapping[str, Mapping[str, float | None]], metrics: list[str]) -> str | None:
    """One sentence per metric comparing `values["trained"]` with every other policy in `values` (policy →
    metric → value), the first with `subject` ("The policy falls later than ..."), the others with "It"; None
    when nothing can be compared (no baselines, no values)."""
    mine = values.get("trained", {})
    others = {POLICY_NAMES.get(k, k): v for k, v in values.items() if k != "trained"}
    out = []
    for metric in metrics:
        text = sentence(metric, mine.get(metric), {name: v.get(metric) for name, v in others.items()})
        if text is not None:
            out.append(f"{'It' if out else subject} {text}.")
    return " ".join(out) or None
