"""A run folder has one writer, interrupts end cleanly, and every file problem is one line.

Real processes where the behaviour is between processes (two writers, signals); the others in-process on one
tiny finished run. Subprocesses share the test compile cache (conftest.py), so each compiles nothing new."""

import csv
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import train
from sspdqn_jax import cli
from sspdqn_jax.analysis import claims
from sspdqn_jax.run import runner
from sspdqn_jax.run.lock import LOCK_NAME, LockHeld, RunLock, held_by

ROOT = Path(__file__).resolve().parents[1]
CACHE = os.environ.get("SSPDQN_TEST_JAX_CACHE", "/tmp/sspdqn-jax-test-cache")
# One agent, 15-step episodes, a checkpoint after every chunk: a process spends its time starting up, compiling
# (from the cache), in chunks and in checkpoint saves, so a signal at a random moment hits each of them.
TINY = [
    "--grid-size", "5", "--density", "0.1", "--max-steps", "15", "--seeds", "1", "--variants", "dqn",
    "--eval-episodes", "4", "--chunk-steps", "25", "--learning-starts", "32", "--buffer", "128",
    "--batch-size", "8", "--no-progress", "--checkpoint-seconds", "0", "--reward-modes", "sparse",
    "--n-envs", "1", "--egocentric", "false", "--no-figures", "--no-tensorboard",
]  # fmt: skip
SHORT = ["--episodes", "20"]


def _env():
    return {
        **os.environ,
        "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
        "JAX_COMPILATION_CACHE_DIR": CACHE,
        "JAX_PLATFORMS": "cpu",
    }


def _train(args, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(ROOT / "train.py"), *TINY, *args],
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def _csv_rows(run_dir: Path) -> list[list[str]]:
    with open(run_dir / "episodes.csv", newline="") as f:
        return list(csv.reader(f))[1:]


def _one_line(err: str) -> str:
    lines = [x for x in err.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs")
    return train.run([*TINY, *SHORT, "--out", str(out), "--run-name", "done"])


# --- the lock ---------------------------------------------------------------------------------------------
def test_lock_names_its_holder_and_goes_with_its_process(tmp_path):
    """A second lock on the folder is refused naming pid, host and start; a lock file left by a dead process
    is taken over with a note; release removes the file."""
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from sspdqn_jax.run.lock import RunLock; "
         f"RunLock.acquire({str(tmp_path)!r}); print('held', flush=True); time.sleep(60)"],
        env=_env(), stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(LockHeld, match=f"pid {holder.pid} on .* since 20"):
            RunLock.acquire(tmp_path)
        assert f"pid {holder.pid}" in held_by(tmp_path)
    finally:
        holder.kill()
        holder.wait()
    assert held_by(tmp_path) is None  # the kernel let go with the process; its file is left behind
    notes = []

    class Note:
        def write(self, s):
            notes.append(s)

    lock = RunLock.acquire(tmp_path, note=Note())
    assert f"taking over the lock of pid {holder.pid}" in "".join(notes)
    assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()
    lock.release()
    assert not (tmp_path / LOCK_NAME).exists() and held_by(tmp_path) is None


def test_two_writers_same_arguments(tmp_path):
    """Two real processes on one folder, the second started once the first holds it (before its first
    checkpoint: the window a folder check alone leaves open): the second is refused in one line naming the
    first, which finishes with every episode in its CSV once."""
    first = _train([*SHORT, "--out", str(tmp_path), "--run-name", "r"])
    run_dir = tmp_path / "r"
    deadline = time.time() + 300
    while not (run_dir / LOCK_NAME).exists():
        assert first.poll() is None and time.time() < deadline, first.communicate()
        time.sleep(0.05)
    second = _train([*SHORT, "--out", str(tmp_path), "--run-name", "r"])
    _, err2 = second.communicate(timeout=300)
    _, err1 = first.communicate(timeout=600)
    assert first.returncode == 0, err1
    assert second.returncode == 1, err2
    assert f"is being written by pid {first.pid}" in _one_line(err2)
    rows = _csv_rows(run_dir)
    assert [int(r[4]) for r in rows] == list(range(20))  # the episode column: each once, in order
    assert (run_dir / "summary.json").exists() and not (run_dir / LOCK_NAME).exists()


@pytest.mark.parametrize("how", ["other arguments", "overwrite", "resume"])
def test_second_writer_refused_while_a_run_holds_the_folder(how, finished, tmp_path, capsys):
    """A writer that holds the folder (simulated by holding its lock here) keeps it: a new run with other
    arguments, --overwrite or --resume is refused in one line and changes no byte."""
    run_dir = tmp_path / "r"
    shutil.copytree(finished, run_dir)
    (run_dir / "summary.json").unlink()  # a run in progress, before its first checkpoint
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    extra = {
        "other arguments": ["--episodes", "30", "--lr", "1e-3"],
        "overwrite": [*SHORT, "--overwrite"],
        "resume": None,
    }[how]
    argv = ["--resume"] if extra is None else [*TINY, *extra]
    with RunLock.acquire(run_dir):
        code = cli.train_main([*argv, "--out", str(tmp_path), "--run-name", "r"])
        after = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file() and p.name != LOCK_NAME}
    assert code == 1
    assert f"is being written by pid {os.getpid()}" in _one_line(capsys.readouterr().err)
    assert after == before


