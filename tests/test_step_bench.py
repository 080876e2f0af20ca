"""benchmarks/gpu/step_bench.py on the CPU at tiny sizes: the env step alone (`--env-time`) is timed at a
point and reported beside the train step; the GPU figures are in benchmarks/RESULTS-step.md."""

import argparse
import importlib.util
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _step_bench():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location("step_bench", ROOT / "benchmarks" / "gpu" / "step_bench.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_env_step_alone_is_timed_at_a_point():
    sb = _step_bench()
    a = argparse.Namespace(capacity=512, steps=4, episodes=50, grid_size=8, repeats=2)
    row = sb.measure_env("grid20", 2, 3, a)
    assert set(row) == {"env_us_per_step"}
    assert math.isfinite(row["env_us_per_step"]) and row["env_us_per_step"] > 0.0  # measured, not judged
