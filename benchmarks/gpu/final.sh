#!/usr/bin/env bash
# One device call for the GPU replay step (~3 min; results of its runs in benchmarks/gpu/2026-12-14-h100-s8/,
# -s9/, 2026-12-15-h100-s10/ and -s13/): the floor (uniform step + trivial kernels, kernel_floor.py), then
# the library's Pallas kernels beside the XLA path and the uniform buffer at 10k, then the fused train step.
# STAGES picks the parts (default "floor replay train"; "table" adds the full bench_replay table at 10k and
# 1M); REPLAY_MODES the designs timed (default "grid lane"; any of lane, tile, grid, and grid+kernel or
# grid+fused: the grid design with SSPDQN_PALLAS_REFRESH set so, fused being the default) and CHECK_MODES
# those checked against the XLA path first (default "grid"; the first-call times in the check are the
# compile times). Writes $OUT/f, with "_" for "+" in file names (the device tool refuses "+").
set -uo pipefail
export PYTHONUNBUFFERED=1
mkdir -p $OUT/f
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/f/gpu.txt 2>&1
# The floor (kernel_floor.py): the uniform step plus one or two trivial kernels on its dependency chain,
# kernels of the grid design's shape, and one kernel per step (B programs with grid barriers, or one; and
# B programs doing the step's work with a lean two-level draw).
STAGES=" ${STAGES:-floor replay train} "
# A mode token such as grid+kernel: the gather mode before "+", SSPDQN_PALLAS_REFRESH after it (default
# fused); n is the token with "_" for "+", for file names.
refresh_for() { export SSPDQN_PALLAS_REFRESH=fused; [[ $1 == *+* ]] && export SSPDQN_PALLAS_REFRESH=${1#*+}; n=${1/+/_}; }
if [[ $STAGES == *" floor "* ]]; then
timeout 120 python benchmarks/gpu/kernel_floor.py --repeats 5 > $OUT/f/floor.log 2>&1; echo "floor rc=$?"
cat $OUT/f/floor.log
fi
if [[ $STAGES == *" replay "* ]]; then
for g in ${REPLAY_MODES:-grid lane}; do  # REPLAY_MODES: the gather modes to check and time
  refresh_for $g
  if [[ " ${CHECK_MODES-grid} " == *" $g "* ]]; then
    SSPDQN_PALLAS_GATHER=${g%+*} timeout 110 python benchmarks/gpu/check_kernels.py --quick > $OUT/f/check_$n.log 2>&1
    echo "check $g rc=$?"
  else echo "(check $g skipped)" > $OUT/f/check_$n.log; fi
  SSPDQN_PALLAS_GATHER=${g%+*} timeout 90 python benchmarks/bench_replay.py --capacities 10000 --batch 64 --iters 200 \
    --repeats 3 --methods compare_all@kernel,compare_all@xla --presets ss_per --vmap-max-capacity 0 \
    --race-max-capacity 0 --no-flashbax --out $OUT/f/replay_$n > $OUT/f/replay_$n.log 2>&1; echo "replay $g rc=$?"
  echo "== $g"; grep -v "filled in" $OUT/f/check_$n.log; grep -h "C=" $OUT/f/replay_$n.log
done
fi
# The fused train step (20 vmapped agents, grid world) by the XLA path and by the kernels of the first
# REPLAY_MODES design, each against a uniform-buffer DQN step (bench_train.py; stage "train").
if [[ $STAGES == *" train "* ]]; then
  g=$(echo ${REPLAY_MODES:-grid lane} | cut -d" " -f1)
  refresh_for $g
  SSPDQN_PALLAS_GATHER=${g%+*} timeout 240 python benchmarks/bench_train.py --env grid --agents 20 --steps 500 \
    --repeats 3 --ratio-agents 20 --xla --kernel --out $OUT/f/train_$n > $OUT/f/train_$n.log 2>&1; echo "train $g rc=$?"
  cat $OUT/f/train_$n/bench_train.md
fi
# The full replay table (every preset, 10k and 1M, flashbax, the default kernels; stage "table").
if [[ $STAGES == *" table "* ]]; then
  SSPDQN_PALLAS_REFRESH=fused timeout 150 python benchmarks/bench_replay.py --capacities 10000,1000000 --batch 64 --iters 200 --repeats 3 \
    --methods compare_all,compare_all@xla --race-max-capacity 0 --out $OUT/f/table > $OUT/f/table.log 2>&1
  echo "table rc=$?"; grep -h "C=" $OUT/f/table.log
fi
