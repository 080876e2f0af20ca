#!/usr/bin/env bash
# Paper-protocol runs on one GPU, in one device call (run from the repo root after the wheel install line).
#   STAGE=lidar  bash benchmarks/gpu_paper_runs.sh   # Gazebo rows: static and dynamic factorials, concurrently
#   STAGE=grid   bash benchmarks/gpu_paper_runs.sh   # Grid World: factorial x 5 seeds, paper assignment x 20 seeds, fixed map
# Each run writes results/<name>/ under $OUT/r; a tarball per stage comes back. XLA_FLAGS passes through.
set -uo pipefail
export PYTHONUNBUFFERED=1
R=$OUT/r; mkdir -p $R
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $R/gpu-$STAGE.txt 2>&1
T=${T:-540}
go() { name=$1; shift; echo "== $name: $*"; ( time timeout $T python train.py "$@" --out $R --run-name $name --no-progress --checkpoint-seconds 100000 ) > $R/$name.log 2>&1; echo "$name rc=$?"; }
# Two processes share the GPU (each step is launch-bound, so they overlap); neither may take all its memory.
export XLA_PYTHON_CLIENT_MEM_FRACTION=0.3
case $STAGE in
  lidar)
    go paper-lidar-static --preset paper --env lidar --scenario static &
    go paper-lidar-dynamic --preset paper --env lidar --scenario dynamic &
    wait ;;
  grid)
    go paper-grid --preset paper --env grid &
    go paper-grid-20seeds --preset paper --env grid --reward-modes paper --seeds 20 &
    go paper-grid-fixed --preset paper --env grid --fixed-map &
    wait ;;
esac
rm -rf $R/*/checkpoints
tar czf $OUT/runs-$STAGE.tgz -C $R .
ls -la $OUT
