#!/usr/bin/env bash
# The learner's speed on one GPU, in stages that each fit one device call (run from the project root on the GPU
# machine, after the lite payload: see benchmarks/gpu_payload_lite.sh). Results go to $OUT.
#   STAGE=profile ALGO=fb    benchmarks/learner_profile.py: kernels, phases, GEMMs, host split of the compiled step
#   STAGE=speed   ALGO=fb    benchmarks/train_throughput.py: the eager float32 baseline and MODES in one process,
#                            with the numerics check of every mode against the eager learner
# Knobs: PRESET (paper), NUM_ENVS (1024), MODES (eager-fp32,graphs-bf16-compiled), SECONDS (10), SETS (--set ...).
set -euo pipefail
[ -d /tmp/site ] || bash .gpu-lite/setup.sh
. benchmarks/gpu_env.sh
algo=${ALGO:-fb} preset=${PRESET:-paper} envs=${NUM_ENVS:-1024}
common=(--algo "$algo" --preset "$preset" --num-envs "$envs" --lafan "$LAFAN" --backend mujoco)
case "${STAGE:?STAGE=profile|speed}" in
  profile) python3 benchmarks/learner_profile.py "${common[@]}" --out "$OUT/${algo}_${preset}_profile.json" ${SETS:-} ;;
  speed) python3 benchmarks/train_throughput.py "${common[@]}" --seconds "${SECONDS_PER_MODE:-10}" \
           --modes "${MODES:-eager-fp32,graphs-bf16-compiled}" --out "$OUT/${algo}_${preset}_throughput.json" ${SETS:-} ;;
  *) echo "STAGE must be profile or speed" >&2; exit 2 ;;
esac
