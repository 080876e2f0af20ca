"""On the device: the compiled replay kernels (Pallas on a GPU, C on a CPU) against the XLA path.

    python benchmarks/gpu/check_kernels.py [--quick]

Same key and state: the fraction of identical draws, the largest weight difference where the draws agree,
the priority update field by field; alone and vmapped over the four presets. Exits 1 on a mismatch beyond
float rounding (the tests check the same on CPU, with the Pallas kernels in interpret mode).
"""

import functools
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from sspdqn_jax import replay

EX = {"obs": jnp.zeros((3,), jnp.float32), "reward": jnp.float32(0.0)}


def filled(rp, cap, seed, fill=None):
    rng = np.random.default_rng(seed)
    n = cap if fill is None else fill
    st = replay.init(EX, cap)
    tr = {"obs": jnp.zeros((n, 3)), "reward": jnp.arange(n, dtype=jnp.float32)}
    st = jax.jit(replay.add)(st, tr, jnp.asarray(rng.exponential(0.5, n), jnp.float32), rp)
    td = jnp.asarray(rng.exponential(0.5, n) * 10.0 ** rng.uniform(-2, 1, n), jnp.float32)
    return jax.jit(replay.update_priorities, static_argnames="impl")(st, jnp.arange(n), td, rp, impl="xla")


def step(key, st, rp, impl):
    k1, k2 = jax.random.split(key)
    s = replay.sample(k1, st, 64, rp, impl=impl)
    td = jax.random.normal(k2, (64,)) * 2.0
    new = replay.update_priorities(st, s.indices, td, rp, s.tiers, impl=impl)
    return (
        s.indices,
        s.weights,
        s.tiers,
        new.priority,
        new.pa,
        new.block_mass,
        new.tier_count,
        new.tier_mean_td,
    )


def main() -> int:
    caps = [(10_000, None), (1000, 700)]
    if "--quick" in sys.argv:  # one capacity and the vmapped check: fewer compilations
        caps = caps[:1]
    print(f"{jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}", flush=True)
    bad = 0
    run = {i: jax.jit(functools.partial(step, impl=i)) for i in ("xla", "kernel")}
    for name, rp in replay.PRESETS.items():
        for cap, fill in caps:
            t0 = time.perf_counter()
            st = jax.block_until_ready(filled(rp, cap, cap, fill))
            print(f"  {name} cap={cap}: filled in {time.perf_counter() - t0:.1f} s", flush=True)
            agree, wdiff = [], 0.0
            for i in range(10):
                t = []
                for m in ("xla", "kernel"):
                    t0 = time.perf_counter()
                    t.append(
                        (jax.block_until_ready(run[m](jax.random.key(i), st, rp)), time.perf_counter() - t0)
                    )
                (a, ta), (b, tb) = t
                if i == 0:  # the first call of each program at a new shape includes its compilation
                    print(f"  {name} cap={cap}: first call xla {ta:.1f} s, kernel {tb:.1f} s", flush=True)
                eq = np.asarray(a[0]) == np.asarray(b[0])
                agree.append(eq.mean())
                bad += not np.array_equal(a[2], b[2])
                wdiff = max(
                    wdiff, float(np.max(np.abs(np.asarray(a[1]) - np.asarray(b[1]))[eq], initial=0.0))
                )
                if eq.all():
                    for j, f in enumerate(("priority", "pa", "block_mass", "tier_count", "tier_mean_td")):
                        x, y = np.asarray(a[3 + j], np.float64), np.asarray(b[3 + j], np.float64)
                        rel = np.max(np.abs(x - y) / np.maximum(np.abs(x), 1e-30))
                        if rel > 2e-6 or (f in ("priority", "tier_count") and rel > 0):
                            print(f"  MISMATCH {name} cap={cap} {f}: rel {rel:.2e}")
                            bad += 1
            print(f"{name:7s} cap={cap:6d}: draws equal {np.mean(agree):.4f}, max weight diff {wdiff:.1e}")
            bad += np.mean(agree) < 0.99
    names = list(replay.PRESETS)
    stack = replay.stack_params([replay.PRESETS[n] for n in names])
    states = jax.tree.map(lambda *x: jnp.stack(x), *[filled(replay.PRESETS[n], 1000, 5) for n in names])
    keys = jax.random.split(jax.random.key(9), len(names))
    v = {
        m: jax.jit(jax.vmap(functools.partial(step, impl=m)))(keys, states, stack) for m in ("xla", "kernel")
    }
    eq = np.mean(np.asarray(v["xla"][0]) == np.asarray(v["kernel"][0]))
    print(f"vmapped over {len(names)} presets: draws equal {eq:.4f}")
    bad += eq < 0.99
    print("OK" if not bad else f"FAILED ({bad})")
    return int(bad > 0)


if __name__ == "__main__":
    sys.exit(main())
