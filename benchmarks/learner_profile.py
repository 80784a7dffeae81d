"""Benchmark: where the time of one learner update goes, on the GPU, to the kernel.

  python benchmarks/learner_profile.py --algo fb --preset paper --num-envs 1024 --lafan DIR --backend mujoco \\
      --out result.json [--mode graphs-bf16-compiled] [--updates 4] [--set k=v]

Four tables, written as Markdown next to the JSON (`<out>.md`):

1. **Kernels of the recorded update.** N CUDA-graph replays under torch.profiler: every kernel by category
   (GEMM, fused Triton chains, Adam, Polyak, casts, reductions, ...) and the top kernels by time. Their sum is
   the GPU time of an update; it is set beside the same replays timed with CUDA events, so nothing is left out.
2. **Phases.** The same compiled step run once without the graph (the same kernels, launched from Python), every
   kernel attributed through the profiler ranges the learner opens ("ufo/backward:<groups>",
   "ufo/adam:<group>", "ufo/polyak", "ufo/fb_targets"): the forward pass of each loss (the kernels launched
   between two optimizer steps), its backward pass, each group's Adam, the target networks' forwards and the
   Polyak averages.
3. **GEMMs.** Every matmul kernel of that step with the op that launched it and its shapes, its achieved
   TFLOP/s, and whether it is a Hopper (sm90) kernel; then each dense-layer shape of the networks timed alone,
   forward and backward in bfloat16: the plain batched matmul against the padded one the layers run on CUDA
   where a width is not a multiple of 8 (`ufo_core.nn.layers.aligned_baddbmm`).
4. **The host.** One trainer iteration split: collection (acting, simulation, replay writes), each update's
   draw (replay indexing, Python) and graph launch, and the wait for the GPU at the end.
"""

from __future__ import annotations

import json
import re
import sys
import time
from collections import defaultdict
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from train_throughput import build, fill_seed_phase, matmul_peak, run_arguments

from ufo_core.nn.layers import ALIGN, DenseParallel, aligned_baddbmm
from ufo_core.versions import simulator_line

CATEGORIES = (  # first match wins; lower-case kernel names
    ("GEMM", r"gemm|cutlass|xmma|nvjet|cublas|s1688|s16816|wgmma"),
    ("Adam", r"adam"),
    ("Polyak (lerp)", r"lerp"),
    ("Triton: LayerNorm / Mish chains", r"triton.*(layer_norm|mish|softplus|tanh|rsqrt|var_mean)"),
    ("Triton: other fused", r"triton"),
    ("casts and copies", r"copy|convert|cast|to_copy|cat_|catarray"),
    ("reductions", r"reduce|norm|sum|mean"),
    ("random numbers", r"philox|random|normal|uniform|distribution"),
    ("memset / memcpy", r"memset|memcpy"),
    ("elementwise (eager)", r"elementwise|vectorized|unrolled"),
)


def category(kernel: str) -> str:
    name = kernel.lower()
    return next((label for label, pattern in CATEGORIES if re.search(pattern, name)), "other")


def main() -> None:
    p = run_arguments(__doc__, backend="mujoco")
    p.add_argument("--mode", default="graphs-bf16-compiled")
    p.add_argument("--updates", type=int, default=4, help="graph replays profiled")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--run-dir", type=Path, default=Path("/tmp/ufo-profile"))
    p.add_argument("--set", dest="sets", action="append", default=[])
    args = p.parse_args()
    args.dist = None
    if not torch.cuda.is_available():
        raise SystemExit("learner_profile.py profiles GPU kernels: run it on a machine with CUDA")
    trainer = build(args, args.mode, run_dir=args.run_dir)
    fill_seed_phase(trainer)
    for _ in range(2):  # warm-up and capture, as in the throughput benchmark
        trainer.iterate()
    torch.cuda.synchronize()
    result = {"what": f"{args.algo} {args.preset}, {args.num_envs} worlds, mode {args.mode}",
              "device": torch.cuda.get_device_name(), "torch": torch.__version__, "simulator": simulator_line(),
              "overrides": args.sets, "matmul_peak_tflops": matmul_peak()}
    stages = (("graph", lambda: graph_kernels(trainer.agent, trainer.replay, args.updates)),
              ("phases", lambda: phases(trainer.agent, trainer.replay)),
              ("dense_layers", lambda: dense_layer_gemms(trainer.agent, trainer.replay)),
              ("host", lambda: host_split(trainer)))
    for name, stage in stages:  # written after each stage: a call cut short still brings back what it measured
        result[name] = stage()
        if name == "phases":
            result["phases"], result["gemms"] = result["phases"]
        args.out.write_text(json.dumps(result, indent=2))
        args.out.with_suffix(".md").write_text(markdown(result))
    print(markdown(result), flush=True)


