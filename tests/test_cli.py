"""The command line end to end (one tiny sweep, compiled once for the module), and every bad input a new
user tries, each in a fresh interpreter: one line on stderr naming the flag, exit code 2, nothing written, no
JAX."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import orbax.checkpoint as ocp
import pytest

import train
from sspdqn_jax import api, cli
from sspdqn_jax.agents import build
from sspdqn_jax.config import experiment
from sspdqn_jax.config.experiment import ConfigError
from sspdqn_jax.run import runner

ROOT = Path(__file__).resolve().parents[1]
# test_experiment.py builds the same program from Python (4 agents: 2 learning rates x 2 variants), so the
# persistent compilation cache (conftest.py) serves it there.
TINY = [
    "--grid-size", "5", "--density", "0.1", "--episodes", "20", "--max-steps", "15", "--seeds", "1",
    "--variants", "dqn,ss_per", "--lr", "1e-3,3e-4", "--eval-episodes", "8", "--chunk-steps", "25",
    "--learning-starts", "64", "--buffer", "256", "--batch-size", "16", "--no-progress",
    "--checkpoint-seconds", "0", "--reward-modes", "paper", "--n-envs", "1", "--egocentric", "false",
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
    assert cfg["experiment"]["egocentric"] == [False] and cfg["experiment"]["lr"] == [1e-3, 3e-4]
    assert experiment.load_config(run_dir).lr == (1e-3, 3e-4)
    agents = json.loads((run_dir / "agents.json").read_text())
    assert [(a["lr"], a["variant"], a["reward_mode"]) for a in agents] == [
        (1e-3, "dqn", "sparse"), (1e-3, "ss_per", "shaped"),
        (3e-4, "dqn", "sparse"), (3e-4, "ss_per", "shaped"),
    ]  # fmt: skip
    m = np.load(run_dir / "metrics.npz")
    assert m["written"].all() and m["ret"].shape == (4, 20)
    table = (run_dir / "table.md").read_text()
    assert "SS-PER-DQN (Full)" in table and "w/o Both (DQN)" in table
    assert (
        "| Variant | Reward | lr | Seeds |" in table and "| w/o Both (DQN) | sparse | 0.0003 | 1 |" in table
    )
    assert not (run_dir / "checkpoints").exists(), "a finished run keeps no checkpoint unless asked"
    with open(run_dir / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 * 20 and {r["lr"] for r in rows} == {"0.001", "0.0003"}
    assert len(json.loads((run_dir / "policies" / "index.json").read_text())["agents"]) == 4
    assert len(list((run_dir / "tb").iterdir())) == 4


def test_refuses_to_overwrite(full_run):
    out, _ = full_run
    with pytest.raises(runner.RunError, match="exists; pass --resume"):
        train.run([*TINY, "--out", str(out), "--run-name", "full"])


def test_resume_equals_uninterrupted(full_run):
    out, run_dir = full_run
    with pytest.raises(runner.RunStopped, match="stopped after 1 chunks"):
        train.run([*TINY, "--out", str(out), "--run-name", "cut", "--stop-after-chunks", "1"])
    part = np.load(out / "cut" / "metrics.npz")
    assert not part["written"].all(), "the interrupted run must not have finished"
    assert runner.run_folder_state(out / "cut") == "resumable"
    ckpts = ocp.CheckpointManager(out / "cut" / "checkpoints")
    first = ckpts.restore(ckpts.latest_step(), args=ocp.args.Composite(extra=ocp.args.JsonRestore())).extra
    ckpts.close()
    assert first["n_chunks"] == 1 and first["train_seconds"] > 0
    train.run(["--resume", "--out", str(out), "--run-name", "cut", "--no-progress"])
    a, b = np.load(run_dir / "metrics.npz"), np.load(out / "cut" / "metrics.npz")
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert (run_dir / "episodes.csv").read_text() == (out / "cut" / "episodes.csv").read_text()
    ea, eb = np.load(run_dir / "eval.npz"), np.load(out / "cut" / "eval.npz")
    np.testing.assert_array_equal(ea["success"], eb["success"])
    cfg = json.loads((out / "cut" / "config.json").read_text())
    assert cfg["chunks"] == json.loads((run_dir / "config.json").read_text())["chunks"]
    assert cfg["train_seconds"] > first["train_seconds"], "a resumed run adds to its earlier training time"
    # the command that started the run stays; each resume is listed after it
    assert "--stop-after-chunks" in cfg["provenance"]["argv"] and "--resume" not in cfg["provenance"]["argv"]
    assert cfg["provenance"]["resumes"][-1]["argv"] == [
        "sspdqn-train",
        "--resume",
        "--out",
        str(out),
        "--run-name",
        "cut",
        "--no-progress",
    ]


def test_report_regenerates(full_run):
    _, run_dir = full_run
    (run_dir / "table.md").unlink()
    assert cli.report_main([str(run_dir), "--no-figures"]) == 0
    assert (run_dir / "table.md").exists()
    assert len(json.loads((run_dir / "summary.json").read_text())["per_agent"]) == 4
    ev = np.load(run_dir / "eval.npz")  # the test epsilons beside greedy, on the same test episodes
    assert ev["test_epsilons"].tolist() == pytest.approx([0.01, 0.05])
    assert ev["success_at_epsilon"].shape == (4, 2, ev["success"].shape[1])
    assert "Success at test eps 0.01 (%)" in (run_dir / "table.md").read_text()


def test_time_limit_cuts_short_and_still_reports(tmp_path):
    """--time-limit stops training after the first chunk past the limit; evaluation and the report still run
    and say the run was cut short (TINY's shapes, so the compile cache of the smoke run is reused); the asked-for
    checkpoint stays."""
    argv = [
        *TINY,
        "--out",
        str(tmp_path),
        "--run-name",
        "cut",
        "--time-limit",
        "0.001",
        "--keep-checkpoints",
        "1",
    ]
    run_dir = train.run(argv)
    cfg = json.loads((run_dir / "config.json").read_text())
    # --keep-checkpoints 1: one checkpoint is left, the trained (final) state's
    assert sorted(p.name for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit()) == ["1"]
    cut = cfg["cut_short"]
    assert 1 <= cut["episodes_min"] <= cut["episodes_max"] < 20 and cut["time_limit_s"] == 0.001
    assert cfg["chunks"] == 1 and cfg["train_seconds"] > 0
    assert "Cut short by --time-limit" in (run_dir / "table.md").read_text()
    assert (run_dir / "eval.npz").exists()


def test_start_killed_before_first_checkpoint_restarts_without_overwrite(tmp_path):
    """A folder with a config.json but no checkpoint and no results is taken as new; a finished or resumable
    one is refused without --overwrite, a folder that is no run folder always."""
    cfg = experiment.ExperimentConfig(out=str(tmp_path), run_name="r")
    d = tmp_path / "r"
    d.mkdir()
    (d / "config.json").write_text("{}")
    (d / "metrics.npz").write_bytes(b"partial")
    assert runner.run_folder_state(d) == "empty" and runner._refusal(cfg, d, False, False) is None
    (d / "summary.json").write_text("{}")
    assert "exists; pass --resume" in runner._refusal(cfg, d, False, False)
    assert runner._refusal(cfg, d, False, True) is None
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    assert "not a run folder" in runner._refusal(cfg, tmp_path / "other", False, True)


def test_ctrl_c_says_how_to_resume(monkeypatch, capsys):
    def interrupted(config, **options):
        raise runner.RunInterrupted("interrupted; `sspdqn-train --resume --out o --run-name r` continues")

    monkeypatch.setattr(api, "run", interrupted)
    assert cli.train_main(["--run-name", "r", "--out", "o"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--resume --out o --run-name r" in err[0]


@pytest.mark.slow
def test_lidar_cli_smoke(tmp_path):
    run_dir = train.run(
        ["--env", "lidar", "--scenario", "dynamic", "--episodes", "3", "--max-steps", "20", "--seeds", "1",
         "--variants", "ss_per", "--eval-episodes", "3", "--chunk-steps", "30", "--learning-starts", "32",
         "--buffer", "128", "--batch-size", "16", "--no-progress", "--no-figures", "--out", str(tmp_path)]
    )  # fmt: skip
    m = np.load(run_dir / "metrics.npz")
    assert m["written"].all()
    assert json.loads((run_dir / "config.json").read_text())["experiment"]["scenario"] == "dynamic"


def test_is_weights_global_switches_only_the_is_variants():
    from sspdqn_jax.core import replay

    modes = {v: int(build.preset_params(v, "global").is_mode) for v in replay.PRESETS}
    assert modes == {"dqn": 0, "per": 2, "ss": 0, "ss_per": 2}
    assert experiment.IS_FREE_VARIANTS == tuple(v for v, m in modes.items() if m == 0)
    assert int(build.preset_params("ss_per").is_mode) == replay.IS_MODES["tier"]
    rp, gl = replay.PRESETS["ss_per"], build.preset_params("ss_per", "global")
    assert float(gl.beta) == float(rp.beta) and int(gl.ratio_mode) == int(rp.ratio_mode)


# --- bad input: a fresh interpreter per case --------------------------------------------------------------
# The probe prints whether jax got imported, after the CLI returned; the exit code is the CLI's.
PROBE = (
    "import sys; from sspdqn_jax import cli; rc = cli.train_main(sys.argv[1:]); "
    "print('JAX-IMPORTED' if 'jax' in sys.modules else 'NO-JAX'); sys.exit(rc)"
)
BAD = [
    (["--batch-size", "0"], "--batch-size"),
    (["--buffer", "0"], "--buffer"),
    (["--target-update", "0"], "--target-update"),
    (["--learning-starts", "-5"], "--learning-starts"),
    (["--lr", "-1"], "--lr"),
    (["--lr", "nan"], "--lr"),
    (["--lr", "1e-3,x"], "--lr"),
    (["--gamma", "2"], "--gamma"),
    (["--eps-decay", "1.5"], "--eps-decay"),
    (["--out", "FILE"], "--out"),
    (["--out", "/proc/sspdqn-test"], "--out"),
    (["--env", "lidar", "--grid-size", "8"], "--grid-size"),
    (["--env", "lidar", "--density", "0.1"], "--density"),
    (["--env", "lidar", "--egocentric"], "--egocentric"),
    (["--env", "grid", "--scenario", "dynamic"], "--scenario"),
    (["--checkpoint-seconds", "-1"], "--checkpoint-seconds"),
    (["--run-name", "../x"], "--run-name"),
    (["--run-name", "/tmp/x"], "--run-name"),
    (["--resume", "--overwrite", "--run-name", "r"], "--overwrite"),
    (["--resume", "--run-name", "r", "--lr", "0.1"], "--lr"),
    (["--resume", "--run-name", "r", "--config", "c.json"], "--config"),
    (["--resume"], "--run-name"),
    (["--episodes", "2", "--max-steps", "10", "--learning-starts", "100"], "--learning-starts"),
    (["--buffer", "32", "--batch-size", "64"], "--buffer"),
    (["--variants", "dqn,foo"], "--variants"),
    (["--reward-modes", "dense"], "--reward-modes"),
    (["--density", "0.95"], "--density"),
    (["--grid-size", "3"], "--grid-size"),
    (["--time-limit", "0"], "--time-limit"),
    (["--seeds", "two"], "--seeds"),
    (["--config", "missing.yaml"], "--config"),
]


@pytest.mark.parametrize("argv, field", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_is_one_line_naming_the_flag(argv, field, tmp_path):
    (tmp_path / "FILE").write_text("a file, not a folder")
    out = [] if "--out" in argv else ["--out", str(tmp_path / "runs")]
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    p = subprocess.run(
        [sys.executable, "-c", PROBE, *argv, *out],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    err = p.stderr.strip().splitlines()
    assert p.returncode == 2, p.stderr
    assert len(err) == 1 and field in err[0], p.stderr
    assert p.stdout.strip() == "NO-JAX", "bad input must be refused before JAX is imported"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["FILE"], "nothing may be written for bad input"


def test_devices_beyond_the_machine_is_one_line(tmp_path):
    """--devices is checked against jax.device_count() after validation, before anything compiles."""
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    p = subprocess.run(
        [sys.executable, "-c", PROBE, "--devices", "64", "--out", str(tmp_path / "runs")],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    err = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(err) == 1 and "--devices=64" in err[0], p.stderr
    assert not any(tmp_path.iterdir())


def test_help_shows_preset_values_once():
    text = cli.build_parser().format_help()
    assert "(default: None)" not in text
    assert "small: 60, dense10: 100, grid20: 300, lidar8: 500, paper: 500" in " ".join(
        text.split()
    )  # --max-steps: each preset's value
    assert "(default: 64)" in " ".join(text.split())  # --batch-size: one value when the presets agree
    assert "an integer >= 1" in text


def test_a_closed_stdout_ends_quietly():
    """`train.py --print-config | head -1`: the reader closes the pipe before the config is written; the
    program ends with 141 (128 + SIGPIPE) and no traceback, whatever the timing."""
    r, w = os.pipe()
    os.close(r)  # the reader is gone before anything is written
    p = subprocess.run([sys.executable, str(ROOT / "train.py"), "--print-config"], stdout=w, stderr=subprocess.PIPE,
                       text=True, timeout=120)  # fmt: skip
    os.close(w)
    assert p.returncode == 141, p.stderr
    assert "Traceback" not in p.stderr, p.stderr


@pytest.mark.parametrize(
    "argv, want",
    [
        (["--r-collision", "-10,-50"], (-10.0, -50.0)),  # a sweep list of negative values
        (["--r-collision", "-10"], (-10.0,)),
        (["--r-collision=-1e1,-50"], (-10.0, -50.0)),
        (["--r-collision", "-10,5"], (-10.0, 5.0)),
    ],
)
def test_negative_values_reach_their_flag(argv, want):
    config, _, _ = cli.parse(argv)
    assert config.r_collision == want


def test_an_unknown_flag_is_still_an_error():
    with pytest.raises(ConfigError, match="unrecognized"):
        cli.parse(["--r-collision", "-10", "--no-such-flag"])
