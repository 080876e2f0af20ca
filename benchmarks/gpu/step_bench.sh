#!/usr/bin/env bash
# One device call: the train step's time per point and precision, under two XLA flag variants, before / after
# the dropped-writes fix, and the precision's effect on grid20's results; packed into $OUT/step.tgz
# (step_bench.jsonl / .csv, logs, the two run folders). Run from the repo root:
#   bash benchmarks/gpu/step_bench.sh          # grid20 settings, about 8 minutes on one H100/H200
#   bash benchmarks/gpu/step_bench.sh lidar    # lidar8 settings (MJX) and its 20-seed precision pair, ~9 min
#   bash benchmarks/gpu/step_bench.sh left     # the fix's before / after and the 20-seed precision pair, ~8 min
#   bash benchmarks/gpu/step_bench.sh env      # the env step's share of the step (lidar8, MJX wheels; grid20), ~6 min
set -uo pipefail
export PYTHONUNBUFFERED=1
O=${STEP_DIR:-/tmp/step}; mkdir -p $O $OUT  # packed into $OUT/step.tgz at the end (a call brings back <= 8 files)
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $O/gpu.txt 2>&1
python -c "import jax; print(jax.__version__, jax.devices())" >> $O/gpu.txt 2>&1
SB="python benchmarks/gpu/step_bench.py --out $O"
run() { name=$1; t=$2; shift 2; echo "== $name ($t s): $*"; timeout $t "$@" 2>&1 | tee $O/$name.log | grep -v '^ ' ; }
# The precision's effect on results: one command at --precision default and bf16 side by side on the card (DQN
# and SS-PER-DQN eq. (5), evaluated greedily at 100k and 200k env steps; preallocation off, since two processes
# share the card). pair DIR NAME TIMEOUT TIME_LIMIT FLAGS...: the runs $O/DIR/NAME with PREC in NAME replaced by
# each precision, their output in $O/DIR-NAME.log
pair() {
  local dir=$1 name=$2 t=$3 limit=$4; shift 4
  for p in default bf16; do
    XLA_PYTHON_CLIENT_PREALLOCATE=false timeout $t python train.py "$@" --precision $p --env-steps 200000 \
      --variants dqn,ss_per --is-weights tier --eval-budgets 100000,200000 --time-limit $limit --no-progress \
      --no-tensorboard --no-figures --no-compile-cache --checkpoint-seconds 100000 --out $O/$dir \
      --run-name ${name/PREC/$p} > $O/$dir-${name/PREC/$p}.log 2>&1 &
  done
  wait
  for p in default bf16; do tail -n 4 $O/$dir-${name/PREC/$p}.log; done
}
if [ "${1:-grid}" = left ]; then
  # What the first grid call left: the dropped-writes fix before / after on the card, and the precision pair at
  # 20 seeds (each scheme and precision one program, side by side)
  run ab_select 150 python benchmarks/ab_step_select.py --agents 100 --n-envs 8 --capacity 100000 --steps 50 --rounds 3
  pair prec20 g20-PREC-20seeds 330 280 --preset grid20 --seeds 20
elif [ "${1:-grid}" = env ]; then
  # the env step's share of the train step, timed alone beside it at each point (lidar8: MJX; grid20)
  run lidar_env 250 $SB --env lidar --tag env-share --points 1x1,20x8,200x8,500x8 --env-time --budget-s 200
  run grid_env 120 $SB --tag env-share --points 1x1,500x8 --env-time --budget-s 90
elif [ "${1:-grid}" = lidar ]; then
  run lidar 170 $SB --env lidar --tag base --precisions default,bf16 --points 1x1,200x8,20x8,500x8 --budget-s 150
  # lidar8's precision pair at 20 seeds
  pair prec20 l8-PREC-20seeds 330 280 --preset lidar8 --seeds 20 --chunk-steps 2000
else
  # 1. grid20 settings (100k buffer): every point at the default precision (the ones the goals name first),
  #    then bf16 and highest at three
  run grid_default 165 $SB --tag base --precisions default --points 1x1,500x8,200x8,20x8,500x1,200x1,20x1,1x8 --budget-s 140
  run grid_precisions 100 $SB --tag base --precisions bf16,highest --points 1x1,500x8,20x8 --budget-s 80
  # 2. XLA options at the default precision: command buffers off, no autotuning
  run grid_cmdbuf_off 40 env XLA_FLAGS=--xla_gpu_enable_command_buffer= $SB --tag cmdbuf-off --points 1x1,500x8 --budget-s 25
  run grid_autotune0 40 env XLA_FLAGS=--xla_gpu_autotune_level=0 $SB --tag autotune0 --points 1x1,500x8 --budget-s 25
  # 3. before / after the dropped-writes fix, side by side in one process (100 agents x 8 envs, 100k buffer: two
  #    trainers of 200 agents ran out of memory on an 80 GB H100)
  run ab_select 70 python benchmarks/ab_step_select.py --agents 100 --n-envs 8 --capacity 100000 --steps 50 --rounds 3
  # 4. the precision's effect on results: grid20, 10 seeds x (dqn, ss_per eq. (5)), default and bf16 side by
  #    side, every agent evaluated greedily at the same env-step budgets (20 seeds at 300k did not fit 110 s)
  pair prec g20-PREC 200 150 --preset grid20 --seeds 10
fi
# a call brings back files under 16 MiB: the run folders keep what the tables read (eval, budgets, summary)
find $O -path '*/prec*/*' \( -name checkpoints -o -name policies \) -prune -exec rm -rf {} + 2>/dev/null
find $O -path '*/prec*/*' \( -name metrics.npz -o -name episodes.csv \) -delete 2>/dev/null
tar czf $OUT/step.tgz -C "$(dirname $O)" "$(basename $O)"; cp $O/step_bench.csv $OUT/ 2>/dev/null