def _profiled(fn, *, shapes: bool = False):
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA], record_shapes=shapes) as prof:
        fn()
        torch.cuda.synchronize()
    return prof.events()


def _device_kernels(events) -> list[tuple[str, float]]:
    from torch.autograd import DeviceType

    # the learner's profiler ranges also appear on the device's timeline, as spans over their kernels: not kernels
    return [(e.name, e.time_range.end - e.time_range.start) for e in events
            if e.device_type == DeviceType.CUDA and not e.name.startswith("ufo/")]


def graph_kernels(agent, replay, updates: int) -> dict:
    """Kernel time of `updates` recorded updates by category (µs per update), against CUDA-event timing."""
    inputs = [agent._draw(replay) for _ in range(updates)]
    events = _profiled(lambda: [agent._learner(x, key) for x, key in inputs])
    kernels = _device_kernels(events)
    by_category, by_kernel = defaultdict(float), defaultdict(lambda: [0, 0.0])
    for name, us in kernels:
        by_category[category(name)] += us / updates
        by_kernel[name][0] += 1
        by_kernel[name][1] += us / updates
    start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
    start.record()
    for x, key in inputs:
        agent._learner(x, key)
    end.record()
    end.synchronize()
    top = sorted(by_kernel.items(), key=lambda kv: -kv[1][1])[:25]
    return {"updates": updates, "kernels_per_update": len(kernels) / updates,
            "kernel_us_per_update": round(sum(by_category.values()), 1),
            "event_us_per_update": round(1e3 * start.elapsed_time(end) / updates, 1),
            "by_category_us": {k: round(v, 1) for k, v in sorted(by_category.items(), key=lambda kv: -kv[1])},
            "top_kernels": [{"kernel": k[:160], "category": category(k), "calls_per_update": c / updates,
                             "us_per_update": round(us, 1)} for k, (c, us) in top]}


def _phase_of(t: float, ranges: list[tuple[str, float, float]], backwards: list[tuple[str, float, float]]) -> str:
    """The innermost learner range around launch time `t`; a kernel outside all of them belongs to the forward
    pass of the next optimizer step's loss."""
    inner = None
    for name, start, end in ranges:
        if start <= t <= end and (inner is None or start >= inner[1]):
            inner = (name, start, end)
    if inner is not None:
        kind, _, groups = inner[0][len("ufo/"):].partition(":")
        return {"backward": f"{groups} | backward pass", "adam": f"{groups} | Adam"}.get(kind, kind)
    following = next((name for name, start, _ in backwards if start > t), None)
    return f"{following.partition(':')[2]} | forward pass" if following else "after the last step"


def _gemm_flops(op: str, shapes: list) -> float | None:
    """FLOPs of one matmul launch from its recorded input shapes: (self, batch1, batch2, ...) for baddbmm and
    addmm, whose `self` is the added term and whose `out`, when given, is recorded last; (a, b) for bmm and mm."""
    operands = {"aten::bmm": (0, 1), "aten::mm": (0, 1), "aten::baddbmm": (1, 2), "aten::addmm": (1, 2)}.get(op)
    if operands is None or len(shapes) <= operands[1]:
        return None
    a, b = shapes[operands[0]], shapes[operands[1]]
    if len(a) != len(b) or len(a) not in (2, 3):
        return None
    batch = a[0] if len(a) == 3 else 1
    return 2.0 * batch * a[-2] * a[-1] * b[-1]


def phases(agent, replay) -> tuple[dict, list[dict]]:
    """One compiled step without the graph: µs of kernels per phase, and every GEMM launch with its shapes."""
    from torch.autograd import DeviceType

    x, key = agent._draw(replay)
    enabled, agent._learner.enabled = agent._learner.enabled, False
    try:
        agent._learner(x, key)  # the eager path's own first call (library workspaces) outside the profile
        torch.cuda.synchronize()
        events = _profiled(lambda: agent._learner(x, key), shapes=True)
    finally:
        agent._learner.enabled = enabled
    ranges = sorted(((e.name, e.time_range.start, e.time_range.end) for e in events if e.name.startswith("ufo/")),
                    key=lambda r: r[1])
    backwards = [r for r in ranges if r[0].startswith("ufo/backward:")]
    totals, gemms = defaultdict(float), defaultdict(lambda: [0, 0.0, None])
    attributed = 0.0
    for e in events:
        if e.device_type != DeviceType.CPU or not e.kernels:
            continue
        phase = _phase_of(e.time_range.start, ranges, backwards)
        for k in e.kernels:
            totals[phase] += k.duration
            attributed += k.duration
            if category(k.name) == "GEMM":
                shapes = [list(s) for s in (e.input_shapes or [])]
                row = gemms[(e.name, json.dumps(shapes), k.name)]
                row[0] += 1
                row[1] += k.duration
                row[2] = _gemm_flops(e.name, shapes)
    device_total = sum(us for _, us in _device_kernels(events))
    table = {"kernel_us_attributed": round(attributed, 1), "kernel_us_on_device": round(device_total, 1),
             "by_phase_us": {k: round(v, 1) for k, v in sorted(totals.items(), key=lambda kv: -kv[1])}}
    gemm_rows = [{"op": op, "shapes": json.loads(shapes), "kernel": kernel[:160], "calls": calls,
                  "us": round(us, 1), "hopper": "sm90" in kernel.lower() or "nvjet" in kernel.lower(),
                  "tflops": round(flops * calls / us / 1e6, 1) if flops else None}
                 for (op, shapes, kernel), (calls, us, flops) in sorted(gemms.items(), key=lambda kv: -kv[1][1])]
    return table, gemm_rows


