"""`train.py --distributed` with 2 real processes (jax.distributed, gloo CPU collectives) on one machine.

Each process gets 2 CPU devices, so the run's mesh has 4 devices over 2 processes; the results process 0
gathers and writes must equal a 1-process run on 4 forced CPU devices bit for bit (the same per-device
program; docs/sharding.md). Everything runs in subprocesses: XLA flags and jax.distributed must be set before
jax initialises.
"""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT = 900  # seconds per subprocess; compiling dominates (about 1.5 CPU-minutes per process unloaded)

TINY = [
    "--grid-size", "5", "--density", "0.1", "--episodes", "6", "--max-steps", "10", "--seeds", "1",
    "--variants", "dqn,ss,ss_per", "--eval-episodes", "4", "--chunk-steps", "20", "--learning-starts", "32",
    "--buffer", "64", "--batch-size", "16", "--no-progress", "--no-figures", "--checkpoint-seconds", "0",
]  # fmt: skip


def _gloo_reason() -> str | None:
    opt = jax.config.values.get("jax_cpu_collectives_implementation", "missing")
    if opt == "missing":
        return "this jax has no jax_cpu_collectives_implementation option (no CPU cross-process collectives)"
    try:
        from jax._src.lib import _jax  # noqa: F401  (the module that carries the gloo collectives)

        if not hasattr(_jax, "make_gloo_tcp_collectives"):
            return "this jaxlib was built without gloo CPU collectives"
    except ImportError:
        pass
    try:
        socket.socket().close()
    except OSError as e:
        return f"no sockets for the coordinator: {e}"
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(n_devices: int) -> dict:
    env = dict(os.environ)
    env.update(
        JAX_PLATFORMS="cpu",
        JAX_NUM_CPU_DEVICES=str(n_devices),
        JAX_CPU_COLLECTIVES_IMPLEMENTATION="gloo",
        PYTHONPATH=f"{ROOT}{os.pathsep}{env.get('PYTHONPATH', '')}",
        JAX_COMPILATION_CACHE_DIR=os.environ.get("SSPDQN_TEST_JAX_CACHE", "/tmp/sspdqn-jax-test-cache"),
        JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.5",
    )
    env.pop("XLA_FLAGS", None)
    return env


def _load(run_dir: Path) -> dict:
    out = {}
    for f in ("metrics.npz", "eval.npz"):
        with np.load(run_dir / f) as z:
            out.update({f"{f}:{k}": z[k] for k in z.files})
    return out


@pytest.mark.slow
@pytest.mark.skipif(_gloo_reason() is not None, reason=str(_gloo_reason()))
def test_two_processes_equal_one_process(tmp_path):
    port = _free_port()
    dist = [
        sys.executable, "train.py", *TINY, "--out", str(tmp_path), "--run-name", "mh", "--distributed",
        "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
    ]  # fmt: skip
    logs = [tmp_path / f"process{i}.log" for i in range(2)]
    procs = []
    try:
        for i in range(2):
            with open(logs[i], "w") as log:  # files, not pipes: nobody reads a pipe while the reference runs
                procs.append(
                    subprocess.Popen(
                        [*dist, "--process-id", str(i)],
                        cwd=ROOT,
                        env=_env(2),
                        stdout=log,
                        stderr=subprocess.STDOUT,
                    )
                )
        # The 1-process reference, meanwhile: the same 4-device mesh on one process.
        ref = subprocess.run(
            [
                sys.executable,
                "train.py",
                *TINY,
                "--out",
                str(tmp_path),
                *("--run-name", "ref", "--devices", "4"),
            ],
            cwd=ROOT,
            env=_env(4),
            capture_output=True,
            text=True,
            timeout=TIMEOUT,
        )
        for p in procs:
            p.wait(timeout=TIMEOUT)
    finally:
        for p in procs:  # SIGKILL: jax.distributed treats SIGTERM as a preemption notice
            if p.poll() is None:
                p.kill()
                p.wait()
    out = [f.read_text() for f in logs]
    for i, p in enumerate(procs):
        assert p.returncode == 0, f"process {i}:\n{out[i][-4000:]}"
    assert ref.returncode == 0, ref.stdout[-2000:] + ref.stderr[-4000:]
    assert "wrote" in out[0] and "wrote" not in out[1], "only process 0 reports (and writes) the results"

    mh, one = tmp_path / "mh", tmp_path / "ref"
    cfg = json.loads((mh / "config.json").read_text())
    assert cfg["experiment"]["devices"] == 4 and cfg["provenance"]["processes"] == 2
    assert json.loads((one / "config.json").read_text())["provenance"]["processes"] == 1
    assert (mh / "agents.json").read_text() == (one / "agents.json").read_text()
    assert (mh / "episodes.csv").read_text() == (one / "episodes.csv").read_text()
    # the trained networks, bit for bit (the exported policies: the checkpoints are gone after a finished run)
    pols = sorted(p.name for p in (one / "policies").glob("*.msgpack"))
    assert len(pols) == 3 and pols == sorted(p.name for p in (mh / "policies").glob("*.msgpack"))
    for name in pols:
        assert (mh / "policies" / name).read_bytes() == (one / "policies" / name).read_bytes(), name
    assert not [f.name for f in mh.rglob(".*")], "no temporary files left behind"
    got, want = _load(mh), _load(one)
    assert got.keys() == want.keys()
    assert got["metrics.npz:written"].shape == (3, 6) and got["metrics.npz:written"].all()
    assert got["eval.npz:success"].shape[0] == 3
    for k in want:
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)
    # summary.json equal too, but for the measured planning time (wall-clock)
    drop = lambda rows: [{k: v for k, v in r.items() if k != "planning_time_ms"} for r in rows]
    s_mh, s_one = (json.loads((d / "summary.json").read_text()) for d in (mh, one))
    for part in ("groups", "per_agent"):
        assert json.dumps(drop(s_mh[part])) == json.dumps(drop(s_one[part])), part
