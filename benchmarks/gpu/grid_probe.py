"""A probe of the two-round kernel design for the GPU replay step (session 8; not the library's code).

Session 8 measured that two trivial kernels on the step's chain cost ~1-2.5 us (kernel_floor.py), while the
library's Pallas kernels spend ~20 us inside (one program each, ~8 dependent memory rounds). This probe times
the design RESULTS-replay.md proposes, before anyone writes it properly:

- sample: a grid of B programs, one per draw. Each loads the three tiers' whole block-mass rows (<= 128
  blocks), picks its tier by the quotas and a block by a cumsum in registers, then loads the chosen block's row of p^alpha and chooses a slot
  the same way, then loads the slot's priority (three rounds, the last a scalar);
- update: the leaf writes as XLA scatters, then a refresh kernel with a grid over the B draws, each
  recomputing its block's three tier sums from the leaves (one round; duplicates write equal values).

It keeps the memory layout of `replay.ReplayState` (pa [3, n_blocks, block_size], block_mass
[3, n_blocks]) but not all of its law: each draw's tier comes from simplified quotas (fixed 0.6 : 0.3 : 0.1
over the nonempty tiers, computed from the same block-mass loads, as the real kernel would), the uniforms come from
`jax.random.uniform` outside the kernel, and the scalar bookkeeping (counts, eq. 2 means, max priority) is
left out. So it is a lower bound for this design, to compare with kernel_floor.py's floor and with
bench_replay.py's rows in the same call:

  python benchmarks/gpu/grid_probe.py [--capacity 10000] [--batch 64] [--iters 200] [--repeats 5]

On a CPU the kernels run in interpret mode and the script checks the probe's draws against a NumPy
inverse-CDF on the same uniforms (a check of the script, not a timing).
"""

import functools
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import pallas as pl

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import bench_replay as br  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import kernel_floor  # noqa: E402

_NT = 3


def _pow2(n: int) -> int:
    return 1 << (n - 1).bit_length()


def _choose(row, u):
    # Inverse CDF over one row: count of prefix sums <= u * total, clamped to the last nonzero entry.
    c = jnp.cumsum(row)
    total = jnp.sum(row)
    i = jnp.sum((c <= u * total).astype(jnp.int32))
    last = jnp.sum((c < total).astype(jnp.int32))
    return jnp.minimum(i, last)


def _sample_kernel(u_ref, bm_ref, pa_ref, pr_ref, idx_ref, w_ref, *, nb, bs, batch):
    j = pl.program_id(0)
    lb = jnp.arange(_pow2(nb), dtype=jnp.int32)
    ok = lb < nb
    rows = [jnp.where(ok, bm_ref[t * nb + jnp.minimum(lb, nb - 1)], 0.0) for t in range(_NT)]  # round 1
    # This draw's tier from the tier masses of the same loads: fixed 0.6 : 0.3 : 0.1 quotas over the nonempty
    # tiers, the remainder to tier L (the cost shape of the library's quota step, not its exact rule).
    mass = [jnp.sum(r) for r in rows]
    share = [jnp.where(m > 0, f, 0.0) for m, f in zip(mass, (0.6, 0.3, 0.1), strict=True)]
    total = share[0] + share[1] + share[2]
    q0 = jnp.floor(share[0] / total * batch).astype(jnp.int32)
    q1 = jnp.floor(share[1] / total * batch).astype(jnp.int32)
    zero, one, two = (np.int32(v) for v in range(_NT))  # typed constants: Triton wants matching types
    t = jnp.where(j < q0, zero, jnp.where(j < q0 + q1, one, two))
    masses = jnp.where(t == zero, rows[0], jnp.where(t == one, rows[1], rows[2]))
    block = _choose(masses, u_ref[2 * j])
    ls = jnp.arange(_pow2(bs), dtype=jnp.int32)
    base = (t * nb + block) * bs
    leaves = jnp.where(ls < bs, pa_ref[base + jnp.minimum(ls, bs - 1)], 0.0)  # round 2
    slot = block * bs + _choose(leaves, u_ref[2 * j + 1])
    idx_ref[j] = slot
    w_ref[j] = pr_ref[slot]  # round 3 (scalar)


