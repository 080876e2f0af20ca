"""The CPU kernels of `replay_kernel` against the XLA path of `replay`: same draws from the same key and
state, the same priority update, under vmap; the impl switch, its errors and its fallback."""

import functools
import os
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sspdqn_jax import replay, replay_kernel

EXAMPLE = {"obs": jnp.zeros((3,), jnp.float32), "reward": jnp.float32(0.0)}

if shutil.which(os.environ.get("CC", "cc")) is None:  # the kernels need a C compiler; without, XLA only
    pytest.skip("no C compiler: replay falls back to the XLA path", allow_module_level=True)
if os.environ.get("SSPDQN_CPU_KERNEL") == "0":
    pytest.skip("CPU kernels disabled by SSPDQN_CPU_KERNEL=0", allow_module_level=True)


def test_kernels_build_and_register():
    assert replay_kernel.available(), replay_kernel.status()
    assert "compiled" in replay_kernel.status()


def random_state(params, capacity, seed, fill=None):
    """A buffer with `fill` slots written (uneven tiers), then every slot updated with new TD errors."""
    rng = np.random.default_rng(seed)
    n = capacity if fill is None else fill
    state = replay.init(EXAMPLE, capacity)
    tr = {
        "obs": jnp.asarray(rng.normal(size=(n, 3)), jnp.float32),
        "reward": jnp.arange(n, dtype=jnp.float32),
    }
    state = jax.jit(replay.add)(state, tr, jnp.asarray(rng.exponential(0.5, n), jnp.float32), params)
    td = jnp.asarray(rng.exponential(0.5, n) * 10.0 ** rng.uniform(-2, 1, n), jnp.float32)
    return jax.jit(replay.update_priorities, static_argnames="impl")(
        state, jnp.arange(n), td, params, impl="xla"
    )


sample_impl = jax.jit(replay.sample, static_argnames=("batch_size", "impl"))
update_impl = jax.jit(replay.update_priorities, static_argnames="impl")


@pytest.mark.parametrize("name", ["dqn", "per", "ss", "ss_per"])
@pytest.mark.parametrize("capacity, fill", [(10_000, None), (1000, 700), (80, 50)])
def test_kernel_draws_what_xla_draws(name, capacity, fill):
    rp = replay.PRESETS[name]
    if name == "ss_per":
        rp = rp.replace(is_mode=jnp.int32(replay.IS_MODES["global"]), beta=jnp.float32(0.7))
    state = random_state(rp, capacity, seed=capacity, fill=fill)
    same = []
    for i in range(8):
        key = jax.random.key(i)
        a = sample_impl(key, state, batch_size=64, params=rp, impl="xla")
        b = sample_impl(key, state, batch_size=64, params=rp, impl="kernel")
        np.testing.assert_array_equal(a.tiers, b.tiers)
        eq = np.asarray(a.indices) == np.asarray(b.indices)
        same.append(eq.mean())
        np.testing.assert_allclose(np.asarray(a.weights)[eq], np.asarray(b.weights)[eq], rtol=2e-6)
        np.testing.assert_array_equal(b.transitions["reward"], np.asarray(state.storage["reward"])[b.indices])
    # Block sums are summed in another order (rounding), so a uniform within an ulp of a boundary may
    # pick the neighbour; with alpha = 0 every mass is an integer and the draws must be identical.
    assert np.mean(same) >= (1.0 if name in ("dqn", "ss") else 0.99), same


