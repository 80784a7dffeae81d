#!/usr/bin/env bash
# Reference (Roboparty/UFO fb preset = FB-CPR-aux) and ufo's FB, one after the other on one GPU machine, with the
# same data (LAFAN1 G1, the same CSV files), network sizes, schedule and simulator (MuJoCo-Warp for both), each for
# ENV_STEPS env steps or a wall-clock cap, whichever comes first; then benchmarks/side_by_side_plot.py draws both.
#   PART=ref|ours|both|plot ENV_STEPS=N bash benchmarks/side_by_side.sh        (from the project root, GPU machine)
# Needs: for the reference, benchmarks/reference_payload.sh's setup.sh (/tmp/refsite, /tmp/ufo-ref-gpu); for ours,
# ../shared/tools/gpu-payload's setup.sh (/tmp/site), then benchmarks/gpu_env.sh is sourced here.
# Both sides, as in benchmarks/short_budget.sh: 1024 worlds, 16 updates of batch 1024 per 1024 transitions after
# 10,240 seed transitions, 5.12 M replay, z every 100 steps; F, both critics and the actor residual
# HIDDEN (1024) wide and DEPTH (2) deep with 2-deep input embeddings; B 256, discriminator 1024 x 3 (both presets'
# own); no tracking evaluation or prioritization during training (the reference's --disable-eval-prioritization,
# ours train.eval_every=0); one metric row every LOG_EVERY (10,240) env steps; no checkpoint before the end.
# Each system runs its own fast path: the reference torch.compile (its single-GPU default, REF_COMPILE=true,
# mode reduce-overhead) in float32/TF32, ours CUDA graphs in bfloat16 (short_budget's); say so when quoting FPS.
# REF_EAGER (default sample_mixed_z) leaves those reference methods uncompiled: sample_mixed_z's fullgraph compile
# failed here in inductor (torch 2.13, CPU; the rest compiled and trained); REF_EAGER= compiles all, as the
# reference does. A compiled reference run that dies before its first row is retried once with compile=false in
# the time left (ref_mode.txt and the table say which ran).
# The reference gets its sizes and log interval through its payload's sitecustomize (UFO_REF_AGENT_SET,
# UFO_REF_RUNTIME_SET), which also adds ufo/root_height and ufo/dof_at_soft_limit_frac to its train_log.txt.
# Logs persist in $WORK (/tmp/side_by_side, on the warm machine) so that PART=ref and PART=ours can be separate
# calls; every call copies what exists to $OUT (at most 8 files come back): ref_train_log.csv, ref_stdout.log,
# ours_train.json, ours_metrics.csv, ours_stdout.log, side_by_side.png, side_by_side.md.
# Caps: REF_SECONDS (whole reference process: imports, warp and torch.compile, motion loading included; then
# SIGINT, its CSV rows are already on disk), OURS_SECONDS (ours' training loop, train.max_seconds; its build
# and warp compilation come on top, bounded by OURS_SECONDS + 240).
set -uo pipefail
PART=${PART:-both}
ENV_STEPS=${ENV_STEPS:-1024000}
NUM_ENVS=${NUM_ENVS:-1024}
HIDDEN=${HIDDEN:-1024}
DEPTH=${DEPTH:-2}
LOG_EVERY=${LOG_EVERY:-10240}
REF_SECONDS=${REF_SECONDS:-420}   # leaves room for the payload's setup.sh in the same 10-minute call
OURS_SECONDS=${OURS_SECONDS:-330}
REF_COMPILE=${REF_COMPILE:-true}
REF_EAGER=${REF_EAGER-sample_mixed_z}  # agent methods left uncompiled when REF_COMPILE=true (sitecustomize's UFO_REF_EAGER)
# the schedule (both sides; the paper's by default; smaller only for a check on the CPU)
SEED_STEPS=${SEED_STEPS:-10240}
UPDATE_EVERY=${UPDATE_EVERY:-1024}
NUM_UPDATES=${NUM_UPDATES:-16}
BATCH=${BATCH:-1024}
BUFFER=${BUFFER:-5120000}
BACKEND=${BACKEND:-mujoco-warp}  # ours (the reference always steps MuJoCo-Warp through mjlab)
OURS_ENV=${OURS_ENV:-gpu}        # gpu: source benchmarks/gpu_env.sh; current: use the environment as it is
SEED=${SEED:-4728}
WORK=${WORK:-/tmp/side_by_side}
R=${REF_ROOT:-/tmp/ufo-ref-gpu}
REF_SITE=${REF_SITE:-/tmp/refsite}
OUT=${OUT:-$WORK/out}
root=$(pwd)
mkdir -p "$WORK" "$OUT"
case $PART in ref|ours|both|plot) ;; *) echo "PART is ref, ours, both or plot, not '$PART'" >&2; exit 2 ;; esac
[ $((ENV_STEPS % LOG_EVERY)) -eq 0 ] || { echo "ENV_STEPS must be a multiple of LOG_EVERY ($LOG_EVERY)" >&2; exit 2; }
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader \
  > "$WORK/gpu_$PART.txt" 2>&1