def test_report_and_claims_refuse_a_folder_being_written(finished, capsys):
    with RunLock.acquire(finished):
        assert cli.report_main([str(finished), "--no-figures"]) == 1
        assert "still being written by pid" in _one_line(capsys.readouterr().err)
        for mod in ("sspdqn_jax.report", "sspdqn_jax.claims"):
            p = subprocess.run(
                [sys.executable, "-m", mod, str(finished)], env=_env(), capture_output=True, text=True
            )
            assert p.returncode == 1 and "still being written" in _one_line(p.stderr)


# --- file problems ----------------------------------------------------------------------------------------
def _copy(finished, tmp_path) -> Path:
    d = tmp_path / "copy"
    shutil.copytree(finished, d)
    return d


CORRUPT = {
    "empty metrics.npz": ("metrics.npz", b"", "metrics.npz is not a readable .npz"),
    "truncated metrics.npz": ("metrics.npz", None, "metrics.npz is not a readable .npz"),
    "truncated config.json": ("config.json", b'{"run_name": "do', "config.json is not valid JSON"),
    "empty agents.json": ("agents.json", b"", "agents.json is not valid JSON"),
    "missing eval.npz": ("eval.npz", "delete", "eval.npz is missing"),
    "missing agents.json": ("agents.json", "delete", "is not a run folder (agents.json missing)"),
}


