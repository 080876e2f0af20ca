"""The floor under any per-step replay kernel: the uniform buffer's step plus 0, 1 or 2 trivial kernels,
and plus kernels of the grid design's shape that do none of its arithmetic.

The GPU goal of issue 3 asks that ss_per's sample + update_priorities cost at most 1.25x the uniform buffer
at 10k slots (batch 64). The Pallas path is the uniform step's own kernels plus one sample kernel and one
update kernel. This script measures what that shape costs when the two kernels do (almost) nothing: each
trivial kernel reads the step's indices (or TD errors) and a carried [B] vector and writes it back, so it
sits on the step's dependency chain like the real kernels. If the uniform step plus two trivial kernels is
already above 1.25x, no per-step sample kernel + update kernel can meet the goal, however fast inside.

The last row ("grid shapes") is the grid design (replay_gpu, SSPDQN_PALLAS_REFRESH=fused) with its
arithmetic left out: a sample kernel of B programs, each loading a [groups, k] tile of block masses and
then, at an address that depends on it, a [k, k] tile of leaves (two dependent memory rounds); the
weights' batch maximum in XLA; an update kernel of B programs, each storing its slot and then loading its
block's [k, k] leaves and storing their sum. What the library's kernels cost above this row is their
arithmetic (threefry, quotas, prefix tiles); what this row costs above the uniform step is the design's.

Rows 4 and 5 are one kernel per step, the shape that session 10 named as the only one left: the update
of the last batch and the draw of the next in one kernel (the step carries the last batch's indices and TD
errors), the weights divided by the batch maximum inside it, so the step has the uniform step's XLA
kernels plus this one. "one kernel, B programs": phase 1 as the update shape above, a grid-wide barrier
(an atomic counter every program bumps and spins on: acquire-release at GPU scope, so the slot and block
stores before it are seen by the loads after it; all B programs must be resident at once, which one warp
each on an H100's 132 SMs allows, and the spin is bounded so a program that is not cannot hang the card),
phase 2 as the sample shape, a second barrier, then each program divides its weight by the maximum. "one
kernel, 1 program": the same rounds in one program of 4 warps, the batch in lanes, block barriers only.

The seventh row ("one lean kernel with the work", _lean_kernel) is one kernel per step that does the
replay step's work: the last batch's update (p^alpha into the slot's new tier, the last of duplicate draws
writing, tier sizes by atomics, the batch's per-tier mean |delta| and the maximum priority), a barrier,
the touched blocks' sums, a barrier, the draw (the library's quotas and tier, then two levels where the
library has four: the tier's block masses as one vector with a cumsum, then the block's leaves with a
cumsum), the raw weight, a barrier and the normalisation. Its draws follow the same distribution but are
not the library's (so it is a measure, not a drop-in kernel): if even this row is above ~1.25x, no
one-kernel design with the step's arithmetic meets the goal on the card. The eighth row is the same kernel
without the third barrier, the weights divided by their maximum in XLA (as the library's grid design does).

  python benchmarks/gpu/kernel_floor.py [--capacity 10000] [--batch 64] [--iters 200] [--repeats 5]

On a CPU the kernels run in interpret mode (a correctness check of the script, not a timing).

Read the added microseconds rather than the ratios: the carry is not donated and each call is timed whole,
so the uniform row here (17-19 us on an H100, session 8) carries a per-call overhead that
`bench_replay.py`'s uniform row (12.6 us) does not, which lowers every ratio here.

Measured on an H100 (session 13, benchmarks/gpu/2026-12-15-h100-s13/, two calls): grid shapes +2.6-4.7 us,
one kernel of B programs with no arithmetic +6.0-8.6 us, the lean kernel +10.7-14.1 us (3 barriers) and
+9.3-12.1 us (2 barriers); the library's two kernels add 7.7-8.9 us to bench_replay.py's uniform row in the
same calls. One kernel per step is slower: each grid barrier costs more than the launch it saves.
"""

import argparse
import functools
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
from jax import lax
from jax.experimental import pallas as pl

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import bench_replay as br  # noqa: E402