run_ref() {  # run_ref COMPILE EAGER SECONDS LOG: the reference's training, stopped by SIGINT at SECONDS
  (cd "$R/src" && env PYTHONPATH="$REF_SITE:$R/src" UFO_CACHE_DIR="$R/cache" WARP_CACHE_PATH=/tmp/warpcache-ref \
     PYTHONUNBUFFERED=1 PYTHONWARNINGS=ignore MJLAB_WARP_QUIET=1 NCCL_NVLS_ENABLE=0 \
     UFO_REF_AGENT_SET="${nets#;};model.archi.actor.embedding_layers=2;train.batch_size=$BATCH;compile=$1" \
     UFO_REF_EAGER="$2" UFO_REF_RUNTIME_SET="log_every_updates=$LOG_EVERY;num_seed_steps=$SEED_STEPS;update_agent_every=$UPDATE_EVERY" \
     timeout -s INT -k 30 "$3" python3 -m humanoidverse.train --agent fb --work-dir "$WORK/ref_run" \
       --data-path "$pkl" --num-envs "$NUM_ENVS" --num-env-steps "$ENV_STEPS" --buffer-size "$BUFFER" \
       --num-agent-updates "$NUM_UPDATES" \
       --checkpoint-every-steps $((ENV_STEPS * 10)) --disable-eval-prioritization --seed "$SEED") > "$4" 2>&1
}

if [ "$PART" = ref ] || [ "$PART" = both ]; then
  pkl=$R/src/cache/motion_data/lafan1_g1/lafan1_g1_train_near10s_ufo.pkl
  [ -f "$pkl" ] || { echo "no $pkl: run the reference payload's setup.sh on this machine first" >&2; exit 3; }
  nets=""
  for n in f critic aux_critic actor; do nets="$nets;model.archi.$n.hidden_dim=$HIDDEN;model.archi.$n.hidden_layers=$DEPTH"; done
  rm -rf "$WORK/ref_run" "$WORK/ref_train_log.csv"
  mode="compile=$REF_COMPILE${REF_EAGER:+, eager: $REF_EAGER}"
  echo "== reference: $ENV_STEPS env steps or ${REF_SECONDS}s, $NUM_ENVS envs, nets ${HIDDEN}x$DEPTH, $mode"
  t0=$SECONDS
  run_ref "$REF_COMPILE" "$REF_EAGER" "$REF_SECONDS" "$WORK/ref_stdout.log"
  rc=$?
  left=$((REF_SECONDS - (SECONDS - t0)))
  # A compiled run that dies before its first row (e.g. an inductor error) is retried once in eager mode with the
  # time left, so that the call still yields a reference curve; the table then says so.
  if [ "$REF_COMPILE" = true ] && [ $rc -ne 0 ] && [ $rc -ne 124 ] && [ $rc -ne 130 ] \
     && [ ! -s "$WORK/ref_run/train_log.txt" ] && [ $left -gt 180 ]; then
    echo "reference exit $rc without a row: retrying with compile=false for ${left}s"
    grep -E "Error|error:" "$WORK/ref_stdout.log" | tail -n 3 | cut -c1-300
    mv "$WORK/ref_stdout.log" "$WORK/ref_stdout_compiled_failed.log"
    rm -rf "$WORK/ref_run"
    mode="compile=false (the compiled run failed: ref_stdout_compiled_failed.log)"
    run_ref false "" "$left" "$WORK/ref_stdout.log"
    rc=$?
  fi
  echo "$mode" > "$WORK/ref_mode.txt"
  echo "reference exit $rc (124/130: stopped at its cap); last lines:"
  grep -E "^\[ufo-ref\] (params|eager)|^\[INFO\] UFO train|Traceback|Error" "$WORK/ref_stdout.log" | cut -c1-400 | head -n 8
  tail -n 3 "$WORK/ref_stdout.log" | cut -c1-300
  [ -f "$WORK/ref_run/train_log.txt" ] && cp "$WORK/ref_run/train_log.txt" "$WORK/ref_train_log.csv"