@pytest.mark.parametrize("retier", [1.0, 0.0])
@pytest.mark.parametrize("with_tiers", [True, False])
def test_kernel_update_equals_xla(retier, with_tiers):
    rp = replay.PRESETS["ss_per"].replace(retier=jnp.float32(retier))
    state = random_state(rp, 1000, seed=3, fill=800)
    smp = sample_impl(jax.random.key(1), state, batch_size=64, params=rp, impl="xla")
    idx = smp.indices.at[5].set(smp.indices[9]).at[40].set(999)  # a duplicate and an unwritten slot
    td = jax.random.normal(jax.random.key(2), (64,)) * 2.0
    tiers = smp.tiers if with_tiers else None
    a = update_impl(state, idx, td, rp, tiers, impl="xla")
    b = update_impl(state, idx, td, rp, tiers, impl="kernel")
    for field in ("priority", "pa", "tier_count", "max_priority", "insert_pos", "count"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    np.testing.assert_allclose(a.block_mass, b.block_mass, rtol=2e-6)
    np.testing.assert_allclose(a.tier_mean_td, b.tier_mean_td, rtol=2e-6)
    assert not np.array_equal(a.pa, state.pa)  # the update did something
    np.testing.assert_allclose(b.block_mass, np.asarray(b.pa, np.float64).sum(-1), rtol=2e-6)


def test_kernel_under_nested_vmap_equals_each_alone():
    names = ["dqn", "per", "ss", "ss_per"]
    params = replay.stack_params([replay.PRESETS[n] for n in names])
    states = [random_state(replay.PRESETS[n], 300, seed=i) for i, n in enumerate(names)]
    stack = jax.tree.map(lambda *x: jnp.stack(x).reshape((2, 2) + x[0].shape), *states)
    params = jax.tree.map(lambda x: x.reshape((2, 2) + x.shape[1:]), params)
    keys = jax.random.split(jax.random.key(0), 4).reshape(2, 2)

    def step(key, state, rp):
        smp = replay.sample(key, state, 16, rp, impl="kernel")
        td = jnp.linspace(0.0, 2.0, 16)
        new = replay.update_priorities(state, smp.indices, td, rp, smp.tiers, impl="kernel")
        return smp.indices, smp.weights, new.pa, new.block_mass, new.tier_mean_td

    out = jax.jit(jax.vmap(jax.vmap(step)))(keys, stack, params)
    for i in range(4):
        r, c = divmod(i, 2)
        rp = jax.tree.map(lambda x, r=r, c=c: x[r, c], params)
        alone = jax.jit(step)(keys[r, c], states[i], rp)
        for x, y in zip(alone, out, strict=True):
            np.testing.assert_array_equal(x, y[r, c])


def test_impl_switch_errors():
    rp = replay.PRESETS["ss_per"]
    state = random_state(rp, 100, seed=0)
    key = jax.random.key(0)
    with pytest.raises(ValueError, match="impl must be one of"):
        replay.sample(key, state, 8, rp, impl="c")
    with pytest.raises(ValueError, match="impl must be one of"):
        replay.update_priorities(state, jnp.arange(4), jnp.ones(4), rp, impl="fast")
    with pytest.raises(ValueError, match='impl="kernel" cannot'):
        replay.sample(key, state, 8, rp, search_method="scan", impl="kernel")
    with pytest.raises(ValueError, match='impl="kernel" cannot'):
        replay.sample(key, state, 8, rp, search_method="race", impl="kernel")
    with pytest.raises(ValueError, match='impl="kernel" cannot'):
        replay.sample(jax.random.key(0, impl="rbg"), state, 8, rp, impl="kernel")
    big = replay_kernel.MAX_UPDATE + 1
    with pytest.raises(ValueError, match='impl="kernel" cannot'):
        replay.update_priorities(
            replay.init(EXAMPLE, big), jnp.arange(big), jnp.ones(big), rp, impl="kernel"
        )  # fmt: skip
    # "auto" takes the XLA path where the kernel does not apply, with the same law (tested elsewhere).
    smp = jax.jit(functools.partial(replay.sample, search_method="scan"), static_argnums=2)(key, state, 8, rp)
    assert smp.indices.shape == (8,)


SCRIPT = """
import jax, jax.numpy as jnp
from sspdqn_jax import replay, replay_kernel
rp = replay.PRESETS["ss_per"]
st = replay.add(replay.init({"r": jnp.float32(0)}, 64), {"r": jnp.arange(64.0)}, jnp.linspace(0, 1, 64), rp)
s = jax.jit(replay.sample, static_argnums=2)(jax.random.key(0), st, 8, rp)
print(replay_kernel.available(), int(s.indices.sum()), replay_kernel.status())
try:
    replay.sample(jax.random.key(0), st, 8, rp, impl="kernel")
except RuntimeError as e:
    print("RuntimeError", e)
"""


@pytest.mark.parametrize("env", [{"SSPDQN_CPU_KERNEL": "0"}, {"CC": "/nonexistent/cc"}])
def test_without_kernels_auto_falls_back_to_xla(env, tmp_path):
    # A fresh process (the kernels are tried once per process), with an empty kernel cache.
    env = os.environ | env | {"SSPDQN_KERNEL_CACHE": str(tmp_path), "JAX_PLATFORMS": "cpu"}
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    first, second = done.stdout.strip().splitlines()[-2:]
    assert first.startswith("False ")
    assert second.startswith('RuntimeError impl="kernel": CPU kernels ')
    assert ("disabled by SSPDQN_CPU_KERNEL=0" if "SSPDQN_CPU_KERNEL" in env else "/nonexistent/cc") in second
    # The same draw as the XLA path in this process.
    rp = replay.PRESETS["ss_per"]
    st = replay.add(
        replay.init({"r": jnp.float32(0)}, 64), {"r": jnp.arange(64.0)}, jnp.linspace(0, 1, 64), rp
    )
    want = jax.jit(replay.sample, static_argnums=(2, 4, 5))(
        jax.random.key(0), st, 8, rp, "compare_all", "xla"
    )
    assert int(first.split()[1]) == int(want.indices.sum())


# ---------------------------------------------------------------- the Pallas (GPU) kernels, on this CPU

xla_draw = jax.jit(
    functools.partial(replay._draw_tree, search_method="compare_all"), static_argnames="batch_size"
)


@pytest.mark.parametrize("gather", ["lane", "tile", "grid"])
@pytest.mark.parametrize("name,capacity", [("dqn", 1000), ("per", 1000), ("ss_per", 1000), ("ss_per", 4096)])
def test_pallas_kernel_draws_what_xla_draws_in_interpret_mode(name, capacity, gather, monkeypatch):
    # Fan-out 6 at 1,000 slots (tiles padded to 8 lanes, masked), 8 at 4,096 (no padding).
    monkeypatch.setenv("SSPDQN_PALLAS_GATHER", gather)
    pallas_draw = jax.jit(
        functools.partial(replay._draw_kernel, backend="cuda", interpret=True), static_argnames="batch_size"
    )  # a new jit per mode: the mode is read at trace time
    rp = replay.PRESETS[name]
    state = random_state(rp, capacity, seed=7, fill=600)
    for i in range(3):
        a = xla_draw(jax.random.key(i), state, rp, batch_size=64)
        b = pallas_draw(jax.random.key(i), state, rp, batch_size=64)
        np.testing.assert_array_equal(a[2], b[2])
        eq = np.asarray(a[0]) == np.asarray(b[0])
        assert eq.mean() >= 0.98, eq.mean()
        np.testing.assert_allclose(np.asarray(a[1])[eq], np.asarray(b[1])[eq], rtol=1e-5)


@pytest.mark.parametrize(
    "gather,refresh,writer,retier",
    [
        ("lane", "kernel", 0, True),
        ("tile", "kernel", 0, True),
        ("grid", "kernel", 0, True),
        ("grid", "fused", 0, True),
        ("grid", "fused", -1, True),
        ("grid", "fused", 0, False),
        ("grid", "fused", -1, False),
    ],
)
def test_pallas_kernel_update_equals_xla_in_interpret_mode(gather, refresh, writer, retier, monkeypatch):
    # grid + fused: one program writes the slots while the others refresh the draws' blocks; the
    # interpreter runs programs in order, so with the writer first the others read the slots after the
    # writes, with the writer last (-1) before them: both orders must give the same update, with and
    # without retiering (the refresh reads a written slot's tier back only when it is kept).
    from sspdqn_jax import replay_gpu

    monkeypatch.setenv("SSPDQN_PALLAS_GATHER", gather)
    monkeypatch.setenv("SSPDQN_PALLAS_REFRESH", refresh)
    monkeypatch.setattr(replay_gpu, "_WRITER", writer)
    rp = replay.PRESETS["ss_per"].replace(retier=jnp.float32(1.0 if retier else 0.0))
    state = random_state(rp, 1000, seed=8, fill=800)
    idx = xla_draw(jax.random.key(1), state, rp, batch_size=64)[0]
    idx = idx.at[5].set(idx[9]).at[40].set(999)  # a duplicate and an unwritten slot
    td = jax.random.normal(jax.random.key(2), (64,)) * 2.0
    tiers = jnp.full((64,), -1, jnp.int32)
    a = jax.jit(replay._update_xla)(state, idx, td, tiers, rp)
    b = jax.jit(functools.partial(replay._update_kernel, backend="cuda", interpret=True))(
        state, idx, td, tiers, rp
    )
    for field in ("priority", "tier_count", "max_priority", "tier_mean_td"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    np.testing.assert_allclose(a.pa, b.pa, rtol=1e-6)  # exp(alpha log p) against XLA's pow
    np.testing.assert_allclose(a.block_mass, b.block_mass, rtol=2e-6)


@pytest.mark.parametrize(
    "gather,refresh,kernels", [("lane", "kernel", 2), ("grid", "kernel", 3), ("grid", "fused", 2)]
)
def test_pallas_kernels_lower_to_triton_for_cuda(gather, refresh, kernels, monkeypatch):
    # Lowering for a GPU needs no GPU: this runs Pallas' Triton lowering (its shape and type rules) here,
    # alone and under vmap (a grid axis), so the GPU path cannot break unnoticed on a CPU-only CI.
    from jax import export

    monkeypatch.setenv("SSPDQN_PALLAS_GATHER", gather)
    monkeypatch.setenv("SSPDQN_PALLAS_REFRESH", refresh)
    rp = replay.PRESETS["ss_per"]
    state = replay.init(EXAMPLE, 10_000)

    def step(key, st):
        ix, w, t = replay._draw_kernel(key, st, rp, 64, backend="cuda")
        return replay._update_kernel(st, ix, w, t, rp, backend="cuda").block_mass

    checks = [export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")]
    for fn, args in [(step, (jax.random.key(0), state)),
                     (jax.vmap(step), (jax.random.split(jax.random.key(0), 3), jax.tree.map(lambda x: jnp.stack([x] * 3), state)))]:  # fmt: skip
        text = export.export(jax.jit(fn), platforms=["cuda"], disabled_checks=checks)(*args).mlir_module()
        # lane: one sample kernel, one update kernel; grid: + the block refresh, unless fused
        assert text.count("xla.gpu.triton") == kernels


@pytest.mark.parametrize("refresh", ["kernel", "fused"])
def test_pallas_grid_kernels_under_vmap_equal_each_alone(refresh, monkeypatch):
    # The grid kernels index their outputs by program id; vmap prepends a grid axis, which must not shift it.
    monkeypatch.setenv("SSPDQN_PALLAS_GATHER", "grid")
    monkeypatch.setenv("SSPDQN_PALLAS_REFRESH", refresh)
    names = list(replay.PRESETS)
    params = [replay.PRESETS[n] for n in names]
    states = [random_state(p, 1000, seed=5 + i, fill=700) for i, p in enumerate(params)]
    keys = jax.random.split(jax.random.key(9), len(names))

    def step(key, st, rp):
        ix, w, t = replay._draw_kernel(key, st, rp, 64, backend="cuda", interpret=True)
        td = jax.random.normal(key, (64,))
        new = replay._update_kernel(st, ix, td, t, rp, backend="cuda", interpret=True)
        return ix, w, t, new.block_mass, new.tier_count

    stacked = jax.tree.map(lambda *x: jnp.stack(x), *states)
    both = jax.jit(jax.vmap(step))(keys, stacked, replay.stack_params(params))
    one = jax.jit(step)
    for i in range(len(names)):
        alone = one(keys[i], states[i], params[i])
        for j in (0, 2, 4):  # indices, tiers, counts: exact
            np.testing.assert_array_equal(alone[j], both[j][i])
        for j in (1, 3):  # weights, block sums: the interpreter's vmapped sums may round differently
            np.testing.assert_allclose(alone[j], both[j][i], rtol=1e-6)


def test_pallas_kernels_gather_in_tiles(monkeypatch):
    # Triton's compile time grows superlinearly with the number of gathers in a kernel (the unrolled tree
    # took ~50 s to compile at 10k slots on an H100 host): with SSPDQN_PALLAS_GATHER=tile each sum of a
    # level is one [B, k] tile gather.
    reg = pytest.importorskip("jax._src.pallas.triton.pallas_call_registration")
    if not hasattr(getattr(reg, "lowering", None), "lower_jaxpr_to_triton_module"):
        pytest.skip("this jax lowers Pallas to Triton differently")
    from jax import export

    loads, orig = {}, reg.lowering.lower_jaxpr_to_triton_module

    def count(*a, **k):
        res = orig(*a, **k)
        asm = res.module.operation.get_asm()
        loads[asm.split("tt.func public @")[1].split("(")[0]] = asm.count("= tt.load")
        return res

    monkeypatch.setattr(reg.lowering, "lower_jaxpr_to_triton_module", count)
    monkeypatch.setenv("SSPDQN_PALLAS_GATHER", "tile")
    rp = replay.PRESETS["ss_per"]
    state = replay.init(EXAMPLE, 10_000)  # fan-out 10: 10 groups of 10 blocks of 10 x 10 slots

    def step(key, st):
        ix, w, t = replay._draw_kernel(key, st, rp, 64, backend="cuda")
        return replay._update_kernel(st, ix, w, t, rp, backend="cuda").block_mass

    checks = [export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")]
    export.export(jax.jit(step), platforms=["cuda"], disabled_checks=checks)(jax.random.key(0), state)
    assert set(loads) == {"sspdqn_replay_sample", "sspdqn_replay_update"}, loads
    # 65 and 51 with tiles ("lane": 245 and 231), most of them scalar parameter loads.
    assert loads["sspdqn_replay_sample"] <= 80 and loads["sspdqn_replay_update"] <= 64, loads


def test_pallas_gather_mode_is_checked(monkeypatch):
    from sspdqn_jax import replay_gpu

    monkeypatch.setenv("SSPDQN_PALLAS_GATHER", "tiles")
    with pytest.raises(ValueError, match="SSPDQN_PALLAS_GATHER"):
        replay_gpu._mode()
    monkeypatch.setenv("SSPDQN_PALLAS_REFRESH", "fuse")
    with pytest.raises(ValueError, match="SSPDQN_PALLAS_REFRESH"):
        replay_gpu._fused_refresh()


def test_unwritable_cache_builds_in_a_temporary_folder(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("")  # a file where the cache folder should be: mkdir fails
    monkeypatch.setenv("SSPDQN_KERNEL_CACHE", str(blocker / "cache"))
    lib = replay_kernel._build()
    assert lib.exists() and not str(lib).startswith(str(blocker))


def test_auto_takes_the_grid_kernels_on_a_gpu(monkeypatch):
    # Static dispatch only (no GPU here): "auto" takes the Pallas kernels of the default grid design where
    # they fit, not the slow-to-compile lane/tile designs, and SSPDQN_GPU_KERNEL=0 turns them off.
    from sspdqn_jax import replay_gpu

    state = replay.init(EXAMPLE, 1000)
    monkeypatch.setattr(replay.jax, "default_backend", lambda: "gpu")
    monkeypatch.delenv("SSPDQN_PALLAS_GATHER", raising=False)
    monkeypatch.delenv("SSPDQN_GPU_KERNEL", raising=False)
    assert replay_gpu.auto()
    assert replay._kernel_branches("auto", state, False, True, "sample") == ("cuda",)
    assert replay._kernel_branches("auto", state, False, False, "sample") == ()  # shapes past the limits
    assert replay._kernel_branches("xla", state, False, True, "sample") == ()
    monkeypatch.setenv("SSPDQN_PALLAS_GATHER", "lane")
    assert replay._kernel_branches("auto", state, False, True, "sample") == ()
    assert replay._kernel_branches("kernel", state, False, True, "sample") == ("cuda",)
    monkeypatch.setenv("SSPDQN_PALLAS_GATHER", "grid")
    monkeypatch.setenv("SSPDQN_GPU_KERNEL", "0")
    assert replay._kernel_branches("auto", state, False, True, "sample") == ()


def test_grid_choose_row_matches_the_xla_choice_and_never_picks_a_zero_child():
    # The grid kernels' per-row choice (plain jnp, so it runs here as it is): the same child as
    # replay._choose for rows with zero children, an all-zero row and uniforms at 0 and just below 1.
    from sspdqn_jax import replay_gpu

    rng = np.random.default_rng(3)
    x = rng.exponential(size=(200, 16)).astype(np.float32) * (rng.random((200, 16)) < 0.6)
    x[0] = 0.0
    x[1, :] = 0.0
    x[1, 15] = 1.0
    u = rng.random(200).astype(np.float32)
    u[:60:3], u[1:60:3] = 0.0, np.float32(1.0) - np.finfo(np.float32).epsneg
    want = np.asarray(replay._choose(jnp.asarray(x), jnp.asarray(u), "compare_all"))
    got = np.asarray(jax.vmap(replay_gpu._choose_row)(jnp.asarray(x), jnp.asarray(u)))
    np.testing.assert_array_equal(got, want)
    has = x.sum(axis=1) > 0
    assert (x[np.arange(200), got][has] > 0).all() and got[0] == 0 and got[1] == 15


def _floor_modules(monkeypatch):
    """benchmarks/bench_replay.py and benchmarks/gpu/kernel_floor.py, imported."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "benchmarks"
    monkeypatch.syspath_prepend(str(root))
    monkeypatch.syspath_prepend(str(root / "gpu"))
    import bench_replay as br
    import kernel_floor as kf

    return br, kf


def _triton_calls(kf, monkeypatch, row, carry) -> int:
    """How many Triton calls kernel_floor's step of `row` lowers to for cuda (the GPU kernels, spin loops
    included; checked here, not on the GPU)."""
    from jax import export

    monkeypatch.setattr(kf, "on_gpu", lambda: True)
    checks = [export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")]
    text = export.export(jax.jit(kf.runner(64, 1, row)), platforms=["cuda"], disabled_checks=checks)(
        carry, jax.random.key(1)
    ).mlir_module()
    monkeypatch.setattr(kf, "on_gpu", lambda: False)
    return text.count("xla.gpu.triton")


def _floor_storage(br):
    """The floor script's transitions at 10k slots, and leaves of p^alpha for its kernels to update."""
    key = jax.random.key(0)
    storage = br.random_batch(key, br.transition_example((7, 7, 2), 6), 10_000)
    return storage, jax.random.uniform(key, (10_000,))


def test_kernel_floor_grid_shapes_do_what_the_benchmark_says(monkeypatch):
    # benchmarks/gpu/kernel_floor.py's "grid shapes" row, in interpret mode: the update-shaped kernel stores
    # each draw's (weighted) TD error in its slot and its block's leaf sum in the block's mass, and the
    # step lowers to exactly the two Triton calls the row is meant to time.
    br, kf = _floor_modules(monkeypatch)
    storage, pa0 = _floor_storage(br)
    carry = (storage, jnp.int32(10_000), jnp.float32(0), (pa0, jnp.zeros((100,), jnp.float32)))
    (_, _, acc, (pa, bm)), _ = jax.jit(kf.runner(64, 1, 3))(carry, jax.random.key(1))
    changed = np.flatnonzero(np.asarray(pa) != np.asarray(pa0))
    assert 0 < changed.size <= 64 and np.isfinite(float(acc))
    blocks = np.unique(changed // 100)
    np.testing.assert_allclose(
        np.asarray(bm)[blocks], np.asarray(pa).reshape(100, 100)[blocks].sum(1), rtol=1e-5
    )
    assert (np.asarray(bm)[np.setdiff1d(np.arange(100), blocks)] == 0).all() or blocks.size == 100
    assert _triton_calls(kf, monkeypatch, 3, carry) == 2


def test_kernel_floor_one_kernel_shapes_do_what_the_benchmark_says(monkeypatch):
    # kernel_floor.py's one-kernel rows, in interpret mode: the kernel applies the last batch's update
    # (slots, block sums), draws the next batch inside the buffer, divides the weights by their maximum,
    # and (B programs) arrives at two barriers per program; each step lowers to one Triton call.
    br, kf = _floor_modules(monkeypatch)
    storage, pa0 = _floor_storage(br)
    pidx = jax.random.randint(jax.random.key(2), (64,), 0, 10_000)
    one = (pa0, jnp.zeros((100,), jnp.float32), jnp.zeros((2,), jnp.int32), pidx, jnp.full((64,), 7.0))
    carry = (storage, jnp.int32(10_000), jnp.float32(0), one)
    for row, arrivals in ((4, 128), (5, 1)):
        (_, _, acc, (pa, bm, ctr, idx, _)), _ = jax.jit(kf.runner(64, 1, row))(carry, jax.random.key(1))
        pa, bm, idx = np.asarray(pa), np.asarray(bm), np.asarray(idx)
        np.testing.assert_array_equal(np.flatnonzero(pa != np.asarray(pa0)), np.unique(np.asarray(pidx)))
        assert (pa[np.asarray(pidx)] == 7.0).all()
        blocks = np.unique(np.asarray(pidx) // 100)
        np.testing.assert_allclose(bm[blocks], pa.reshape(100, 100)[blocks].sum(1), rtol=1e-5)
        assert ((0 <= idx) & (idx < 10_000)).all() and np.isfinite(float(acc)), row
        assert int(ctr[0]) == arrivals and int(ctr[1]) == 0, row
        assert _triton_calls(kf, monkeypatch, row, carry) == 1, row


def test_kernel_floor_lean_kernel_does_the_replay_step(monkeypatch):
    # kernel_floor.py's lean one-kernel rows, in interpret mode: the last batch's slots take p^alpha of
    # their TD error in the tier it names (the other tiers' leaves zeroed), the tier sizes, the batch's
    # per-tier mean |delta|, the max priority and every touched block's sums follow; the next draw is
    # a slot with mass; three barriers per program (two when XLA takes the weights' maximum); one Triton
    # call per step.
    br, kf = _floor_modules(monkeypatch)
    storage, _ = _floor_storage(br)
    state = kf.lean_state(jax.random.key(3), 10_000, 64)
    pidx = jax.random.permutation(jax.random.key(2), 10_000)[:64]
    ptd = jnp.where(jnp.arange(64) < 40, 0.9, 0.1)  # 40 go to tier H, 24 to tier L
    state = (*state[:5], pidx, ptd)
    carry = (storage, jnp.int32(10_000), jnp.float32(0), state)
    for row, barriers in ((6, 3), (7, 2)):  # the weights normalised in the kernel, or by XLA
        _check_lean_row(kf, monkeypatch, carry, row, barriers)


def _check_lean_row(kf, monkeypatch, carry, row, barriers):
    """One step of kernel_floor's lean row `row` from `carry`, checked as the test above says."""
    state = carry[3]
    pidx = state[5]
    out = jax.jit(kf.runner(64, 1, row))(carry, jax.random.key(1))
    (_, _, acc, (pa, bm, sc, tc, ctr, idx, _)), _ = out
    # The script's own check of the buffer after a call (what it prints on the GPU) agrees, and catches a
    # stale block sum.
    assert kf.lean_consistency(out).startswith("state consistent")
    vec = out[0][3]
    stale = ((*out[0][:3], (vec[0], vec[1].at[int(pidx[0]) // 100].add(0.5), *vec[2:])), None)
    assert kf.lean_consistency(stale).startswith("state INCONSISTENT")
    pa = np.asarray(pa).reshape(3, 10_000)
    p, ix = np.asarray(pidx), np.asarray(idx)
    np.testing.assert_allclose(pa[0, p[:40]], 0.91**0.6, rtol=1e-6)
    np.testing.assert_allclose(pa[2, p[40:]], 0.11**0.6, rtol=1e-6)
    assert (pa[1:, p[:40]] == 0).all() and (pa[:2, p[40:]] == 0).all()
    assert ((pa > 0).sum(0) == 1).all()
    np.testing.assert_array_equal(np.asarray(tc), (pa > 0).sum(1))
    np.testing.assert_allclose(np.asarray(bm).reshape(3, 100), pa.reshape(3, 100, 100).sum(2), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(sc), [1.0, 0.9, np.asarray(state[2])[2], 0.1], rtol=1e-6)
    assert ((0 <= ix) & (ix < 10_000)).all() and (pa[:, ix].sum(0) > 0).all() and np.isfinite(float(acc))
    assert int(ctr[0]) == barriers * 64 and int(ctr[1]) == 0, row
    assert _triton_calls(kf, monkeypatch, row, carry) == 1, row
