#!/usr/bin/env bash
# One training run longer than the GPU machine's 10-minute command: each call trains for SECONDS, writes a full
# checkpoint (networks, optimizers, replay, normalisers, counters, random streams) to the machine's local disk
# and stops; the next call on the same warm machine resumes it exactly (`ufo train --resume`). The last call
# scores it with `ufo eval` beside the untrained and default-pose baselines.
#   STAGE=start  bash benchmarks/chained_run.sh ALGO SECONDS OUT_DIR [--set KEY=VALUE ...]   a new run
#   STAGE=resume bash benchmarks/chained_run.sh ALGO SECONDS OUT_DIR                        SECONDS more
#   STAGE=eval   bash benchmarks/chained_run.sh ALGO SECONDS OUT_DIR                        score it (SECONDS unused)
# (after `. benchmarks/gpu_env.sh`). The run lives in /tmp/ufo-chain-ALGO; every stage copies metrics.csv,
# learning_curves.png and the run report into OUT_DIR, so each call brings back the curves so far.
# Networks and schedule: the paper preset unshrunk (PRESET=tiny for a CPU check of the script), the learner's
# fast path (CUDA graphs, bfloat16 hidden layers), worlds on MuJoCo's CPU backend (all cores: the learner is
# the bottleneck by far at 16 updates per 1024 transitions, and warp's first-call compilation would cost every
# stage); the in-training evaluation every EVAL_EVERY transitions (default 262144) on EVAL_SEGMENTS 10 s segments (default 256), first at step 0.
set -euo pipefail
algo=$1 seconds=$2 out=$3
shift 3
run=/tmp/ufo-chain-$algo
mkdir -p "$out"
stage=${STAGE:-start}
collect() {
  for f in metrics.csv learning_curves.png report.md config.yaml; do
    [ -f "$run/$f" ] && cp "$run/$f" "$out/${algo}_$f"
  done
  return 0
}
case $stage in
  start)
    rm -rf "$run"
    python3 benchmarks/train_run.py --algo "$algo" --preset "${PRESET:-paper}" --lafan "$LAFAN" --test-data "$G1_MOVES" \
      --env-steps 102400000 --seconds "$seconds" --run-dir "$run" --out "$out/${algo}_start.json" \
      --set train.tensorboard=false --set env.backend=mujoco --set train.precision=bfloat16 \
      --set train.checkpoint_buffer=true --set train.keep_checkpoints=1 \
      --set "train.eval_every=${EVAL_EVERY:-262144}" --set "train.eval_segments=${EVAL_SEGMENTS:-256}" "$@" \
      | tail -n 40
    ;;
  resume)
    [ -d "$run/checkpoints" ] || { echo "no run in $run: STAGE=start first, on this warm machine" >&2; exit 2; }
    python3 -m ufo_core train --resume "$run" --set "train.max_seconds=$seconds" | tail -n 40
    ;;
  eval)
    [ -d "$run/checkpoints" ] || { echo "no run in $run: STAGE=start first, on this warm machine" >&2; exit 2; }
    python3 -m ufo_core eval "$run" --out "$out/${algo}_eval" --suite "${SUITE:-tracking}" --videos "${VIDEOS:-0}" \
      --backend mujoco
    tar -czf "$out/${algo}_eval.tar.gz" -C "$out" "${algo}_eval" && rm -rf "${out:?}/${algo}_eval"
    ;;
  *) echo "STAGE is start, resume or eval, not '$stage'" >&2; exit 2 ;;
esac
collect
du -sh "$run/checkpoints" 2>/dev/null || true
