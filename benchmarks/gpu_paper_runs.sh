#!/usr/bin/env bash
# Paper-protocol runs on one GPU, in one device call (run from the repo root after the wheel install line).
#   STAGE=lidar  bash benchmarks/gpu_paper_runs.sh   # Gazebo rows: static and dynamic factorials, concurrently
#   STAGE=grid   bash benchmarks/gpu_paper_runs.sh   # Grid World: factorial x 5 seeds, paper assignment x 20 seeds,
#                                                    # fixed map, egocentric observation (four processes)
#   STAGE=lidar20 bash benchmarks/gpu_paper_runs.sh  # Gazebo rows with 20 seeds, every variant shaped (fair comparison)
# T: hard wall limit per run (s); TL: train.py --time-limit (training stops, agents are evaluated as they are).
# REPLAY=1 then times the replay buffer of this tree and of ./new (another copy of the package) side by side.
# Runs are written under /tmp/r and come back as one tarball per stage (the device returns at most 8 files).
set -uo pipefail
export PYTHONUNBUFFERED=1
R=/tmp/r; mkdir -p $R
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $R/gpu-$STAGE.txt 2>&1
T=${T:-540}; TL=${TL:+--time-limit $TL}
go() { name=$1; shift; echo "== $name: $*"; ( time timeout $T python train.py "$@" --out $R --run-name $name --no-progress --checkpoint-seconds 100000 $TL ) > $R/$name.log 2>&1; echo "$name rc=$?"; tail -n 4 $R/$name.log; }
# Two processes share the GPU (each step is launch-bound, so they overlap); neither may take all its memory.
export XLA_PYTHON_CLIENT_MEM_FRACTION=${MEM:-0.3}
case $STAGE in
  lidar)
    go paper-lidar-static --preset paper --env lidar --scenario static &
    go paper-lidar-dynamic --preset paper --env lidar --scenario dynamic &
    wait ;;
  grid)
    go paper-grid --preset paper --env grid &
    go paper-grid-20seeds --preset paper --env grid --reward-modes paper --seeds 20 &
    go paper-grid-fixed --preset paper --env grid --fixed-map &
    go paper-grid-egocentric --preset paper --env grid --egocentric &
    wait ;;
  lidar20)
    go paper-lidar-static-20seeds --preset paper --env lidar --scenario static --reward-modes shaped --seeds 20 &
    go paper-lidar-dynamic-20seeds --preset paper --env lidar --scenario dynamic --reward-modes shaped --seeds 20 &
    wait ;;
esac
rm -rf $R/*/checkpoints
tar czf $OUT/runs-$STAGE.tgz -C $R .
if [ "${REPLAY:-0}" = 1 ]; then
  unset XLA_PYTHON_CLIENT_MEM_FRACTION
  Q=/tmp/replay; mkdir -p $Q
  timeout 90 python benchmarks/bench_replay.py --capacities 10000,1000000 --batch 64 --iters 200 --methods compare_all --out $Q/old > $Q/old.log 2>&1; echo "replay old rc=$?"
  PYTHONPATH=/tmp/site:$PWD/new timeout 90 python new/benchmarks/bench_replay.py --capacities 10000,1000000 --batch 64 --iters 200 --methods compare_all --out $Q/new > $Q/new.log 2>&1; echo "replay new rc=$?"
  tar czf $OUT/replay.tgz -C $Q .
fi
ls -la $OUT