def dense_layer_gemms(agent, replay) -> list[dict]:
    """Each (members, batch, in, out) dense-layer shape of one update, timed alone in bfloat16 (forward and
    backward, 20 replays of a recorded graph): plain against padded to aligned widths."""
    seen: dict[tuple, int] = defaultdict(int)

    def hook(module: DenseParallel, inputs, _output) -> None:
        x = inputs[0]
        batch = x.shape[-2]
        seen[(module.n, batch, module.in_dim, module.out_dim, x.dim() == 2)] += 1

    handles = [m.register_forward_hook(hook) for m in agent.nets.modules() if isinstance(m, DenseParallel)]
    try:  # `_learn` itself, outside `compiled_calls()`: the eager networks, whose module hooks run
        agent._learn(agent._draw(replay)[0])
    finally:
        for h in handles:
            h.remove()
    torch.cuda.synchronize()
    shapes = sorted(seen.items(), key=lambda kv: -kv[0][0] * kv[0][1] * kv[0][2] * kv[0][3])
    return [_dense_shape(*shape) | {"calls_per_update": calls} for shape, calls in shapes]


def _dense_shape(n: int, batch: int, d_in: int, d_out: int, shared: bool) -> dict:
    """One dense-layer shape, forward and backward in bfloat16: the plain batched matmul against the padded one
    the layer runs on CUDA where a width is not a multiple of 8 (`aligned_baddbmm`), with their GEMM kernels."""
    flops = 3 * 2.0 * n * batch * d_in * d_out  # forward + two backward GEMMs
    dev, bf = "cuda", torch.bfloat16
    w = torch.randn(n, d_in, d_out, device=dev, dtype=bf, requires_grad=True)
    bias = torch.zeros(n, 1, d_out, device=dev, dtype=bf, requires_grad=True)
    x = (torch.randn(batch, d_in, device=dev, dtype=bf).unsqueeze(0).expand(n, -1, -1) if shared
         else torch.randn(n, batch, d_in, device=dev, dtype=bf)).requires_grad_(True)

    row = {"members": n, "batch": batch, "in": d_in, "out": d_out, "shared_input": shared}
    variants = [("plain", torch.baddbmm)]
    if d_in % ALIGN or d_out % ALIGN:
        variants.append(("aligned", aligned_baddbmm))
    for label, op in variants:
        fn = lambda op=op: op(bias, x, w).sum().backward()  # noqa: E731
        us, graphed = _time_us(fn)
        kernels = sorted({k for k, _ in _device_kernels(_profiled(fn)) if category(k) == "GEMM"})
        row[label] = {"us": round(us, 1), "tflops": round(flops / us / 1e6, 1), "gpu_time": graphed,
                      "kernels": [k[:120] for k in kernels]}
    return row


def _time_us(fn, reps: int = 20) -> tuple[float, bool]:
    """µs per call of `fn`, and whether that is GPU time: `fn` is recorded once as a CUDA graph and the replays are
    timed, so Python's launches (≈ 0.5 ms for a layer's forward and backward, more than its kernels) do not count.
    If the capture fails, the eager calls are timed instead (False: launch-bound figures)."""
    side = torch.cuda.Stream()
    side.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(side):  # warm-up off the default stream, as graph capture needs
        for _ in range(3):
            fn()
    torch.cuda.current_stream().wait_stream(side)
    run, graphed = fn, True
    try:
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            fn()
        run = graph.replay
    except RuntimeError:
        graphed = False
    start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
    start.record()
    for _ in range(reps):
        run()
    end.record()
    end.synchronize()
    return 1e3 * start.elapsed_time(end) / reps, graphed