def _refresh_kernel(idx_ref, pa_ref, bm_in, bm_ref, *, nb, bs):
    del bm_in  # aliased to bm_ref
    j = pl.program_id(0)
    block = idx_ref[j] // bs
    ls = jnp.arange(_pow2(bs), dtype=jnp.int32)
    for t in range(_NT):
        base = (t * nb + block) * bs
        bm_ref[t * nb + block] = jnp.sum(jnp.where(ls < bs, pa_ref[base + jnp.minimum(ls, bs - 1)], 0.0))


def sample_call(u, bm, pa, pr, nb, bs):
    b = u.shape[0] // 2
    out = (jax.ShapeDtypeStruct((b,), jnp.int32), jax.ShapeDtypeStruct((b,), jnp.float32))
    kern = functools.partial(_sample_kernel, nb=nb, bs=bs, batch=b)
    return pl.pallas_call(
        kern, out_shape=out, grid=(b,), name="probe_sample", **kernel_floor.pallas_options()
    )(u, bm, pa, pr)


def probe_tiers(bm, nb: int, batch: int) -> np.ndarray:
    """The kernel's tier rule, in NumPy (for the check)."""
    mass = np.asarray(bm).reshape(_NT, nb).sum(1)
    share = np.where(mass > 0, [0.6, 0.3, 0.1], 0.0).astype(np.float32)
    q = np.floor(share / share.sum() * batch).astype(int)
    j = np.arange(batch)
    return np.where(j < q[0], 0, np.where(j < q[0] + q[1], 1, 2))


def refresh_call(idx, pa, bm, nb, bs):
    kern = functools.partial(_refresh_kernel, nb=nb, bs=bs)
    out = jax.ShapeDtypeStruct(bm.shape, bm.dtype)
    return pl.pallas_call(
        kern,
        out_shape=out,
        grid=(idx.shape[0],),
        input_output_aliases={2: 0},
        name="probe_refresh",
        **kernel_floor.pallas_options(),
    )(idx, pa, bm)


