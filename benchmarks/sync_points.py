"""Where the learner's host code waits for the GPU: one replay/expert draw and one trainer iteration of an agent
run under torch.cuda.set_sync_debug_mode("warn"), every synchronising call printed with the line that made it.

  python benchmarks/sync_points.py --algo fb --preset tiny --lafan DIR [--set k=v]
"""

from __future__ import annotations

import sys
import traceback
import warnings
from collections import Counter
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from train_throughput import build, fill_seed_phase, run_arguments


def main() -> None:
    p = run_arguments(__doc__, preset="tiny", num_envs=64, backend="mujoco")
    p.add_argument("--run-dir", type=Path, default=Path("/tmp/ufo-sync"))
    p.add_argument("--set", dest="sets", action="append", default=[])
    args = p.parse_args()
    args.dist = None
    trainer = build(args, "graphs-fp32", run_dir=args.run_dir)
    fill_seed_phase(trainer)
    trainer.iterate()
    torch.cuda.synchronize()
    seen: Counter[str] = Counter()

    def record(message, category, filename, lineno, file=None, line=None):
        frames = [f for f in traceback.extract_stack()[:-1] if "ufo" in f.filename and "sync_points" not in f.filename]
        where = " <- ".join(f"{Path(f.filename).name}:{f.lineno} {f.line}" for f in reversed(frames[-3:]))
        seen[f"{str(message)[:60]} | {where}"] += 1

    warnings.showwarning = record
    warnings.simplefilter("always")
    for label, fn in (("draw", lambda: trainer.agent._draw(trainer.replay)), ("iteration", trainer.iterate)):
        seen.clear()
        torch.cuda.set_sync_debug_mode("warn")
        fn()
        torch.cuda.set_sync_debug_mode("default")
        torch.cuda.synchronize()
        print(f"## {label}: {sum(seen.values())} synchronising calls")
        for where, count in seen.most_common():
            print(f"{count:4d}  {where}")


if __name__ == "__main__":
    main()
