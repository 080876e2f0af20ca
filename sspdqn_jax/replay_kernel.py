"""XLA:CPU FFI kernels for the replay step: `replay.sample` and `replay.update_priorities` in two calls.

On XLA:CPU every small op of the replay step is a runtime thunk of its own (~1 us each, ~40 per step: the
four-level descent, the quota and weight arithmetic, the scatters), so the step was kernel-count bound, not
work bound (benchmarks/RESULTS-replay.md). `kernels/replay_cpu.c` does the same arithmetic as the XLA path
as plain loops; this module compiles it once per jaxlib version with the system C compiler (plain C
against XLA FFI's C header, well under a second), caches the shared library, registers both handlers with
XLA and exposes them as `jax.ffi` calls. `replay.sample(impl="auto")` takes them on CPU when they are
available and falls back to the XLA path otherwise (no compiler, `SSPDQN_CPU_KERNEL=0`); GPUs always run
the XLA path.

Environment: `SSPDQN_CPU_KERNEL=0` disables the kernels; `SSPDQN_KERNEL_CACHE` sets the cache directory
(default `$XDG_CACHE_HOME/sspdqn_jax` or `~/.cache/sspdqn_jax`); `CC` picks the compiler (default `cc`).
"""

import ctypes
import hashlib
import os
import pathlib
import subprocess
import tempfile
import threading

import jax
import jax.numpy as jnp
import jaxlib

_SRC = pathlib.Path(__file__).with_name("kernels") / "replay_cpu.c"
# No fast-math and no FP contraction: the kernels' float results must not depend on the machine.
_FLAGS = ("-O3", "-std=c11", "-fPIC", "-shared", "-fno-fast-math", "-ffp-contract=off")
_TARGETS = ("sspdqn_replay_sample", "sspdqn_replay_update")
_lock = threading.Lock()
_status: dict = {}  # "ok": bool, "detail": str; filled by the first `available()`

# Static limits of the kernels (stack arrays in replay_cpu.c); larger shapes take the XLA path.
MAX_ROW = 4096  # fan-out k and number of groups
MAX_UPDATE = 1024  # draws per update_priorities call


def _cache_dir() -> pathlib.Path:
    if os.environ.get("SSPDQN_KERNEL_CACHE"):
        return pathlib.Path(os.environ["SSPDQN_KERNEL_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base) / "sspdqn_jax"


def _build() -> pathlib.Path:
    """Compiles replay_cpu.c (once per source, compiler and jaxlib version) and returns the library path."""
    cc = os.environ.get("CC", "cc")
    include = jax.ffi.include_dir()
    tag = hashlib.sha256(
        b"\0".join([_SRC.read_bytes(), cc.encode(), " ".join(_FLAGS).encode(), jaxlib.__version__.encode()])
    ).hexdigest()[:16]
    out = _cache_dir() / f"replay_cpu-{tag}.so"
    if out.exists():
        return out
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError:  # read-only home: build into a private temporary folder instead
        out = pathlib.Path(tempfile.mkdtemp(prefix="sspdqn_jax-")) / out.name
    tmp = out.with_name(f"{out.name}.{os.getpid()}.tmp")
    cmd = [cc, *_FLAGS, "-I", include, "-o", str(tmp), str(_SRC), "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr[-2000:]}")
    os.replace(tmp, out)  # atomic: a concurrent process sees the old state or the whole library
    return out


def available() -> bool:
    """True when the CPU kernels are compiled and registered with XLA (tried once per process)."""
    with _lock:
        if not _status:
            if os.environ.get("SSPDQN_CPU_KERNEL", "1") == "0":
                _status.update(ok=False, detail="disabled by SSPDQN_CPU_KERNEL=0")
            else:
                try:
                    lib = ctypes.cdll.LoadLibrary(str(_build()))
                    for name in _TARGETS:
                        jax.ffi.register_ffi_target(
                            name, jax.ffi.pycapsule(getattr(lib, name)), platform="cpu"
                        )
                    _status.update(ok=True, detail=f"compiled kernels {lib._name}")
                except Exception as e:  # any failure to build or register: the XLA path serves instead
                    _status.update(ok=False, detail=f"not available: {type(e).__name__}: {e}")
        return _status["ok"]


def status() -> str:
    """One line on whether the kernels are in use and why (for logs and benchmark tables)."""
    available()
    return _status["detail"]


def sample_call(key_data, pa, block_mass, tier_count, count, tier_mean_td, params_vec, batch_size: int):
    """(indices i32[B], weights f32[B], tiers i32[B]) drawn by the kernel; see replay._sample_kernel."""
    out = (
        jax.ShapeDtypeStruct((batch_size,), jnp.int32),
        jax.ShapeDtypeStruct((batch_size,), jnp.float32),
        jax.ShapeDtypeStruct((batch_size,), jnp.int32),
    )
    call = jax.ffi.ffi_call(_TARGETS[0], out, vmap_method="broadcast_all")
    return call(key_data, pa, block_mass, tier_count, count, tier_mean_td, params_vec)


def update_call(
    priority, pa, block_mass, tier_count, max_priority, tier_mean_td, indices, td, tiers, params_vec
):
    """The six updated state arrays, written in place (aliased); see replay._update_kernel."""
    state = (priority, pa, block_mass, tier_count, max_priority, tier_mean_td)
    out = tuple(jax.ShapeDtypeStruct(x.shape, x.dtype) for x in state)
    call = jax.ffi.ffi_call(
        _TARGETS[1], out, vmap_method="broadcast_all", input_output_aliases={i: i for i in range(6)}
    )
    return call(*state, indices, td, tiers, params_vec)
