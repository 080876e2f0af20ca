#!/usr/bin/env bash
# Session 7's last device call: the Pallas kernels with separate parameter inputs and 1 warp (the defaults
# now) checked against the XLA path (first-call times = compilation), then the 10k row beside the XLA path
# and the uniform buffer in one run. Writes under $OUT/f.
set -uo pipefail
export PYTHONUNBUFFERED=1
mkdir -p $OUT/f
timeout 110 python benchmarks/gpu/check_kernels.py --quick > $OUT/f/check.log 2>&1; echo "check rc=$?"
timeout 90 python benchmarks/bench_replay.py --capacities 10000 --batch 64 --iters 200 --repeats 3 \
  --methods compare_all@kernel,compare_all@xla --presets ss_per --vmap-max-capacity 0 --race-max-capacity 0 \
  --no-flashbax --out $OUT/f/replay > $OUT/f/replay.log 2>&1; echo "replay rc=$?"
cat $OUT/f/check.log; grep -h "C=" $OUT/f/replay.log
