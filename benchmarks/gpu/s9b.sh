#!/usr/bin/env bash
# Session 9, second device call: the grid update as one kernel (SSPDQN_PALLAS_REFRESH=fused) checked and
# timed beside the two-kernel grid update, then (unless TABLE=0) the full bench_replay table.
set -uo pipefail
export PYTHONUNBUFFERED=1 SSPDQN_PALLAS_GATHER=grid
mkdir -p $OUT/s
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/s/gpu.txt 2>&1
SSPDQN_PALLAS_REFRESH=fused timeout 90 python benchmarks/gpu/check_kernels.py --quick > $OUT/s/check_fused.log 2>&1
echo "check fused rc=$?"; grep -v "filled in" $OUT/s/check_fused.log
for r in ${LOOP:-kernel fused kernel fused}; do
  SSPDQN_PALLAS_REFRESH=$r timeout 60 python benchmarks/bench_replay.py --capacities 10000 --batch 64 --iters 200 \
    --repeats 3 --methods compare_all@kernel --presets ss_per --vmap-max-capacity 0 --race-max-capacity 0 \
    --no-flashbax --out $OUT/s/replay_$r > $OUT/s/replay_$r.log 2>&1; echo "== refresh $r rc=$?"
  grep -h "C=" $OUT/s/replay_$r.log
done
[[ ${TABLE:-1} == 1 ]] || exit 0
timeout 150 python benchmarks/bench_replay.py --capacities 10000,1000000 --batch 64 --iters 200 --repeats 3 \
  --methods compare_all,compare_all@xla --race-max-capacity 0 --out $OUT/s/table > $OUT/s/table.log 2>&1
echo "table rc=$?"; grep -h "C=" $OUT/s/table.log
