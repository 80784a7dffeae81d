#!/usr/bin/env bash
# Train one agent on LAFAN1 G1 for a fixed wall-clock budget on the GPU, then score it with `ufo eval` on the
# LAFAN1 clips (train split) and g1_moves (test split), with the untrained and default-pose baselines.
# The same budget and network overrides for every algorithm, so their reports compare.
#   bash benchmarks/short_budget.sh ALGO SECONDS OUT_DIR [--set KEY=VALUE ...]   (after `. benchmarks/gpu_env.sh`)
# Extra --set options go to training after the script's own (e.g. --set train.buffer_size=200000 on a small host).
# STAGE=train or STAGE=eval runs one half, so that a budget near a call's 10-minute limit trains in one call and
# is evaluated in the next on the same warm machine (the run stays in /tmp/ufo-short-ALGO); default: both.
# SUITE=tracking (or goal, reward) evaluates one suite only, for a lease too short for all three; default: all.
# Networks: the paper's widths at depth 2 (2048 → 1024 wide, 6 → 2 deep), so that a few minutes hold thousands of
# updates; schedules are each algorithm's paper preset. TeCH's TE-only phase is cut to 20k transitions and its
# learning rates are the paper's times 6 (actor and critic 3e-4), all by the one factor: the paper's ratios
# (φ : actor 1 : 62, dual : φ 50 : 1) keep the dual variable alive; the tiny preset's rates, used until
# 2026-12-13, drove λ to 1e-9 within 10k updates and let φ spread to orthogonality. Both are stated in the output.
# The learner takes the fast path (CUDA graphs, bfloat16 hidden layers; benchmarks/train_throughput.py checks its
# numerics) and the worlds run on MuJoCo's CPU backend (all cores), which spares the budget warp's first-call
# compilation; evaluation runs there too. BACKEND=mujoco-warp trains and evaluates on the GPU simulator instead
# (CPU stepping caps FB's paper schedule at about 4k env steps/s, the learner alone allows more); worth it only
# once warp's kernels are in WARP_CACHE_PATH, e.g. after benchmarks/sim_throughput.py on the same warm machine.
set -euo pipefail
algo=$1 seconds=$2 out=$3
shift 3
run=/tmp/ufo-short-$algo
mkdir -p "$out"
nets=()
for net in critic aux_critic actor; do
  nets+=(--set "agent.$net.hidden=1024" --set "agent.$net.depth=2" --set "agent.$net.embed_depth=2")
done
case $algo in
  fb) nets+=(--set agent.forward.hidden=1024 --set agent.forward.depth=2 --set agent.forward.embed_depth=2) ;;
  tech) nets+=(--set agent.te_pretrain_env_steps=20480 --set agent.lr_goal_encoder=4.8e-6 --set agent.lr_actor=3e-4
               --set agent.lr_critic=3e-4 --set agent.lr_aux_critic=1.2e-4 --set agent.lr_discriminator=1.2e-5
               --set agent.lr_dual=2.4e-4) ;;
esac
stage=${STAGE:-all}
case $stage in all|train|eval) ;; *) echo "STAGE is all, train or eval, not '$stage'" >&2; exit 2 ;; esac
if [ "$stage" != eval ]; then
  rm -rf "$run"
  python3 benchmarks/train_run.py --algo "$algo" --preset paper --lafan "$LAFAN" --test-data "$G1_MOVES" \
    --env-steps 102400000 --seconds "$seconds" --run-dir "$run" --out "$out/${algo}_train.json" \
    --set train.tensorboard=false --set env.backend="${BACKEND:-mujoco}" --set train.precision=bfloat16 "${nets[@]}" "$@" | tail -n 30
fi
[ "$stage" = train ] && exit 0
[ -d "$run" ] || { echo "no trained run in $run: run STAGE=train first (on this machine)" >&2; exit 2; }
python3 -m ufo_core eval "$run" --out "$out/${algo}_eval" --suite "${SUITE:-all}" --videos 2 --backend "${BACKEND:-mujoco}"
tar -czf "$out/${algo}_eval.tar.gz" -C "$out" "${algo}_eval" && rm -rf "${out:?}/${algo}_eval"
