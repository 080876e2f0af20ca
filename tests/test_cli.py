import json

import numpy as np
import pytest

import train

TINY = [
    "--grid-size", "5", "--density", "0.1", "--episodes", "20", "--max-steps", "15", "--seeds", "1",
    "--variants", "dqn,ss_per", "--eval-episodes", "8", "--chunk-steps", "25", "--learning-starts", "64",
    "--buffer", "256", "--batch-size", "16", "--no-progress", "--checkpoint-seconds", "0",
]  # fmt: skip


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    run_dir = train.run([*TINY, "--out", str(out), "--run-name", "full"])
    return out, run_dir


def test_smoke_run_writes_everything(full_run):
    _, run_dir = full_run
    for f in ("config.json", "agents.json", "metrics.npz", "eval.npz", "latency.json", "summary.json",
              "table.md", "fig1_learning_curves.png", "fig2_performance.png", "fig3_paths.png",
              "fig4_slopes.png"):  # fmt: skip
        assert (run_dir / f).exists(), f
    cfg = json.loads((run_dir / "config.json").read_text())
    assert cfg["provenance"]["git_commit"] and cfg["provenance"]["device"].startswith("cpu")
    assert cfg["args"]["egocentric"] is False
    agents = json.loads((run_dir / "agents.json").read_text())
    assert [(a["variant"], a["reward_mode"]) for a in agents] == [("dqn", "sparse"), ("ss_per", "shaped")]
    m = np.load(run_dir / "metrics.npz")
    assert m["written"].all() and m["ret"].shape == (2, 20)
    table = (run_dir / "table.md").read_text()
    assert "SS-PER-DQN (Full)" in table and "w/o Both (DQN)" in table


def test_refuses_to_overwrite(full_run):
    out, _ = full_run
    with pytest.raises(SystemExit, match="exists"):
        train.run([*TINY, "--out", str(out), "--run-name", "full"])


def test_resume_equals_uninterrupted(full_run):
    out, run_dir = full_run
    with pytest.raises(SystemExit, match="stopped after 1 chunks"):
        train.run([*TINY, "--out", str(out), "--run-name", "cut", "--stop-after-chunks", "1"])
    part = np.load(out / "cut" / "metrics.npz")
    assert not part["written"].all(), "the interrupted run must not have finished"
    train.run(["--resume", "--out", str(out), "--run-name", "cut", "--no-progress"])
    a, b = np.load(run_dir / "metrics.npz"), np.load(out / "cut" / "metrics.npz")
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    ea, eb = np.load(run_dir / "eval.npz"), np.load(out / "cut" / "eval.npz")
    np.testing.assert_array_equal(ea["success"], eb["success"])


def test_report_regenerates(full_run):
    from sspdqn_jax import report

    _, run_dir = full_run
    (run_dir / "table.md").unlink()
    summary = report.make_report(run_dir, figures=False)
    assert (run_dir / "table.md").exists() and len(summary["groups"]) == 2


def test_time_limit_cuts_short_and_still_reports(tmp_path):
    """--time-limit stops training after the first chunk past the limit; evaluation and the report still run
    and say the run was cut short (TINY's shapes, so the compile cache of the smoke run is reused)."""
    run_dir = train.run([*TINY, "--out", str(tmp_path), "--run-name", "cut", "--time-limit", "0.001"])
    cut = json.loads((run_dir / "config.json").read_text())["cut_short"]
    assert 1 <= cut["episodes_min"] <= cut["episodes_max"] < 20 and cut["time_limit_s"] == 0.001
    assert json.loads((run_dir / "config.json").read_text())["chunks"] == 1
    assert "Cut short by --time-limit" in (run_dir / "table.md").read_text()
    assert (run_dir / "eval.npz").exists()


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--variants", "dqn,foo"], "--variants"),
        (["--reward-modes", "dense"], "--reward-modes"),
        (["--density", "0.95"], "--density"),
        (["--episodes", "0"], "--episodes"),
        (["--grid-size", "3"], "--grid-size"),
        (["--time-limit", "0"], "--time-limit"),
        (["--env", "lidar", "--egocentric"], "--egocentric"),
    ],
)
def test_bad_options_fail_before_compiling(argv, field, tmp_path):
    with pytest.raises(SystemExit, match=field):
        train.run([*argv, "--out", str(tmp_path)])
    assert not any(tmp_path.iterdir()), "nothing may be written for invalid options"


def test_lidar_cli_smoke(tmp_path):
    run_dir = train.run(
        ["--env", "lidar", "--scenario", "dynamic", "--episodes", "3", "--max-steps", "20", "--seeds", "1",
         "--variants", "ss_per", "--eval-episodes", "3", "--chunk-steps", "30", "--learning-starts", "32",
         "--buffer", "128", "--batch-size", "16", "--no-progress", "--no-figures", "--out", str(tmp_path)]
    )  # fmt: skip
    m = np.load(run_dir / "metrics.npz")
    assert m["written"].all()
    assert json.loads((run_dir / "config.json").read_text())["args"]["scenario"] == "dynamic"


def test_is_weights_global_switches_only_the_is_variants():
    from sspdqn_jax import replay

    modes = {v: int(train.preset_params(v, "global").is_mode) for v in replay.PRESETS}
    assert modes == {"dqn": 0, "per": 2, "ss": 0, "ss_per": 2}
    assert int(train.preset_params("ss_per").is_mode) == replay.IS_MODES["tier"]
    rp, gl = replay.PRESETS["ss_per"], train.preset_params("ss_per", "global")
    assert float(gl.beta) == float(rp.beta) and int(gl.ratio_mode) == int(rp.ratio_mode)
