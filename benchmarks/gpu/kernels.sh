#!/usr/bin/env bash
# One device call for the Pallas replay kernels (session 7): the check against the XLA path (timed per
# stage), a per-kernel profile of the kernel path, and the 10k replay rows with 1, 2 and 4 warps per
# program (SSPDQN_PALLAS_WARPS) beside the uniform buffer and the XLA path. Writes under $OUT/k.
set -uo pipefail
export PYTHONUNBUFFERED=1
mkdir -p $OUT/k
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/k/gpu.txt 2>&1
timeout 120 python benchmarks/gpu/check_kernels.py > $OUT/k/check.log 2>&1; echo "check rc=$?"
timeout 90 python benchmarks/gpu/profile_replay.py --cases uniform,ss_per_tree_kernel --iters 50 --out $OUT/k/profile \
  > $OUT/k/profile.log 2>&1; echo "profile rc=$?"
rm -rf $OUT/k/profile/trace_*
for w in 2 1 4; do
  SSPDQN_PALLAS_WARPS=$w timeout 60 python benchmarks/bench_replay.py --capacities 10000 --batch 64 --iters 200 \
    --repeats 3 --methods compare_all@kernel --presets ss_per --vmap-max-capacity 0 --race-max-capacity 0 --no-flashbax \
    --out $OUT/k/replay_w$w > $OUT/k/replay_w$w.log 2>&1; echo "replay warps=$w rc=$?"
done
tail -n 14 $OUT/k/check.log; grep -A14 "ss_per_tree_kernel: wall" $OUT/k/profile.log; grep -h "C=" $OUT/k/replay_w*.log
