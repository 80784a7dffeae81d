"""One figure (and a markdown table) comparing a reference (Roboparty/UFO) FB training log with ufo's, at matching
env steps: each panel draws the same quantity from both systems, or says which one does not log it.

  python benchmarks/side_by_side_plot.py --ref REF/train_log.txt --ours RUN/metrics.csv [--ours-json RUN.json]
      [--gpu NAME] --out side_by_side.png --table side_by_side.md

The reference's train_log.txt is its CSV (one row per `log_every_updates` global env steps: agent metrics
averaged over the interval's updates, torso_* snapshots, "duration [minutes]", "timestep"); the columns
ufo/root_height and ufo/dof_at_soft_limit_frac come from benchmarks/reference_payload.sh's sitecustomize.
Ours is a run's metrics.csv (env_steps, updates, train/* means over the interval's updates, rollout/* means over its
rollout steps, time/env_steps_per_s). Either may be missing; the table then has one column.

FPS = env steps per second of the whole loop (collection and updates). "steady" leaves out the interval that ends
with the first logged row holding updates (seed phase, compilation / CUDA-graph capture), "overall" is the last
row's env steps over the loop's wall time. The table's values are each system's row at the last common env step
(the last row at or before it), with ours/ref.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import textwrap
from pathlib import Path

# The reference FB preset's auxiliary-reward weights (dossier 2.3; ufo's REFERENCE_AUX_SCALING is the same), by
# (reference column, ours column): the weighted raw penalty is sum(weight * term mean).
AUX_WEIGHTS = {("penalty_action_rate", "action_rate"): -0.1, ("penalty_feet_ori", "feet_ori"): -0.4,
               ("penalty_ankle_roll", "ankle_roll"): -4.0, ("limits_dof_pos", "limits_dof_pos"): -10.0,
               ("penalty_slippage", "slippage"): -2.0, ("penalty_undesired_contact", "undesired_contact"): -1.0}

# (title, reference column or callable or None, ours column or callable or None, note shown for a missing side)
PANELS = [
    ("root height [m]", "ufo/root_height", "rollout/root_height",
     "ref: root z, snapshot of all envs at the logging step (+ torso_z_mean dashed); ours: pelvis z, mean over "
     "the interval's rollout steps"),
    ("discriminator logit, expert data", None, "train/disc_expert_logit",
     "ref: not logged (only its BCE term disc_expert_loss, panel 'discriminator loss')"),
    ("discriminator logit, policy data", "mean_disc_reward", "train/disc_train_logit",
     "ref: mean_disc_reward = logit on the replay batch (the CPR reward), critic step; ours: discriminator step"),
    ("discriminator loss (BCE + GP)", "disc_loss", "train/disc_loss", ""),
    ("Q_FB (actor step)", "Q_fb", "train/q_fb", ""),
    ("Q of the CPR critic (actor step)", "Q_discriminator", "train/q_disc", ""),
    ("Q of the aux critic (actor step)", "Q_aux", "train/q_aux", ""),
    ("critics' Q on replay actions", "Q1", "train/critic_q",
     "solid: CPR critic (ref Q1 / ours critic_q); dashed: aux critic (ref auxQ1 / ours aux_critic_q)"),
    ("FB measure loss (TD part)", "__ref_fb_td", "train/fb_loss",
     "ref: fb_offdiag + fb_diag (its fb_loss column adds ortho_coef x orth_loss); ours: fb_loss"),
    ("orthonormality loss", "orth_loss", "train/ortho_loss", ""),
    ("actor loss", "actor_loss", "train/actor_loss", ""),
    ("aux reward, scaled (aux critic's target)", "mean_aux_reward", "train/aux_reward", ""),
    ("aux penalty, weighted raw", "__ref_aux_raw", "__ours_aux_raw",
     "sum of weight x term; ref: terms of the replay batch (aux_rew/*), ours: of the rollout (rollout/*)"),
    ("joints outside soft limits (fraction)", "ufo/dof_at_soft_limit_frac", "rollout/joints_beyond_soft_limits",
     "ref: snapshot of all envs at the logging step; ours: mean over the interval's rollout steps"),
    ("limits_dof_pos term (rad)", "aux_rew/limits_dof_pos", "rollout/limits_dof_pos",
     "ref: replay batch mean; ours: rollout mean"),
    ("FPS (env steps/s, per interval)", "__fps", "__fps", ""),
]
SECOND = {"critics' Q on replay actions": ("auxQ1", "train/aux_critic_q"), "root height [m]": ("torso_z_mean", None)}


def _float(v):
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def read_ref(path: Path | None) -> list[dict]:
    if path is None or not path.exists():
        return []
    rows = []
    for raw in csv.DictReader(path.open()):
        row = {k: _float(v) for k, v in raw.items()}
        if row.get("timestep") is None:
            continue
        row["step"] = row["timestep"]
        row["time_s"] = (row.get("duration [minutes]") or 0.0) * 60.0
        row["__ref_aux_raw"] = sum(w * row[f"aux_rew/{r}"] for (r, _), w in AUX_WEIGHTS.items()
                                   if row.get(f"aux_rew/{r}") is not None) if any(
            row.get(f"aux_rew/{r}") is not None for (r, _) in AUX_WEIGHTS) else None
        off, diag = row.get("fb_offdiag"), row.get("fb_diag")
        row["__ref_fb_td"] = off + diag if off is not None and diag is not None else None
        rows.append(row)
    for prev, row in zip([None, *rows[:-1]], rows, strict=True):
        dt = row["time_s"] - (prev["time_s"] if prev else 0.0)
        ds = row["step"] - (prev["step"] if prev else 0.0)
        row["__fps"] = ds / dt if dt > 0 else None
    return rows


def read_ours(path: Path | None) -> list[dict]:
    if path is None or not path.exists():
        return []
    rows, t, last = [], 0.0, 0.0
    for raw in csv.DictReader(path.open()):
        row = {k: _float(v) for k, v in raw.items()}
        fps = row.get("time/env_steps_per_s")
        if row.get("env_steps") is None or fps is None:  # the step-0 evaluation row has no rate
            continue
        row["step"] = row["env_steps"]
        t += (row["step"] - last) / fps if fps > 0 else 0.0
        last = row["step"]
        row["time_s"], row["__fps"] = t, fps
        terms = [row.get(f"rollout/{o}") for (_, o) in AUX_WEIGHTS]
        row["__ours_aux_raw"] = sum(w * row[f"rollout/{o}"] for (_, o), w in AUX_WEIGHTS.items()
                                    if row.get(f"rollout/{o}") is not None) if any(x is not None for x in terms) \
            else None
        rows.append(row)
    return rows


def fps_summary(rows: list[dict], first_update_key: str | None) -> dict:
    """Steady (after the first row with updates) and overall env steps/s."""
    if not rows:
        return {}
    # the reference logs only once updates have started: its first row is the warm-up one
    k = next((i for i, r in enumerate(rows) if (r.get(first_update_key) or 0) > 0), 0) if first_update_key else 0
    out = {"overall": rows[-1]["step"] / rows[-1]["time_s"] if rows[-1]["time_s"] > 0 else None,
           "last_step": rows[-1]["step"], "wall_s": rows[-1]["time_s"]}
    a, b = rows[k], rows[-1]
    out["steady"] = (b["step"] - a["step"]) / (b["time_s"] - a["time_s"]) if b["time_s"] > a["time_s"] else None
    return out


def at_step(rows: list[dict], key: str, step: float):
    vals = [(r["step"], r.get(key)) for r in rows if r["step"] <= step and r.get(key) is not None]
    return vals[-1][1] if vals else None


def fmt(x) -> str:
    if x is None:
        return "–"
    return f"{x:.4g}" if abs(x) < 1e5 else f"{x:.3e}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ref", type=Path)
    p.add_argument("--ours", type=Path)
    p.add_argument("--ours-json", type=Path)
    p.add_argument("--gpu", default="")
    p.add_argument("--ref-mode", default="", help="how the reference ran (e.g. compile=true), for the table")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--table", type=Path)
    args = p.parse_args()
    ref, ours = read_ref(args.ref), read_ours(args.ours)
    if not ref and not ours:
        raise SystemExit("neither log has rows")
    summary = json.loads(args.ours_json.read_text()) if args.ours_json and args.ours_json.exists() else {}

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 4
    nrows = math.ceil(len(PANELS) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(5.2 * cols, 3.4 * nrows), squeeze=False)
    style = {"ref": dict(color="tab:blue", label="reference"), "ours": dict(color="tab:orange", label="ufo")}
    for ax, (title, rkey, okey, note) in zip(axes.flat, PANELS, strict=False):
        for name, rows, key in (("ref", ref, rkey), ("ours", ours, okey)):
            if key is None or not rows:
                continue
            pts = [(r["step"], r[key]) for r in rows if r.get(key) is not None]
            if pts:
                ax.plot(*zip(*pts, strict=True), **style[name])
        for name, rows, key in zip(("ref", "ours"), (ref, ours), SECOND.get(title, (None, None)), strict=True):
            if key and rows:
                pts = [(r["step"], r[key]) for r in rows if r.get(key) is not None]
                if pts:
                    ax.plot(*zip(*pts, strict=True), linestyle="--", color=style[name]["color"], alpha=0.7)
        missing = [n for n, rows, key in (("reference", ref, rkey), ("ufo", ours, okey))
                   if key is None or not any(r.get(key) is not None for r in rows)]
        text = note if note else ""
        if missing and not note:
            text = f"not logged by {', '.join(missing)}"
        if text:
            ax.text(0.02, 0.98, textwrap.fill(text, 62), transform=ax.transAxes, fontsize=6.2, va="top",
                    color="dimgray", bbox=dict(facecolor="white", alpha=0.7, edgecolor="none", pad=1))
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("env steps", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(PANELS):]:
        ax.axis("off")
    from matplotlib.lines import Line2D

    fig.legend([Line2D([], [], **style["ref"]), Line2D([], [], **style["ours"])],
               [f"reference ({len(ref)} rows)", f"ufo ({len(ours)} rows)"], loc="upper right", fontsize=9)
    fig.suptitle(f"reference (Roboparty/UFO fb_cpr_aux) vs ufo FB, same data, sizes, schedule; {args.gpu}",
                 fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    plt.close(fig)

    fr, fo = fps_summary(ref, None), fps_summary(ours, "updates")
    common = min(fr.get("last_step", math.inf), fo.get("last_step", math.inf))
    if not math.isfinite(common):
        common = max(fr.get("last_step", 0), fo.get("last_step", 0))
    lines = [f"# Side by side: reference FB vs ufo FB ({args.gpu or 'device not given'})", "",
             f"ufo: {summary.get('device', '')} · {summary.get('backend', '')} · {summary.get('simulator', '')} · "
             f"torch {summary.get('torch', '')} · trainable params {summary.get('trainable_params', '–')}", "",
             f"reference: {args.ref_mode or 'mode not given'}", "",
             "| | reference | ufo | ufo / ref |", "|---|---|---|---|"]

    def line(name, a, b):
        ratio = b / a if a not in (None, 0) and b is not None else None
        lines.append(f"| {name} | {fmt(a)} | {fmt(b)} | {fmt(ratio)} |")

    line("FPS steady (env steps/s)", fr.get("steady"), fo.get("steady"))
    line("FPS overall (env steps/s)", fr.get("overall"), fo.get("overall"))
    line("env steps reached", fr.get("last_step"), fo.get("last_step"))
    line("loop wall time (s)", fr.get("wall_s"), fo.get("wall_s"))
    lines += ["", f"Values at the last common env step, {common:,.0f} (each system's last row at or before it):", "",
              "| quantity | reference | ufo | ufo / ref |", "|---|---|---|---|"]
    for title, rkey, okey, _ in PANELS:
        if rkey == "__fps":
            continue
        a = at_step(ref, rkey, common) if rkey else None
        b = at_step(ours, okey, common) if okey else None
        line(title, a, b)
    for title, (rkey, okey) in SECOND.items():
        a = at_step(ref, rkey, common) if rkey else None
        b = at_step(ours, okey, common) if okey else None
        line(f"{title} (dashed: {rkey or '–'} / {okey or '–'})", a, b)
    lines += ["", "Not logged: " + "; ".join(f"{t}: {n}" for t, r, o, n in PANELS if (r is None or o is None) and n)]
    text = "\n".join(lines) + "\n"
    if args.table:
        args.table.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