@pytest.mark.parametrize("case", CORRUPT, ids=list(CORRUPT))
def test_a_broken_file_is_one_line_from_every_entry_point(case, finished, tmp_path, capsys):
    name, data, message = CORRUPT[case]
    d = _copy(finished, tmp_path)
    summary = (d / "summary.json").read_bytes()
    if data == "delete":
        (d / name).unlink()
    else:
        raw = (d / name).read_bytes()
        (d / name).write_bytes(raw[: len(raw) // 2] if data is None else data)
    assert cli.report_main([str(d), "--no-figures"]) == 1
    assert message in _one_line(capsys.readouterr().err)
    with pytest.raises(SystemExit) as e:
        claims.main([str(d), "--no-figure"])
    assert message in str(e.value) and "\n" not in str(e.value)
    assert (d / "summary.json").read_bytes() == summary  # never rewritten with less


def test_a_folder_that_is_no_run_is_one_line(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    assert cli.report_main([str(tmp_path)]) == 1
    assert "is not a run folder" in _one_line(capsys.readouterr().err)
    p = subprocess.run(
        [sys.executable, "-m", "sspdqn_jax.claims", str(tmp_path / "absent")],
        env=_env(),
        capture_output=True,
        text=True,
    )
    assert p.returncode == 1 and "is not a folder" in _one_line(p.stderr)


def test_an_unwritable_folder_is_one_line(finished, tmp_path, capsys, monkeypatch):
    """The report of a finished run in a folder it may not write (read-only mount: simulated, as root may
    write anywhere)."""
    d = _copy(finished, tmp_path)

    def read_only(*a, **k):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr("tempfile.mkstemp", read_only)
    assert cli.report_main([str(d), "--no-figures"]) == 1
    assert "cannot write the report into" in _one_line(capsys.readouterr().err)


def test_a_run_name_too_long_for_the_file_system_is_refused_before_jax(tmp_path):
    probe = "import sys, train; from sspdqn_jax import cli; c = cli.train_main(); " + (
        "print('NO-JAX' if 'jax' not in sys.modules else 'JAX'); sys.exit(c)"
    )
    p = subprocess.run(
        [sys.executable, "-c", probe, "--out", str(tmp_path), "--run-name", "x" * 300],
        env=_env(), capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert p.returncode == 2 and "--run-name" in _one_line(p.stderr) and "at most 255" in p.stderr
    assert p.stdout.strip() == "NO-JAX" and not any(tmp_path.iterdir())


def test_claims_say_what_a_run_lacks(finished, tmp_path):
    d = _copy(finished, tmp_path)
    p = subprocess.run(
        [sys.executable, "-m", "sspdqn_jax.claims", str(d), "--no-figure"],
        env=_env(), capture_output=True, text=True,
    )  # fmt: skip
    assert p.returncode == 0
    line = _one_line(p.stderr)
    assert "no claim can be tested" in line and "dqn/sparse" in line and "ss_per/sparse" in line
    assert json.loads((d / "claims.json").read_text())["untested"] == [line.split(": ", 1)[1]]


# --- interrupts -------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_interrupts_at_random_moments_end_cleanly_and_resume_identically(tmp_path):
    """25 signals at random moments (startup, compile, chunks, checkpoint saves, evaluation, report): every one
    ends with 130 (SIGINT) or 143 (SIGTERM) and one line; the chain of resumes ends with the uninterrupted
    run's numbers, its CSV row for row, and config.json keeps the first command and lists the resumes."""
    rng = random.Random(35)
    out, name = tmp_path, "chain"
    run_dir = out / name
    # The reference run, timed: signals come at uniform moments of a whole run's time on this machine.
    t = time.time()
    ref = _train([*SHORT, "--out", str(out), "--run-name", "ref"])
    assert ref.wait(timeout=600) == 0, ref.communicate()
    reference, whole = out / "ref", time.time() - t
    interrupted, finished_chains = 0, 0
    while interrupted < 25:
        resume = runner.run_folder_state(run_dir) == "resumable"
        args = ["--resume", "--out", str(out), "--run-name", name] if resume else [
            *SHORT, "--out", str(out), "--run-name", name, "--overwrite"]  # fmt: skip
        p = subprocess.Popen(
            [sys.executable, str(ROOT / "train.py"), *(TINY if not resume else []), *args],
            env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        time.sleep(rng.uniform(1.0, max(whole, 2.0)))  # after the imports (0.4 s)
        sig = signal.SIGTERM if interrupted % 5 == 4 else signal.SIGINT
        p.send_signal(sig)
        _, err = p.communicate(timeout=600)
        if p.returncode == 0 and "wrote" in _:
            finished_chains += 1
            _check_same(reference, run_dir)
            continue
        interrupted += 1
        assert p.returncode == 128 + sig, (p.returncode, err)
        # a process interrupted before it could remove its lock file: the next one notes the take-over
        line = _one_line("\n".join(x for x in err.splitlines() if not x.startswith("note: ")))
        assert "interrupted" in line, line
    if runner.run_folder_state(run_dir) == "resumable":
        p = subprocess.run(
            [sys.executable, str(ROOT / "train.py"), "--resume", "--out", str(out), "--run-name", name],
            env=_env(), capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        assert p.returncode == 0, p.stderr
    if runner.run_folder_state(run_dir) == "finished":
        _check_same(reference, run_dir)
        finished_chains += 1
    assert finished_chains >= 1


def _check_same(reference: Path, run_dir: Path) -> None:
    for f in ("metrics.npz", "eval.npz"):
        a, b = np.load(reference / f), np.load(run_dir / f)
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{f}:{k}")
    assert _csv_rows(reference) == _csv_rows(run_dir)
    prov = json.loads((run_dir / "config.json").read_text())["provenance"]
    assert "--resume" not in prov["argv"]
    assert all("--resume" in r["argv"] for r in prov.get("resumes", []))


def test_the_resume_line_is_shell_quoted(tmp_path, monkeypatch, capsys):
    """A run name with a space pastes back: the printed --resume command is shell-quoted; SIGTERM's code is
    143."""

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "_run", interrupted)
    monkeypatch.setattr(runner, "_refusal", lambda *a: None)
    monkeypatch.setattr(runner, "run_folder_state", lambda d: "resumable")  # as after a checkpoint
    assert cli.train_main([*TINY, *SHORT, "--out", str(tmp_path), "--run-name", "my run"]) == 130
    line = _one_line(capsys.readouterr().err)
    assert f"--out {tmp_path} --run-name 'my run'`" in line
    assert not (tmp_path / "my run" / LOCK_NAME).exists()  # released

    def terminated(*a, **k):
        from sspdqn_jax.run.interrupts import Interrupted

        raise Interrupted(signal.SIGTERM)

    monkeypatch.setattr(runner, "_run", terminated)
    assert cli.train_main([*TINY, *SHORT, "--out", str(tmp_path), "--run-name", "my run"]) == 143


def test_a_signal_while_jax_loads_is_held_until_the_import_is_done(tmp_path, monkeypatch):
    """JAX's extension modules cannot unwind an exception raised while they load (a signal there aborted the
    process, exit -6): the command line holds SIGINT / SIGTERM over the env check and the JAX import, then
    raises it, before the run starts."""
    from sspdqn_jax import api
    from sspdqn_jax.agents import tasks
    from sspdqn_jax.run import interrupts

    reached, started = [], []

    def signal_during_the_imports(env):
        os.kill(os.getpid(), signal.SIGTERM)
        reached.append(env)  # without the hold, the handler raises before this line

    monkeypatch.setattr(tasks, "check_available", signal_during_the_imports)
    monkeypatch.setattr(api, "run", lambda *a, **k: started.append(a))
    previous = {s: signal.getsignal(s) for s in interrupts.SIGNALS}
    interrupts.install()
    try:
        with pytest.raises(interrupts.Interrupted) as e:
            cli.run_cli([*TINY, "--out", str(tmp_path), "--run-name", "held"])
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    assert e.value.signum == signal.SIGTERM
    assert reached and not started