def layout(capacity: int):
    k = max(2, round(capacity**0.25))  # the library's default fan-out: block size k^2
    bs = k * k
    nb = -(-capacity // bs)
    return nb, bs


def filled(key, capacity: int, alpha: float = 0.6):
    """Flat pa f32[3 * nb * bs], block masses f32[3 * nb], priorities f32[nb * bs], as the library keeps them."""
    nb, bs = layout(capacity)
    k1, k2 = jax.random.split(key)
    pr = jnp.abs(jax.random.normal(k1, (nb * bs,))) + 0.01
    pr = jnp.where(jnp.arange(nb * bs) < capacity, pr, 0.0)
    tier = jax.random.randint(k2, (nb * bs,), 0, _NT)
    pa = jnp.stack([jnp.where(tier == t, pr**alpha, 0.0) for t in range(_NT)])  # [3, slots]
    bm = pa.reshape(_NT, nb, bs).sum(-1)
    return pa.reshape(-1), bm.reshape(-1), pr, nb, bs


def probe_runner(batch: int, iters: int, nb: int, bs: int, alpha: float = 0.6):
    slots = nb * bs

    def step(carry, key):
        storage, pa, bm, pr, acc = carry
        k1, k2 = jax.random.split(key)
        u = jax.random.uniform(k1, (2 * batch,))
        idx, w = sample_call(u, bm, pa, pr, nb, bs)
        tr = jax.tree.map(lambda x: x[jnp.minimum(idx, x.shape[0] - 1)], storage)
        td = br.fake_td(k2, tr, batch)
        p = jnp.abs(td) + 0.01
        new_tier = jnp.where(jnp.abs(td) >= 0.6, 0, jnp.where(jnp.abs(td) <= 0.2, 2, 1))
        pr = pr.at[idx].set(p)
        rows = jnp.stack([jnp.where(new_tier == t, p**alpha, 0.0) for t in range(_NT)])
        pa = pa.reshape(_NT, slots).at[:, idx].set(rows).reshape(-1)
        bm = refresh_call(idx, pa, bm, nb, bs)
        w = w / jnp.max(w)
        return (storage, pa, bm, pr, acc + br.checksum(tr) + jnp.sum(w)), None

    def run(carry, key):
        carry, _ = jax.lax.scan(step, carry, jax.random.split(key, iters))
        return carry, carry[-1]

    return run


def check(capacity: int = 1000, batch: int = 16) -> None:
    """The probe's draws equal a NumPy inverse CDF on the same uniforms, and the refresh equals the sums."""
    pa, bm, pr, nb, bs = filled(jax.random.key(1), capacity)
    tiers = probe_tiers(bm, nb, batch)
    assert sorted(set(tiers.tolist())) == [0, 1, 2], tiers
    u = jax.random.uniform(jax.random.key(2), (2 * batch,))
    idx, w = jax.jit(sample_call, static_argnums=(4, 5))(u, bm, pa, pr, nb, bs)
    pa3, bm2, un = np.asarray(pa).reshape(_NT, nb, bs), np.asarray(bm).reshape(_NT, nb), np.asarray(u)
    agree = 0
    for j in range(batch):
        t = int(tiers[j])
        b = int(np.searchsorted(np.cumsum(bm2[t]), un[2 * j] * bm2[t].sum(), side="right"))
        s = int(np.searchsorted(np.cumsum(pa3[t, b]), un[2 * j + 1] * pa3[t, b].sum(), side="right"))
        agree += int(idx[j]) == b * bs + s
        assert pa3[t].reshape(-1)[int(idx[j])] > 0, "probe drew a slot outside its tier"
    assert agree >= batch - 1, f"probe draws agree with NumPy for {agree}/{batch}"
    np.testing.assert_allclose(np.asarray(w), np.asarray(pr)[np.asarray(idx)])
    bm_new = jax.jit(refresh_call, static_argnums=(3, 4))(idx, pa * 2.0, bm, nb, bs)
    touched = np.unique(np.asarray(idx) // bs)
    want = 2.0 * bm2[:, touched]
    np.testing.assert_allclose(np.asarray(bm_new).reshape(_NT, nb)[:, touched], want, rtol=1e-5)
    print(f"check: {agree}/{batch} draws equal the NumPy inverse CDF; weights and refresh equal. OK")


def main() -> None:
    a = kernel_floor.parse_args(__doc__)
    check()
    key = jax.random.key(0)
    example = br.transition_example((7, 7, 2), 6)
    storage = br.random_batch(key, example, a.capacity)
    pa, bm, pr, nb, bs = filled(key, a.capacity)
    uniform = jax.jit(br.uniform_runner(a.batch, a.iters))
    probe = jax.jit(probe_runner(a.batch, a.iters, nb, bs))
    rows = {
        "uniform buffer (bench_replay's step)": (uniform, (storage, jnp.int32(a.capacity), jnp.float32(0))),
        "two-round probe (sample + scatter + refresh)": (probe, (storage, pa, bm, pr, jnp.float32(0))),
    }
    times = {name: [] for name in rows}
    t0 = time.perf_counter()
    for r in range(a.repeats + 1):  # round 0 compiles; rows interleaved round by round
        for name, (run, carry) in rows.items():
            t = time.perf_counter()
            jax.block_until_ready(run(carry, jax.random.fold_in(key, r)))
            if r:
                times[name].append((time.perf_counter() - t) / a.iters * 1e6)
        if not r:
            print(f"compile + first calls: {time.perf_counter() - t0:.1f} s")
    med = {n: sorted(t)[len(t) // 2] for n, t in times.items()}
    base = next(iter(med.values()))
    print(f"# device: {jax.devices()[0].device_kind}, jax {jax.__version__}, C={a.capacity} ({nb} blocks of {bs}), "
          f"B={a.batch}, {a.iters} scan steps, median of {a.repeats}")  # fmt: skip
    print("| step | wall us/iter (median) | min | / uniform |")
    print("|---|---:|---:|---:|")
    for name in rows:
        print(f"| {name} | {med[name]:.1f} | {min(times[name]):.1f} | {med[name] / base:.2f}x |")


if __name__ == "__main__":
    main()
