#!/usr/bin/env bash
# One GPU command (under 10 minutes): which of grid20's settings carry its gain over Table 2, on grid20's task
# (20x20, density 0.2, egocentric, episodes of at most 300 steps), every agent stopped at the same env-step
# budget (ENV_STEPS) and evaluated greedily along the way (BUDGETS). One setting changed at a time:
#   Table 2 exactly (one env per agent) -> base: Table 2 with 8 envs per agent (one update per vector step);
#   base -> base + one of: a 100k buffer, target sync every 500 updates, epsilon decay 0.9995, lr 3e-4, the
#   Huber loss (lr and loss are traced: base, +lr, +Huber and +both share one program), 3-step returns (and,
#   to ask why they fail, 1- and 3-step returns x the turn penalty x the collision penalty in one program);
#   and the combination: grid20 (8 envs, 100k buffer, sync 500, epsilon 0.9995) x {lr 1e-3, 3e-4} x
#   {squared, Huber} at BEST_SEEDS seeds.
# Starting the other changes from 8 envs per agent keeps them at 8x fewer vector steps per env step (one env per
# agent does not reach 400k env steps in the call), and earlier runs already put 8 envs as the largest lever.
# Static settings (buffer, sync, epsilon decay, envs per agent) are programs side by side on the one card.
# From the repo root on the GPU machine:  ENV_STEPS=400000 bash scripts/gpu/frontier_one_at_a_time.sh
# One arm alone (e.g. the n-step arm beside the committed folders):  ONLY=g20-base-nstep3 bash scripts/gpu/...
set -u
export PYTHONUNBUFFERED=1 PYTHONPATH="${PYTHONPATH:-}:$PWD" XLA_PYTHON_CLIENT_PREALLOCATE=false
OUT=${OUT:-/tmp/out}
ENV_STEPS=${ENV_STEPS:-400000}
BUDGETS=${BUDGETS:-100000,200000,400000}
SEEDS=${SEEDS:-5}
BEST_SEEDS=${BEST_SEEDS:-10}
TRAIN_SECONDS=${TRAIN_SECONDS:-360}
VARIANTS=${VARIANTS:-dqn,ss_per}
R=${RUNS:-/tmp/runs}
mkdir -p "$R" "$OUT"
log() { echo "[$(date -u +%H:%M:%S)] $*" | tee -a "$OUT/one_at_a_time.log"; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader >>"$OUT/one_at_a_time.log" 2>&1
# Table 2's settings on grid20's task, and the base every other change starts from.
table2=(--preset grid20 --buffer 10000 --target-update 100 --eps-decay 0.995 --n-envs 1 --is-weights tier)
base=(--preset grid20 --buffer 10000 --target-update 100 --eps-decay 0.995 --n-envs 8 --is-weights tier)
common=(--variants "$VARIANTS" --env-steps "$ENV_STEPS" --eval-budgets "$BUDGETS"
  --chunk-steps 2500 --time-limit "$TRAIN_SECONDS" --checkpoint-seconds 100000 --out "$R" --no-progress
  --no-tensorboard --no-figures --no-compile-cache)
launch() {  # name, then the settings; ONLY (names, comma-separated) runs those arms alone
  local name=$1
  shift
  [[ -n ${ONLY:-} && ",$ONLY," != *",$name,"* ]] && return
  log "$name: $*"
  timeout $((TRAIN_SECONDS + 120)) python train.py "$@" "${common[@]}" --run-name "$name" >"$R/$name.out" 2>&1 &
}
launch g20-table2 "${table2[@]}" --seeds "$SEEDS"
launch g20-base-lr-loss "${base[@]}" --seeds "$SEEDS" --lr 1e-3,3e-4 --loss squared,huber
launch g20-base-buffer100k "${base[@]}" --seeds "$SEEDS" --buffer 100000
launch g20-base-sync500 "${base[@]}" --seeds "$SEEDS" --target-update 500
launch g20-base-eps0.9995 "${base[@]}" --seeds "$SEEDS" --eps-decay 0.9995
launch g20-base-nstep3 "${base[@]}" --seeds "$SEEDS" --n-step 3
# Why 3-step returns collapse here: they collide (a quarter of the greedy test episodes, against 1% at 1-step).
# If the behaviour policy's turning costs (lambda2 0.5 a turn) make continuing look worse than a collision's
# -10, ending the episode becomes the greedy choice; without the turn penalty or with a dearer collision it
# should not. One program: n-step {1, 3} x lambda2 {0.5, 0} x r_collision {-10, -50}.
# Which of grid20's settings lets 3-step agents recover (they do on grid20, not on the base): one at a time
launch g20-base-nstep3-buffer100k "${base[@]}" --seeds "$SEEDS" --n-step 3 --buffer 100000
launch g20-base-nstep3-sync500 "${base[@]}" --seeds "$SEEDS" --n-step 3 --target-update 500
launch g20-base-nstep3-eps0.9995 "${base[@]}" --seeds "$SEEDS" --n-step 3 --eps-decay 0.9995
launch g20-base-nstep-reward "${base[@]}" --seeds "$SEEDS" --n-step 1,3 --lambda2 0.5,0 --r-collision=-10,-50
# 3-step returns on the combination itself (grid20: 100k buffer, sync 500, epsilon 0.9995), 1- and 3-step in one
# program, since users try `--preset grid20 --n-step 1,3` first
launch g20-grid20-nstep --preset grid20 --is-weights tier --seeds "$SEEDS" --n-step 1,3
launch g20-grid20-lr-loss --preset grid20 --is-weights tier --seeds "$BEST_SEEDS" --lr 1e-3,3e-4 --loss squared,huber
wait
for f in "$R"/*.out; do
  log "$(basename "$f"): $(tail -n 3 "$f" | tr '\n' ' ')"
done
for d in "$R"/g20-*/; do
  [[ -f $d/summary.json ]] || continue
  rm -rf "$d/checkpoints" "$d/policies" "$d/episodes.csv"
  python scripts/gpu/slim_metrics.py --compact "$d" >>"$OUT/one_at_a_time.log" 2>&1
done
tar czf "$OUT/one_at_a_time.tgz" -C "$R" --exclude=metrics-full.npz --exclude='*.out' .
ls -la "$OUT" >>"$OUT/one_at_a_time.log"
log "end"