fi

if [ "$PART" = ours ] || [ "$PART" = both ]; then
  [ "$OURS_ENV" = gpu ] && . benchmarks/gpu_env.sh
  [ -d "${LAFAN:-}" ] || LAFAN=$R/data/lafan1_g1  # the very files the reference's pkl was built from
  sets=(--set train.tensorboard=false --set "env.backend=$BACKEND" --set train.precision=bfloat16
        --set train.eval_every=0 --set "train.log_every=$LOG_EVERY" --set "env.num_envs=$NUM_ENVS"
        --set "train.num_updates=$NUM_UPDATES" --set "train.update_every=$UPDATE_EVERY"
        --set "train.seed_steps=$SEED_STEPS" --set "train.buffer_size=$BUFFER" --set "agent.batch_size=$BATCH"
        --set "train.seed=$SEED")
  for n in forward critic aux_critic actor; do
    sets+=(--set "agent.$n.hidden=$HIDDEN" --set "agent.$n.depth=$DEPTH" --set "agent.$n.embed_depth=2")
  done
  rm -rf "$WORK/ours_run"
  echo "== ours: $ENV_STEPS env steps or ${OURS_SECONDS}s of training, $NUM_ENVS envs, nets ${HIDDEN}x$DEPTH"
  PYTHONUNBUFFERED=1 timeout -s INT -k 30 $((OURS_SECONDS + 240)) python3 benchmarks/train_run.py --algo fb \
    --preset paper --lafan "$LAFAN" --env-steps "$ENV_STEPS" --seconds "$OURS_SECONDS" --run-dir "$WORK/ours_run" \
    --out "$WORK/ours_train.json" "${sets[@]}" > "$WORK/ours_stdout.log" 2>&1
  echo "ours exit $?; last lines:"
  grep -E '"(trainable_params|env_steps_per_s|device|backend|simulator)"|Traceback|Error' "$WORK/ours_stdout.log" | head -n 8
  [ -f "$WORK/ours_run/metrics.csv" ] && cp "$WORK/ours_run/metrics.csv" "$WORK/ours_metrics.csv"
fi

if [ -f "$WORK/ref_train_log.csv" ] || [ -f "$WORK/ours_metrics.csv" ]; then
  python3 "$root/benchmarks/side_by_side_plot.py" --ref "$WORK/ref_train_log.csv" --ours "$WORK/ours_metrics.csv" \
    --ours-json "$WORK/ours_train.json" --gpu "$(cat "$WORK"/gpu_*.txt 2>/dev/null | sort -u | paste -sd ';')" \
    --ref-mode "$(cat "$WORK/ref_mode.txt" 2>/dev/null)" \
    --out "$WORK/side_by_side.png" --table "$WORK/side_by_side.md" || echo "plot failed"
fi
for f in ref_train_log.csv ref_stdout.log ref_stdout_compiled_failed.log ours_train.json ours_metrics.csv ours_stdout.log side_by_side.png side_by_side.md; do
  [ -f "$WORK/$f" ] && cp "$WORK/$f" "$OUT/"
done

exit 0