from sspdqn_jax import replay_gpu as rg  # noqa: E402
from sspdqn_jax import threefry  # noqa: E402
from sspdqn_jax.replay_gpu import _pow2, _tile_offsets  # noqa: E402


def _trivial(x_ref, acc_ref, out_ref):
    # One load of each input and one store: the least a kernel on the dependency chain can do.
    out_ref[...] = acc_ref[...] + x_ref[...].astype(jnp.float32)


def on_gpu() -> bool:
    """Whether the kernels are Triton (else interpret mode); the tests set it to lower them for cuda."""
    return jax.default_backend() == "gpu"


def pallas_options(warps: int = 1) -> dict:
    """pallas_call options: Triton with `warps` warps on a GPU, interpret mode elsewhere."""
    if not on_gpu():
        return {"interpret": True}
    from jax.experimental.pallas import triton as plgpu

    return {"compiler_params": plgpu.CompilerParams(num_warps=warps, num_stages=1)}


def trivial_call(x, acc, name):
    out = jax.ShapeDtypeStruct(acc.shape, acc.dtype)
    return pl.pallas_call(_trivial, out_shape=out, name=name, **pallas_options())(x, acc)


def _draw(j, ridx_ref, bm_ref, pa_ref, out_ref, w_ref, nb, k):
    # Round 1: this draw's random index and a [groups, k] tile of block masses; round 2: the [k, k] leaves
    # of a block chosen from both. Stores the slot and the raw weight (the leaves' sum).
    off, ok = _tile_offsets(nb // k, k)
    tile = jnp.where(ok, bm_ref[off], 0.0)
    block = jnp.where(jnp.sum(tile) >= 0, ridx_ref[j] % nb, 0)
    off, ok = _tile_offsets(k, k)
    leaves = jnp.where(ok, pa_ref[block * k * k + off], 0.0)
    out_ref[j] = block * k * k + jnp.minimum(jnp.sum((leaves > 0.5).astype(jnp.int32)), k * k - 1)
    w_ref[j] = jnp.sum(leaves)


def _write(j, idx_ref, td_ref, pa_ref, bm_ref, k):
    # Store draw j's slot, then its block's [k, k] leaves summed into the block's mass.
    i = idx_ref[j]
    pa_ref[i] = td_ref[j]
    block = i // (k * k)
    off, ok = _tile_offsets(k, k)
    bm_ref[block] = jnp.sum(jnp.where(ok, pa_ref[block * k * k + off], 0.0))


def _sample_shape(idx_ref, bm_ref, pa_ref, out_ref, w_ref, *, nb, k):
    _draw(pl.program_id(0), idx_ref, bm_ref, pa_ref, out_ref, w_ref, nb, k)


def _update_shape(idx_ref, td_ref, pa_in, bm_in, pa_ref, bm_ref, *, k):
    del pa_in, bm_in  # aliased to the outputs
    _write(pl.program_id(0), idx_ref, td_ref, pa_ref, bm_ref, k)


def grid_sample(idx, pa, bm, k):
    """(indices, raw weights) by the grid-shaped sample kernel (see the module docstring)."""
    b, nb = idx.shape[0], bm.shape[0]
    out = (jax.ShapeDtypeStruct((b,), jnp.int32), jax.ShapeDtypeStruct((b,), jnp.float32))
    sample = pl.pallas_call(functools.partial(_sample_shape, nb=nb, k=k), out_shape=out, grid=(b,),
                            name="floor_grid_sample", **pallas_options())  # fmt: skip
    return sample(idx, bm, pa)


def grid_update(idx, td, pa, bm, k):
    """(pa, bm) by the grid-shaped update kernel, in place."""
    out = (jax.ShapeDtypeStruct(pa.shape, pa.dtype), jax.ShapeDtypeStruct(bm.shape, bm.dtype))
    update = pl.pallas_call(functools.partial(_update_shape, k=k), out_shape=out, grid=(idx.shape[0],),
                            input_output_aliases={2: 0, 3: 1}, name="floor_grid_update", **pallas_options())  # fmt: skip
    return update(idx, td, pa, bm)


# ---------------------------------------------------------------- one kernel per step

# Spins before a barrier gives up (counted in ctr[1]): far more than programs that are all resident wait.
SPIN_LIMIT = 1 << 16


def _grid_barrier(ctr_ref, n, limit):
    """No program of the n goes on until all n have arrived: each bumps ctr[0] (acquire-release, GPU scope)
    and spins until it reaches the next multiple of n (the counter is carried from step to step, so it
    needs no reset). A spin that hits `limit` gives up and counts itself in ctr[1]. limit 0 (interpret
    mode, where the programs run one after another and the interpreter cannot discharge a loop over
    atomics): arrive only."""
    from jax.experimental.pallas import triton as plgpu

    zero = jnp.int32(0)
    old = plgpu.atomic_add(ctr_ref, zero, jnp.int32(1))
    if not limit:
        return
    target = (old // n + 1) * n

    def cond(c):
        return (c[0] < target) & (c[1] < limit)

    def body(c):
        return plgpu.atomic_add(ctr_ref, zero, zero), c[1] + 1

    seen, _ = lax.while_loop(cond, body, (old + 1, zero))
    plgpu.atomic_add(ctr_ref, jnp.int32(1), (seen < target).astype(jnp.int32))


def _one_kernel_shape(pidx_ref, ptd_ref, ridx_ref, pa_in, bm_in, ctr_in, pa_ref, bm_ref, ctr_ref, idx_ref,
                      raw_ref, w_ref, *, nb, k, limit):  # fmt: skip
    del pa_in, bm_in, ctr_in  # aliased to the outputs
    j, n = pl.program_id(0), pl.num_programs(0)
    _write(j, pidx_ref, ptd_ref, pa_ref, bm_ref, k)  # phase 1: the last batch's update
    _grid_barrier(ctr_ref, n, limit)
    _draw(j, ridx_ref, bm_ref, pa_ref, idx_ref, raw_ref, nb, k)  # phase 2: the next draw
    _grid_barrier(ctr_ref, n, limit)
    # The weights over the batch maximum, in the kernel.
    lanes = jnp.arange(raw_ref.shape[0], dtype=jnp.int32)
    all_raw = raw_ref[lanes]
    if not limit:  # interpret mode, no real barrier: only the programs before this one have written theirs
        all_raw = jnp.where(lanes <= j, all_raw, 0.0)
    w_ref[j] = raw_ref[j] / jnp.maximum(jnp.max(all_raw), 1e-30)


def _one_program_shape(pidx_ref, ptd_ref, ridx_ref, pa_in, bm_in, ctr_in, pa_ref, bm_ref, ctr_ref, idx_ref,
                       raw_ref, w_ref, *, nb, k, interpret):  # fmt: skip
    from jax.experimental.pallas import triton as plgpu

    del pa_in, bm_in, ctr_in
    bs, kp = k * k, _pow2(k * k)
    i = pidx_ref[...]
    plgpu.store(pa_ref.at[i], ptd_ref[...])
    if not interpret:
        plgpu.debug_barrier()  # the slots are written before their blocks are summed
    c = jnp.arange(kp, dtype=jnp.int32)[None, :]
    ok = c < bs
    c = jnp.where(ok, c, 0)  # [1, k'] leaf offsets, the padding lanes at 0
    block = i // bs
    sums = jnp.sum(jnp.where(ok, pa_ref[block[:, None] * bs + c], 0.0), axis=1)
    plgpu.store(bm_ref.at[block], sums)
    if not interpret:
        plgpu.debug_barrier()
    off, okt = _tile_offsets(nb // k, k)
    nxt = jnp.where(jnp.sum(jnp.where(okt, bm_ref[off], 0.0)) >= 0, ridx_ref[...] % nb, 0)
    leaves = jnp.where(ok, pa_ref[nxt[:, None] * bs + c], 0.0)
    idx_ref[...] = nxt * bs + jnp.minimum(jnp.sum((leaves > 0.5).astype(jnp.int32), axis=1), bs - 1)
    raw = jnp.sum(leaves, axis=1)
    raw_ref[...] = raw
    w_ref[...] = raw / jnp.maximum(jnp.max(raw), 1e-30)
    ctr_ref[0] = ctr_ref[0] + 1


def one_kernel(pidx, ptd, ridx, pa, bm, ctr, k, programs: str):
    """(indices, weights, pa, bm, ctr) by the one-kernel shape: `programs` "batch" (B programs, grid-wide
    barriers) or "one" (a single program of 4 warps)."""
    b, nb = ridx.shape[0], bm.shape[0]
    out = (jax.ShapeDtypeStruct(pa.shape, pa.dtype), jax.ShapeDtypeStruct(bm.shape, bm.dtype),
           jax.ShapeDtypeStruct(ctr.shape, ctr.dtype), jax.ShapeDtypeStruct((b,), jnp.int32),
           jax.ShapeDtypeStruct((b,), jnp.float32), jax.ShapeDtypeStruct((b,), jnp.float32))  # fmt: skip
    interpret = not on_gpu()
    if programs == "batch":
        kernel = functools.partial(_one_kernel_shape, nb=nb, k=k, limit=0 if interpret else SPIN_LIMIT)
        grid, opts = (b,), pallas_options()
    else:
        kernel = functools.partial(_one_program_shape, nb=nb, k=k, interpret=interpret)
        grid, opts = (1,), pallas_options(4)
    call = pl.pallas_call(kernel, out_shape=out, grid=grid, input_output_aliases={3: 0, 4: 1, 5: 2},
                          name=f"floor_one_kernel_{programs}", **opts)  # fmt: skip
    pa, bm, ctr, idx, _, w = call(pidx, ptd, ridx, pa, bm, ctr)
    return idx, w, pa, bm, ctr


# ---------------------------------------------------------------- one lean kernel per step, with its work

# The lean kernel's parameters, f32[16]: ratio mode, three fixed ratios, rho_min, IS mode, beta (as
# replay_gpu._sample_scalars orders them), then alpha, epsilon, tau_H, tau_L (ss_per's values).
LEAN_PARAMS = (2.0, 0.6, 0.3, 0.1, 0.02, 1.0, 0.4, 0.6, 0.01, 0.6, 0.2) + (0.0,) * 5


def _lean_kernel(key_ref, prm_ref, cnt_ref, pidx_ref, ptd_ref, pa_in, bm_in, sc_in, tc_in, ctr_in, pa_ref,
                 bm_ref, sc_ref, tc_ref, ctr_ref, idx_ref, tier_ref, raw_ref, w_ref, *, nb, k, limit, norm):  # fmt: skip
    """One kernel per step doing the replay step's work with a lean descent: the last batch's update (the
    slot's p^alpha into its new tier, the last of duplicate draws writing; tier counts by atomics; the
    batch's per-tier mean |delta| and the maximum priority), a barrier, each program's block sums, a barrier,
    one draw (quotas and tier as the library, then two levels instead of four: the tier's block masses as
    one vector and a cumsum, the block's leaves and a cumsum), raw weight, a barrier, the normalisation.
    Its draws are exact samples of the same distribution, but not the library's (which descends four
    levels): a measure of what one kernel with this work costs, not a drop-in kernel."""
    del pa_in, bm_in, sc_in, tc_in, ctr_in  # aliased to the outputs
    from jax.experimental.pallas import triton as plgpu

    j, batch = pl.program_id(0), pidx_ref.shape[0]
    bs, kp, nbp = k * k, _pow2(k * k), _pow2(nb)
    prm = [prm_ref[r] for r in range(7)]
    alpha, eps, tau_h, tau_l = (prm_ref[r] for r in range(7, 11))
    lanes = jnp.arange(batch, dtype=jnp.int32)
    i32 = rg._I

    def tier_of(d):
        return jnp.where(d > tau_h, i32[0], jnp.where(d < tau_l, i32[2], i32[1]))

    # Phase 1: the last batch's update.
    all_idx, all_td = pidx_ref[...], jnp.abs(ptd_ref[...])
    i, d = pidx_ref[j], jnp.abs(ptd_ref[j])
    old = [pa_ref[t * nb * bs + i] for t in range(rg._NT)]
    valid = (old[0] > 0) | (old[1] > 0) | (old[2] > 0)
    cur = jnp.where(old[0] > 0, i32[0], jnp.where(old[1] > 0, i32[1], i32[2]))
    new = tier_of(d)
    write = valid & (jnp.sum(jnp.where((all_idx == i) & (lanes > j), 1, 0)) == 0)
    pw = jnp.exp(alpha * jnp.log(d + eps))

    @pl.when(write)
    def _():
        for t in range(rg._NT):
            pa_ref[t * nb * bs + i] = jnp.where(new == t, pw, 0.0)

    @pl.when(write & (cur != new))
    def _():
        plgpu.atomic_add(tc_ref, cur, jnp.int32(-1))
        plgpu.atomic_add(tc_ref, new, jnp.int32(1))

    @pl.when(j == 0)
    def _():  # eq. (2)'s input (a tier absent from the batch keeps its last mean) and the max priority
        tiers = tier_of(all_td)
        for t in range(rg._NT):
            m = tiers == t
            n_t = jnp.sum(m.astype(jnp.float32))
            mean = jnp.sum(jnp.where(m, all_td, 0.0)) / jnp.maximum(n_t, 1.0)
            sc_ref[1 + t] = jnp.where(n_t > 0, mean, sc_ref[1 + t])
        sc_ref[0] = jnp.maximum(sc_ref[0], jnp.max(all_td) + eps)

    _grid_barrier(ctr_ref, batch, limit)
    # Phase 2: this draw's block sums, all tiers, from the leaves.
    lf = jnp.arange(kp, dtype=jnp.int32)
    lf_ok, block = lf < bs, i // bs
    lf = jnp.where(lf_ok, lf, 0)
    for t in range(rg._NT):
        bm_ref[t * nb + block] = jnp.sum(jnp.where(lf_ok, pa_ref[(t * nb + block) * bs + lf], 0.0))
    _grid_barrier(ctr_ref, batch, limit)

    # Phase 3: the next draw.
    rows4 = jnp.arange(4, dtype=jnp.int32)[:, None]
    col = jnp.arange(nbp, dtype=jnp.int32)[None, :]
    okb = (rows4 < rg._NT) & (col < nb)
    tile = jnp.where(okb, bm_ref[jnp.where(okb, rows4 * nb + col, 0)], 0.0)  # [4, nb'] block masses
    mass = [jnp.sum(jnp.where(rows4 == t, tile, 0.0)) for t in range(rg._NT)]
    sizes = [tc_ref[t] for t in range(rg._NT)]
    mean_td = [sc_ref[1 + t] for t in range(rg._NT)]
    total, q = rg._ratios_quotas(mass, sizes, mean_td, prm, batch)
    u4 = threefry.uniform(
        key_ref[0], key_ref[1], j.astype(jnp.uint32) + jnp.uint32(batch) * jnp.arange(4, dtype=jnp.uint32)
    )
    u = [rg._at(u4, r) for r in range(3)]
    flat = prm[0] == rg._FLAT
    strat = (j >= q[0]).astype(jnp.int32) + (j >= q[0] + q[1]).astype(jnp.int32)
    tier = jnp.where(flat, rg._choose(mass, u[0]), strat)

    def pick(x, v):  # inverse CDF over a zero-padded row by a cumsum, clamped to the last child with mass
        c = jnp.cumsum(x)
        tot = jnp.max(c)
        return jnp.minimum(jnp.sum((c <= v * tot).astype(jnp.int32)), jnp.sum((c < tot).astype(jnp.int32)))

    blk = pick(jnp.sum(jnp.where(rows4 == tier, tile, 0.0), axis=0), u[1])
    leaves = jnp.where(lf_ok, pa_ref[(tier * nb + blk) * bs + lf], 0.0)
    pos = pick(leaves, u[2])
    pa_i = rg._at(leaves, pos)
    count = cnt_ref[0].astype(jnp.float32)
    raw = rg._raw_weight(pa_i, tier, flat, count, sizes, mass, total, q, prm[5], prm[6], batch)
    idx_ref[j] = blk * bs + pos
    tier_ref[j] = tier
    raw_ref[j] = raw
    if not norm:  # the division by the batch maximum is left to XLA (lean_step)
        w_ref[j] = raw
        return
    _grid_barrier(ctr_ref, batch, limit)
    all_raw = raw_ref[lanes]
    if not limit:  # interpret mode: only the programs before this one have written theirs
        all_raw = jnp.where(lanes <= j, all_raw, 0.0)
    w = raw / jnp.maximum(jnp.max(all_raw), rg._TINY)
    w_ref[j] = jnp.where(prm[5] == rg._IS_OFF, 1.0, w) * (raw > 0).astype(jnp.float32)


def lean_step(key_data, prm, cnt, pidx, ptd, pa, bm, sc, tc, ctr, k, norm=True):
    """(indices, tiers, weights, pa, bm, sc, tc, ctr) by _lean_kernel: pa f32[3 * nb * k * k] leaves (tier,
    block, slot), bm f32[3 * nb] block masses, sc f32[4] (max priority, three mean |delta|), tc i32[3]
    tier sizes, ctr i32[2] the barrier counter. norm: the weights divided by their maximum in the kernel
    (a third barrier), else by XLA after it (replay_gpu._normalise, as the library's grid design)."""
    b, nb = pidx.shape[0], bm.shape[0] // 3
    interpret = not on_gpu()
    kernel = functools.partial(_lean_kernel, nb=nb, k=k, limit=0 if interpret else SPIN_LIMIT, norm=norm)
    out = tuple(jax.ShapeDtypeStruct(x.shape, x.dtype) for x in (pa, bm, sc, tc, ctr)) + (
        jax.ShapeDtypeStruct((b,), jnp.int32), jax.ShapeDtypeStruct((b,), jnp.int32),
        jax.ShapeDtypeStruct((b,), jnp.float32), jax.ShapeDtypeStruct((b,), jnp.float32))  # fmt: skip
    call = pl.pallas_call(kernel, out_shape=out, grid=(b,), input_output_aliases={5: 0, 6: 1, 7: 2, 8: 3, 9: 4},
                          name="floor_lean_one_kernel", **pallas_options())  # fmt: skip
    pa, bm, sc, tc, ctr, idx, tiers, _, w = call(key_data, prm, cnt, pidx, ptd, pa, bm, sc, tc, ctr)
    if not norm:
        w = rg._normalise(w, prm[5])
    return idx, tiers, w, pa, bm, sc, tc, ctr


def lean_state(key, capacity: int, batch: int, k: int = 10):
    """A filled buffer in _lean_kernel's layout: each slot's p^alpha (uniform in (0, 1]) in one random tier."""
    nb = -(-capacity // (k * k))
    k1, k2 = jax.random.split(key)
    p = 1.0 - jax.random.uniform(k1, (nb * k * k,))
    tier = jax.random.randint(k2, (nb * k * k,), 0, 3)
    pa = jnp.stack([jnp.where(tier == t, p, 0.0) for t in range(3)])  # [3, slots]
    bm = pa.reshape(3, nb, k * k).sum(axis=2).reshape(-1)
    tc = jnp.stack([jnp.sum(tier == t) for t in range(3)]).astype(jnp.int32)
    sc = jnp.array([1.0, 0.8, 0.4, 0.1], jnp.float32)
    return (pa.reshape(-1), bm, sc, tc, jnp.zeros((2,), jnp.int32), jnp.zeros((batch,), jnp.int32),
            jnp.zeros((batch,), jnp.float32))  # fmt: skip


def runner(batch: int, iters: int, n_kernels: int, k: int = 10):
    """bench_replay.uniform_runner's step, plus `n_kernels` trivial kernels: one after the draw (fed by the
    indices, as the sample kernel), one after the TD errors (as the update kernel). n_kernels = 3: the grid
    shapes instead (the carried vector then holds the leaves and the block masses); 4 and 5: one kernel
    per step with B programs or one (the carried vector: leaves, block masses, barrier counter, the last
    batch's indices and TD errors); 6 and 7: the lean kernel with the step's work, its weights normalised
    inside it or by XLA (the carried vector: lean_state's)."""

    def step(carry, key):
        storage, count, acc, vec = carry
        k1, k2 = jax.random.split(key)
        if n_kernels in (6, 7):  # the kernel draws its own uniforms from k1
            pa, bm, sc, tc, ctr, pidx, ptd = vec
            prm = jnp.asarray(LEAN_PARAMS, jnp.float32)
            idx, _, w, pa, bm, sc, tc, ctr = lean_step(
                jax.random.key_data(k1).astype(jnp.uint32),
                prm,
                count.reshape(1),
                pidx,
                ptd,
                pa,
                bm,
                sc,
                tc,
                ctr,
                k,
                norm=n_kernels == 6,
            )
            tr = jax.tree.map(lambda x: x[jnp.minimum(idx, count - 1)], storage)
            td = br.fake_td(k2, tr, batch)
            out = acc + br.checksum(tr) + jnp.sum(td * w)
            return (storage, count, out, (pa, bm, sc, tc, ctr, idx, td)), None
        idx = jax.random.randint(k1, (batch,), 0, count)
        if n_kernels in (4, 5):
            pa, bm, ctr, pidx, ptd = vec
            idx, w, pa, bm, ctr = one_kernel(
                pidx, ptd, idx, pa, bm, ctr, k, "batch" if n_kernels == 4 else "one"
            )
            tr = jax.tree.map(lambda x: x[jnp.minimum(idx, count - 1)], storage)
            td = br.fake_td(k2, tr, batch) * w
            return (storage, count, acc + br.checksum(tr) + jnp.sum(td), (pa, bm, ctr, idx, td)), None
        if n_kernels == 3:
            pa, bm = vec
            idx, w = grid_sample(idx, pa, bm, k)
            w = w / jnp.maximum(jnp.max(w), 1e-30)
            tr = jax.tree.map(lambda x: x[jnp.minimum(idx, count - 1)], storage)
            td = br.fake_td(k2, tr, batch) * w
            pa, bm = grid_update(idx, td, pa, bm, k)
            return (storage, count, acc + br.checksum(tr) + jnp.sum(td), (pa, bm)), None
        if n_kernels >= 1:
            vec = trivial_call(idx, vec, "floor_sample")
            idx = idx + (vec[0] > 1e30).astype(jnp.int32)  # the gather waits for the kernel
        tr = jax.tree.map(lambda x: x[idx], storage)
        td = br.fake_td(k2, tr, batch)
        if n_kernels >= 2:
            vec = trivial_call(td, vec, "floor_update")
        return (storage, count, acc + br.checksum(tr) + jnp.sum(td), vec), None

    def run(carry, key):
        carry, _ = jax.lax.scan(step, carry, jax.random.split(key, iters))
        return carry, carry[2]

    return run


def parse_args(doc: str) -> argparse.Namespace:
    """The command-line options (capacity, batch, scan steps, repeats)."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--capacity", type=int, default=10_000)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--iters", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    return ap.parse_args()


NAMES = {0: "uniform buffer", 1: "+ 1 trivial kernel", 2: "+ 2 trivial kernels",
         3: "+ grid shapes (2-round sample, max, 1-round update)",
         4: "+ one kernel, B programs (update, barrier, 2-round sample, barrier, max)",
         5: "+ one kernel, 1 program of 4 warps (same rounds)",
         6: "+ one lean kernel with the work (update, 3 barriers, 2-level cumsum draw, weights)",
         7: "+ the same, 2 barriers, the weights' maximum in XLA"}  # fmt: skip


def barrier_counts(n: int, out) -> str:
    """Row n's barrier counter after a call (ctr[0] arrivals, ctr[1] spins that gave up: 0 when every
    barrier held), as words; "" for the rows without grid barriers."""
    pos = {4: 2, 6: 4, 7: 4}
    if n not in pos:
        return ""
    c = out[0][3][pos[n]]
    return f"{int(c[0])} barrier arrivals, {int(c[1])} spins gave up"


def lean_consistency(out, k: int = 10) -> str:
    """Whether a lean row's buffer after a call is what its barriers promise: every slot in one tier, the
    tier sizes equal to the slots per tier, the block masses equal to their leaves' sums (up to summation
    order). A barrier that lets a program read before the writes it waits for shows here."""
    import numpy as np

    pa, bm, _, tc = (np.asarray(x) for x in out[0][3][:4])
    pa = pa.reshape(3, -1)
    sums = pa.reshape(3, -1, k * k).sum(axis=2)
    err = float(np.max(np.abs(bm.reshape(3, -1) - sums) / np.maximum(sums, 1e-30)))
    one = bool(((pa > 0).sum(axis=0) == 1).all())
    sizes = bool((tc == (pa > 0).sum(axis=1)).all())
    verdict = "consistent" if one and sizes and err < 1e-4 else "INCONSISTENT"
    return f"state {verdict} (one tier per slot {one}, tier sizes {sizes}, block sums rel. error {err:.1e})"


def main() -> None:
    a = parse_args(__doc__)
    key = jax.random.key(0)
    example = br.transition_example((7, 7, 2), 6)
    storage = br.random_batch(key, example, a.capacity)
    k = 10  # blocks of k x k leaves (in 16 x 16 tiles), groups of k blocks: the library's fan-out at 10k
    runs = {n: jax.jit(runner(a.batch, a.iters, n, k)) for n in range(8)}
    carry0 = (storage, jnp.int32(a.capacity), jnp.float32(0), jnp.zeros((a.batch,), jnp.float32))
    nb = k * -(-a.capacity // k**3)
    leaves = (jax.random.uniform(key, (nb * k * k,)), jnp.ones((nb,), jnp.float32))
    one = (*leaves, jnp.zeros((2,), jnp.int32), jnp.zeros((a.batch,), jnp.int32), jnp.zeros((a.batch,)))
    carries = {n: carry0 if n < 3 else (*carry0[:3], leaves if n == 3 else one) for n in runs}
    carries[6] = carries[7] = (*carry0[:3], lean_state(key, a.capacity, a.batch, k))
    times, last = {n: [] for n in runs}, {}
    for r in range(a.repeats + 1):  # round 0 compiles and warms up; rows interleaved round by round
        for n, run in runs.items():
            t0 = time.perf_counter()
            last[n] = jax.block_until_ready(run(carries[n], jax.random.fold_in(key, r)))
            if r:
                times[n].append((time.perf_counter() - t0) / a.iters * 1e6)
            else:  # the first call, as it ends: should a later row hang or fail, this much is printed
                bar = barrier_counts(n, last[n])
                print(f"first call {time.perf_counter() - t0:.1f} s: {NAMES[n]}" + (f" ({bar})" if bar else ""),
                      flush=True)  # fmt: skip
    med = {n: sorted(t)[len(t) // 2] for n, t in times.items()}
    print(f"# device: {jax.devices()[0].device_kind}, jax {jax.__version__}, C={a.capacity}, B={a.batch}, "
          f"{a.iters} scan steps, median of {a.repeats}")  # fmt: skip
    print("| step | wall us/iter (median) | min | / uniform |")
    print("|---|---:|---:|---:|")
    for n in runs:
        print(f"| {NAMES[n]} | {med[n]:.1f} | {min(times[n]):.1f} | {med[n] / med[0]:.2f}x |")
    for n in runs:  # after the last call
        if bar := barrier_counts(n, last[n]):
            print(f"{NAMES[n][2:]}: {bar}")
    for n in (6, 7):
        print(f"{NAMES[n][2:]}: {lean_consistency(last[n], k)}")


if __name__ == "__main__":
    main()
