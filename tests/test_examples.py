"""docs/examples/purejaxrl_dqn.py runs as written, at a tiny size, with our buffer and with flashbax's."""

import importlib.util
import pathlib

import pytest

EXAMPLE = pathlib.Path(__file__).resolve().parents[1] / "docs" / "examples" / "purejaxrl_dqn.py"
TINY = ["--size", "6", "--n-envs", "4", "--n-updates", "120", "--learning-starts", "64", "--batch-size", "16"]
TINY += ["--buffer-size", "256", "--eval-envs", "8", "--max-steps", "12", "--target-every", "20"]


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("purejaxrl_dqn", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def check(result, buffer):
    assert result["buffer"] == buffer and result["env_steps"] == 120 * 4
    assert 0.0 <= result["greedy_success"] <= 1.0 and 0.0 <= result["train_success_last_10pct"] <= 1.0


def test_example_runs_with_the_stratified_buffer(example, capsys):
    check(example.main(TINY), "stratified/ss_per")
    assert "greedy_success=" in capsys.readouterr().out


def test_example_runs_with_flashbax(example):
    pytest.importorskip("flashbax")
    check(example.main(TINY + ["--buffer", "flashbax"]), "flashbax")


def test_example_is_deterministic_and_validates_the_buffer(example):
    """Same seed, same figures (the run's seconds aside)."""
    a, b = example.main(TINY), example.main(TINY)
    assert a == {**b, "train_seconds": a["train_seconds"]}
    with pytest.raises(ValueError, match="buffer"):
        example.make_buffer(example.Config(buffer="reverb"))
