#!/usr/bin/env bash
# The shortest device call that checks and times the replay kernels (session 6, device time nearly spent):
# the kernels against the XLA path, the 10k replay rows (kernel, XLA path, race, uniform, flashbax), a per-kernel
# profile of the kernel path and the fused train step (SS-PER by kernel and by XLA path against a uniform-buffer DQN). Writes under $OUT.
set -uo pipefail
export PYTHONUNBUFFERED=1
mkdir -p $OUT/b
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/b/gpu.txt 2>&1
timeout 60 python benchmarks/gpu/check_kernels.py > $OUT/b/check.log 2>&1; echo "check rc=$?"
timeout 100 python benchmarks/bench_replay.py --capacities 10000 --batch 64 --iters 200 --repeats 3 \
  --methods compare_all,compare_all@kernel,race:none --vmap-max-capacity 0 --out $OUT/b/replay > $OUT/b/replay.log 2>&1
echo "replay rc=$?"
timeout 60 python benchmarks/gpu/profile_replay.py --cases uniform,ss_per_tree_kernel --iters 50 --out $OUT/b/profile \
  > $OUT/b/profile.log 2>&1; echo "profile rc=$?"
timeout 120 python benchmarks/bench_train.py --env grid --agents 20 --steps 500 --repeats 3 --ratio-agents 20 \
  --xla --kernel --out $OUT/b/train > $OUT/b/train.log 2>&1; echo "train rc=$?"
tail -n 12 $OUT/b/check.log; grep "C=" $OUT/b/replay.log; tail -n 6 $OUT/b/train/bench_train.md
