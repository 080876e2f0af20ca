"""The opt-in Pallas buffer (`sspdqn_jax.accel.PALLAS`) against `replay.py`, on this CPU: the kernels run in
Pallas' interpreter (`make_buffer(interpret=True)`) and are lowered to Triton for cuda without a GPU."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sspdqn_jax import replay
from sspdqn_jax.accel import pallas_replay, threefry

EXAMPLE = {"obs": jnp.zeros((3,), jnp.float32), "reward": jnp.float32(0.0)}
INTERPRETED = pallas_replay.make_buffer(interpret=True)


def random_state(params, capacity, seed, fill):
    """A buffer with `fill` slots written (uneven tiers), then every written slot updated."""
    rng = np.random.default_rng(seed)
    state = replay.init(EXAMPLE, capacity)
    tr = {
        "obs": jnp.asarray(rng.normal(size=(fill, 3)), jnp.float32),
        "reward": jnp.arange(fill, dtype=jnp.float32),
    }
    state = jax.jit(replay.add)(state, tr, jnp.asarray(rng.exponential(0.5, fill), jnp.float32), params)
    td = jnp.asarray(rng.exponential(0.5, fill) * 10.0 ** rng.uniform(-2, 1, fill), jnp.float32)
    return jax.jit(replay.update_priorities)(state, jnp.arange(fill), td, params)


xla_sample = jax.jit(replay.sample, static_argnums=2)
pallas_sample = jax.jit(INTERPRETED.sample, static_argnums=2)


@pytest.mark.parametrize("name,capacity", [("per", 1000), ("ss_per", 1000), ("ss", 4096)])
def test_pallas_draws_what_replay_draws(name, capacity):
    # Fan-out 6 at 1,000 slots (tiles padded to 8 lanes, masked), 8 at 4,096 (no padding).
    rp = replay.PRESETS[name]
    state = random_state(rp, capacity, seed=7, fill=600)
    for i in range(2):
        a = xla_sample(jax.random.key(i), state, 64, rp)
        b = pallas_sample(jax.random.key(i), state, 64, rp)
        np.testing.assert_array_equal(a.tiers, b.tiers)
        eq = np.asarray(a.indices) == np.asarray(b.indices)
        # Sums taken in another order: a uniform within rounding of a boundary may pick the neighbour.
        assert eq.mean() >= (1.0 if name == "ss" else 0.98), eq.mean()
        np.testing.assert_allclose(np.asarray(a.weights)[eq], np.asarray(b.weights)[eq], rtol=1e-5)
        np.testing.assert_array_equal(b.transitions["reward"], np.asarray(state.storage["reward"])[b.indices])


@pytest.mark.parametrize("writer,retier", [(0, True), (-1, True), (-1, False)])
def test_pallas_update_equals_replay(writer, retier, monkeypatch):
    # One program writes the slots while the others refresh the draws' blocks; the interpreter runs programs
    # in order, so with the writer first the others read the slots after the writes, with the writer last
    # before them: both orders must give replay's update.
    monkeypatch.setattr(pallas_replay, "_WRITER", writer)
    rp = replay.PRESETS["ss_per"].replace(retier=jnp.float32(1.0 if retier else 0.0))
    state = random_state(rp, 1000, seed=8, fill=800)
    smp = xla_sample(jax.random.key(1), state, 64, rp)
    idx = smp.indices.at[5].set(smp.indices[9]).at[40].set(999)  # a duplicate and an unwritten slot
    td = jax.random.normal(jax.random.key(2), (64,)) * 2.0
    a = jax.jit(replay.update_priorities)(state, idx, td, rp, smp.tiers)
    b = jax.jit(INTERPRETED.update_priorities)(state, idx, td, rp, smp.tiers)
    for field in ("priority", "tier_count", "max_priority", "tier_mean_td", "count", "insert_pos"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    np.testing.assert_allclose(a.pa, b.pa, rtol=1e-6)  # exp(alpha log p) against XLA's pow
    np.testing.assert_allclose(a.block_mass, b.block_mass, rtol=2e-6)
    assert not np.array_equal(a.pa, state.pa)


def test_pallas_under_vmap_equals_each_alone():
    # The kernels index their outputs by program id; vmap prepends a grid axis, which must not shift it.
    names = ["dqn", "ss_per"]
    params = [replay.PRESETS[n] for n in names]
    states = [random_state(p, 1000, seed=5 + i, fill=700) for i, p in enumerate(params)]
    keys = jax.random.split(jax.random.key(9), len(names))

    def step(key, st, rp):
        smp = INTERPRETED.sample(key, st, 64, rp)
        new = INTERPRETED.update_priorities(st, smp.indices, jax.random.normal(key, (64,)), rp, smp.tiers)
        return smp.indices, smp.weights, smp.tiers, new.block_mass, new.tier_count

    stacked = jax.tree.map(lambda *x: jnp.stack(x), *states)
    both = jax.jit(jax.vmap(step))(keys, stacked, replay.stack_params(params))
    for i in range(len(names)):
        alone = jax.jit(step)(keys[i], states[i], params[i])
        for j in (0, 2, 4):  # indices, tiers, counts: exact
            np.testing.assert_array_equal(alone[j], both[j][i])
        for j in (1, 3):  # weights, block sums: the interpreter's vmapped sums may round differently
            np.testing.assert_allclose(alone[j], both[j][i], rtol=1e-6)


def test_pallas_lowers_to_triton_for_cuda():
    # Lowering for a GPU needs no GPU: Pallas' Triton lowering (its shape and type rules) runs here, alone and
    # under vmap (a grid axis), so the GPU path cannot break unnoticed on a CPU-only CI. Two kernels a step.
    from jax import export

    rp = replay.PRESETS["ss_per"]
    state = replay.init(EXAMPLE, 10_000)

    def step(key, st):
        smp = pallas_replay.PALLAS.sample(key, st, 64, rp)
        return pallas_replay.PALLAS.update_priorities(st, smp.indices, smp.weights, rp, smp.tiers).block_mass

    checks = [export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")]
    stacked = jax.tree.map(lambda x: jnp.stack([x] * 3), state)
    for fn, args in [
        (step, (jax.random.key(0), state)),
        (jax.vmap(step), (jax.random.split(jax.random.key(0), 3), stacked)),
    ]:
        text = export.export(jax.jit(fn), platforms=["cuda"], disabled_checks=checks)(*args).mlir_module()
        assert text.count("xla.gpu.triton") == 2


def test_pallas_rejects_what_it_cannot_run():
    rp = replay.PRESETS["ss_per"]
    state = random_state(rp, 1000, seed=1, fill=100)
    with pytest.raises(ValueError, match="power of two"):
        INTERPRETED.sample(jax.random.key(0), state, 48, rp)
    with pytest.raises(ValueError, match="threefry"):
        INTERPRETED.sample(jax.random.key(0, impl="rbg"), state, 64, rp)
    with pytest.raises(ValueError, match="indices"):
        INTERPRETED.update_priorities(state, jnp.arange(200), jnp.ones(200), rp)
    with pytest.raises(ValueError, match="fan-out"):
        INTERPRETED.sample(jax.random.key(0), replay.init(EXAMPLE, 100_000), 64, rp)


def test_choose_row_matches_replay_and_never_picks_a_zero_child():
    # The kernels' per-row choice (plain jnp, so it runs here as it is): the same child as replay._choose for
    # rows with zero children, an all-zero row and uniforms at 0 and just below 1.
    rng = np.random.default_rng(3)
    x = rng.exponential(size=(200, 16)).astype(np.float32) * (rng.random((200, 16)) < 0.6)
    x[0] = 0.0
    x[1, :] = 0.0
    x[1, 15] = 1.0
    u = rng.random(200).astype(np.float32)
    u[:60:3], u[1:60:3] = 0.0, np.float32(1.0) - np.finfo(np.float32).epsneg
    want = np.asarray(replay._choose(jnp.asarray(x), jnp.asarray(u)))
    got = np.asarray(jax.vmap(pallas_replay._choose_row)(jnp.asarray(x), jnp.asarray(u)))
    np.testing.assert_array_equal(got, want)
    has = x.sum(axis=1) > 0
    assert (x[np.arange(200), got][has] > 0).all() and got[0] == 0 and got[1] == 15


def test_threefry_uniforms_equal_jax_random():
    key = jax.random.key(3)
    k1, k2 = jax.random.key_data(key)
    got = jax.jit(functools.partial(threefry.uniform, k1, k2))(jnp.arange(5 * 64, dtype=jnp.uint32))
    np.testing.assert_array_equal(got, np.asarray(jax.random.uniform(key, (5, 64))).ravel())