def host_split(trainer, iterations: int = 3) -> dict:
    """Wall time of trainer iterations split into collection, the updates' draws and launches (host), and the
    wait for the GPU after the last launch; each part after a synchronisation, so they add up. Then the
    trainer's own iteration (`Trainer.iterate`), which overlaps collection with the updates when configured."""
    agent, sums = trainer.agent, defaultdict(float)
    updates = 0
    for _ in range(iterations):
        torch.cuda.synchronize()
        t0 = time.perf_counter()
        trainer._collect(trainer._act())
        torch.cuda.synchronize()
        t1 = time.perf_counter()
        sums["collect_ms"] += 1e3 * (t1 - t0)
        rounds = trainer.cfg.train.num_updates * max(1, trainer.env.num_envs // trainer.cfg.train.update_every)
        for _ in range(rounds):
            a = time.perf_counter()
            x, key = agent._draw(trainer.replay)
            b = time.perf_counter()
            agent._learner(x, key)
            if agent._fresh_latents is not None:
                agent.z_buffer.add(agent._fresh_latents)
            sums["draw_ms"] += 1e3 * (b - a)
            sums["launch_ms"] += 1e3 * (time.perf_counter() - b)
        updates += rounds
        c = time.perf_counter()
        torch.cuda.synchronize()
        sums["gpu_wait_ms"] += 1e3 * (time.perf_counter() - c)
        sums["iteration_ms"] += 1e3 * (time.perf_counter() - t0)
    torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(iterations):  # the trainer's own iteration (overlapped collection if configured)
        trainer.iterate()
    torch.cuda.synchronize()
    sums["trainer_iteration_ms"] = 1e3 * (time.perf_counter() - t0)
    per_iteration = {k: round(v / iterations, 2) for k, v in sums.items()}
    return per_iteration | {"updates_per_iteration": updates // iterations,
                            "ms_per_update": round(sums["iteration_ms"] / updates, 2)}


def markdown(r: dict) -> str:
    head = [f"# Learner profile: {r['what']}", "",
            f"{r['device']}, torch {r['torch']}, {r['simulator']}; matmul peak {r['matmul_peak_tflops']} TFLOP/s.", ""]
    if "host" not in r:
        return "\n".join([*head, "(incomplete: the stages measured so far are in the JSON)"]) + "\n"
    g, ph, host = r["graph"], r["phases"], r["host"]
    lines = [*head, f"## 1. Kernels of one recorded update ({g['updates']} replays profiled)", "",
             f"Kernel time {g['kernel_us_per_update'] / 1e3:.2f} ms per update against "
             f"{g['event_us_per_update'] / 1e3:.2f} ms by CUDA events; "
             f"{g['kernels_per_update']:.0f} kernels per update.",
             "",
             "| category | ms per update | share |", "|---|---|---|"]
    total = max(g["kernel_us_per_update"], 1e-9)
    lines += [f"| {k} | {v / 1e3:.2f} | {100 * v / total:.1f} % |" for k, v in g["by_category_us"].items()]
    lines += ["", "| kernel | category | calls | ms |", "|---|---|---|---|"]
    lines += [f"| `{k['kernel'][:90]}` | {k['category']} | {k['calls_per_update']:.0f} |"
              f" {k['us_per_update'] / 1e3:.3f} |" for k in g["top_kernels"]]
    lines += ["", "## 2. Phases of one update (compiled, without the graph)", "",
              f"{ph['kernel_us_attributed'] / 1e3:.2f} ms of kernels attributed of "
              f"{ph['kernel_us_on_device'] / 1e3:.2f} ms on the device.", "",
              "| loss (optimizer groups) · phase | ms |", "|---|---|"]
    lines += [f"| {k} | {v / 1e3:.2f} |" for k, v in ph["by_phase_us"].items()]
    lines += ["", "## 3. GEMMs", "", "| op | shapes | kernel | calls | ms | TFLOP/s | sm90 |",
              "|---|---|---|---|---|---|---|"]
    lines += [f"| {x['op']} | {x['shapes']} | `{x['kernel'][:70]}` | {x['calls']} | {x['us'] / 1e3:.3f} |"
              f" {x['tflops']} | {'yes' if x['hopper'] else '**no**'} |" for x in r["gemms"][:40]]
    lines += ["", "Dense-layer shapes alone (bfloat16, forward + backward):", "",
              "| members × batch × in → out | calls | plain µs (TFLOP/s) | plain kernels | padded µs (TFLOP/s) |"
              " padded kernels |", "|---|---|---|---|---|---|"]
    def timed(v: dict | None) -> str:
        if not v:
            return "– | "
        bound = "" if v.get("gpu_time", True) else ", launch-bound"
        return f"{v['us']} ({v['tflops']}{bound}) | {', '.join(v['kernels'])[:90]}"

    for d in r["dense_layers"]:
        lines.append(f"| {d['members']} × {d['batch']} × {d['in']} → {d['out']} | {d['calls_per_update']} |"
                     f" {timed(d['plain'])} | {timed(d.get('aligned'))} |")
    lines += ["", "## 4. The host, per trainer iteration", "", "| part | ms |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in host.items()]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
