"""Pallas (Triton) GPU kernels for the replay step: `replay.sample` and `replay.update_priorities`.

On a GPU the XLA path of the replay step is ~34 kernels a step at ~1.5 us each (per-kernel profile,
benchmarks/RESULTS-replay.md, session 6), against ~7 for a uniform buffer: launch bound, not work bound.
These kernels do the same arithmetic as the XLA path and as the CPU kernels (kernels/replay_cpu.c): the
same four-level descent (group of k blocks, block, sub-block of k slots, slot) with monotone prefix sums,
flat exactly over zero masses (as `replay._choose` needs), and uniforms from an in-kernel threefry-2x32 equal
to `jax.random.uniform`'s. Three designs, chosen by SSPDQN_PALLAS_GATHER when a kernel is traced:

- "lane": one program per buffer (vmap adds a grid axis), the batch's draws in the lanes of [B]
  vectors, every child of every tree level a gather of [B]; one sample and one update kernel. Correct on an
  H100, 25-33 us per sample + update at 10k (XLA path ~50 us, uniform buffer 11-13 us; sessions 7-8), but
  ~55 s to compile at 10k: each program walks ~8 dependent memory rounds, and Triton's coalescing pass is
  superlinear in the number of gathers.
- "tile": the same, each level's sums gathered as one [B, k'] tile (~10x less compile time by Triton 3.9 on
  a CPU) but 2.6x slower to run on the H100 (session 8).
- "grid" (default, session 9): one program per draw (grid (B,)): the draw's tier's whole block-mass table
  as one [groups, k] tile, then the chosen block's k x k leaves as one tile (two memory rounds); weights
  divided by the batch maximum in XLA. The update is one kernel of B + 1 programs (_fused_update_kernel,
  session 10): one runs the lane update without its block refresh while each other recomputes one draw's
  block sums; SSPDQN_PALLAS_REFRESH=kernel splits it into the update kernel and a refresh kernel with one
  program per draw. ~1.5 s to compile by the Triton 3.9 proxy at 10k and at 65,536 slots; correct on an
  H100, 20.8-23.5 us per sample + update at 10k (two kernels for the update: 23.4-24.1 us; session 10).

Static limits (larger shapes take the XLA path): fan-out k <= MAX_FANOUT (capacity up to 65,536 slots at
the default fan-out), batch a power of two <= MAX_BATCH (Triton vectors), update mini-batches of at most
MAX_UPDATE draws (the duplicate check is a [n, n] tile). `interpret=True` runs the kernels on any backend
(slowly), which is how the tests check them on a CPU. impl="auto" takes the grid design on a GPU (see
auto()); impl="kernel" takes whichever design SSPDQN_PALLAS_GATHER names.
"""

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import pallas as pl

from sspdqn_jax import threefry

try:  # Triton-specific loads/stores with masks; absent on some jaxlib builds
    from jax.experimental.pallas import triton as plgpu
except ImportError:  # pragma: no cover
    plgpu = None

MAX_FANOUT = 16
MAX_BATCH = 1024
MAX_UPDATE = 128
_NT = 3
_FLAT, _FIXED = 0, 1
_IS_OFF, _IS_GLOBAL = 0, 2
_MODES = ("lane", "tile", "grid")
_TINY = float(jnp.finfo(jnp.float32).tiny)
# Strongly typed int32 constants 0, 1, 2 (tier labels) and 0: the Triton lowering wants matching types.
_I = tuple(np.int32(v) for v in (0, 1, 2, 0))


def _compiler_params():
    # Warps per program: 1 by default (fastest of 1, 2, 4 on an H100 at batch 64, session 7: 25.2, 29.1 and
    # 28.4 us per sample + update); SSPDQN_PALLAS_WARPS overrides it, for benchmarks.
    return plgpu.CompilerParams(num_warps=int(os.environ.get("SSPDQN_PALLAS_WARPS", "1")), num_stages=1)


def auto() -> bool:
    """Whether impl="auto" takes these kernels on a GPU: yes for the "grid" design (compiles in ~1.5 s),
    unless SSPDQN_GPU_KERNEL=0; the slow-to-compile "lane" and "tile" designs only with impl="kernel"."""
    return os.environ.get("SSPDQN_GPU_KERNEL", "1") != "0" and _mode() == "grid"


def fits(k: int, batch: int) -> bool:
    return plgpu is not None and k <= MAX_FANOUT and batch <= MAX_BATCH and batch & (batch - 1) == 0


# _choose and _ratios_quotas restate replay._choose / tier_ratios / tier_quotas for Triton, which has no
# vectors of length 3 (sizes must be powers of two): per-tier values are scalars here, children lists.


def _choose(xs, u):
    """replay._choose over children masses xs (a list of [B] vectors): sequential chain, count, clamp."""
    cs = [xs[0]]
    for x in xs[1:]:
        cs.append(cs[-1] + x)
    total = cs[-1]
    target = u * total
    i = sum((c <= target).astype(jnp.int32) for c in cs)
    last = sum((c < total).astype(jnp.int32) for c in cs)
    return jnp.minimum(i, last)


def _sum(xs):
    out = xs[0]
    for x in xs[1:]:
        out = out + x
    return out


def _ratios_quotas(mass, sizes, mean_td, prm, batch):
    """replay.tier_ratios and replay.tier_quotas on scalars (lists of three)."""
    mode, fixed, rho_min = prm[0], prm[1:4], prm[4]
    total = (mass[0] + mass[1]) + mass[2]
    sm = (mean_td[0] + mean_td[1]) + mean_td[2]
    ne = [s > 0 for s in sizes]
    strat = []
    for t in range(_NT):
        e = jnp.where(sm > 0, mean_td[t] / jnp.where(sm > 0, sm, 1.0), jnp.float32(1.0 / _NT))
        e = jnp.maximum(e, rho_min)
        strat.append(jnp.where(ne[t], jnp.where(mode == _FIXED, fixed[t], e), 0.0))
    s = (strat[0] + strat[1]) + strat[2]
    n_ne = sum(n.astype(jnp.int32) for n in ne)
    rho = []
    for t in range(_NT):
        st = jnp.where(
            s > 0, strat[t] / jnp.where(s > 0, s, 1.0), ne[t].astype(jnp.float32) / jnp.maximum(n_ne, 1)
        )
        fl = jnp.where(total > 0, mass[t] / jnp.where(total > 0, total, 1.0), 0.0)
        rho.append(jnp.where(mode == _FLAT, fl, st))
    x = [r * batch for r in rho]
    base = [jnp.floor(v).astype(jnp.int32) for v in x]
    frac = [jnp.where(rho[t] > 0, x[t] - base[t], -1.0) for t in range(_NT)]
    left = batch - (base[0] + base[1] + base[2])
    q = []
    for j in range(_NT):
        rank = sum(
            ((frac[i] > frac[j]) | ((frac[i] == frac[j]) & (i < j))).astype(jnp.int32) for i in range(_NT)
        )
        q.append(base[j] + ((rank < left) & (rho[j] > 0)).astype(jnp.int32))
    rmax = jnp.maximum(jnp.maximum(rho[0], rho[1]), rho[2])
    amax = jnp.where(rho[0] == rmax, _I[0], jnp.where(rho[1] == rmax, _I[1], _I[2]))
    short = (batch - (q[0] + q[1] + q[2])) * (rmax > 0).astype(jnp.int32)
    q = [q[t] + jnp.where(amax == _I[t], short, _I[3]) for t in range(_NT)]
    return total, q


def _row_sum(ref, start, k):
    """[B]: sum of ref[start + j] for j < k, one [B, k'] tile gather (k' the next power of two; lanes past
    k read `start` and count zero). One tile instead of k gathers of [B]: Triton's coalescing pass takes
    time superlinear in the number of gathers (256 [64]-gathers: 21 s to compile on a 2-core CPU, one
    [64, 256] tile: 1.5 s; session 7), and the unrolled tree had ~220 of them at 10k slots."""
    kp = 1 << (k - 1).bit_length()
    j = jnp.arange(kp, dtype=jnp.int32)[None, :]
    ok = j < k
    vals = ref[jnp.where(ok, start[:, None] + j, start[:, None])]
    return jnp.sum(jnp.where(ok, vals, 0.0), axis=1)


def _lane_sum(ref, start, k):
    """[B]: the same sum as _row_sum by k gathers of [B], left to right (the version timed on an H100)."""
    return _sum([ref[start + j] for j in range(k)])


def _mode() -> str:
    # SSPDQN_PALLAS_GATHER: "grid" (default: one program per draw, see _grid_sample_kernel; 1.4 s to compile
    # at 10k, 20.8-23.5 us per step on an H100, session 10), "lane" (one program per buffer, k gathers of [B] per
    # sum; ~55 s to compile, 32.8 us, session 8) or "tile" (one [B, k'] tile per sum; 86.5 us). Read when a
    # kernel is traced.
    mode = os.environ.get("SSPDQN_PALLAS_GATHER", "grid")
    if mode not in _MODES:
        raise ValueError(f"SSPDQN_PALLAS_GATHER must be one of {_MODES}, got {mode!r}")
    return mode


def _pick(vals, t):
    """vals[t] for a vector of tier labels t (vals: three scalars or vectors)."""
    return jnp.where(t == _I[0], vals[0], jnp.where(t == _I[1], vals[1], vals[2]))


def _sample_scalars(prm_refs, tc_ref, mt_ref, cnt_ref):
    """The sample kernels' scalar inputs: the parameters (ratio mode, three fixed ratios, rho_min, IS mode,
    beta), the tier sizes, the tiers' mean |delta| (eq. 2 input) and the buffer's count as f32."""
    mode_ref, fixed_ref, rho_ref, is_ref, beta_ref = prm_refs
    prm = [mode_ref[0], *(fixed_ref[t] for t in range(_NT)), rho_ref[0], is_ref[0], beta_ref[0]]
    sizes = [tc_ref[t] for t in range(_NT)]
    mean_td = [mt_ref[t] for t in range(_NT)]
    return prm, sizes, mean_td, cnt_ref[0].astype(jnp.float32)


def _raw_weight(pa_i, tier, flat, count, sizes, mass, total, q, is_mode, beta, batch):
    """replay._is_weights before the division by the batch maximum: (N P(i))^-beta, 0 where the draw found
    no mass (pa_i = 0). Eq. (5) by default (N, P within the draw's group: its tier, or the whole buffer
    when flat), or the global correction (N = buffer size, P = the slot's true marginal probability)."""
    ok = pa_i > 0
    m_t = _pick(mass, tier)
    n_group = jnp.where(flat, count, _pick(sizes, tier).astype(jnp.float32))
    m_group = jnp.where(flat, total, m_t)
    p_local = pa_i / jnp.where(m_group > 0, m_group, 1.0)
    q_t = _pick(q, tier).astype(jnp.float32)
    share = jnp.where(flat, p_local, q_t / batch * pa_i / jnp.where(m_t > 0, m_t, 1.0))
    prob = jnp.where(is_mode == _IS_GLOBAL, share, p_local)
    n_ref = jnp.where(is_mode == _IS_GLOBAL, count, n_group)
    return jnp.where(ok, jnp.exp(-beta * jnp.log(n_ref * jnp.where(ok, prob, 1.0))), 0.0)


def _sample_kernel(key_ref, pa_ref, bm_ref, tc_ref, cnt_ref, mt_ref, *refs, nb, k, tiles):
    *prm_refs, idx_ref, w_ref, tier_ref = refs
    batch = idx_ref.shape[0]
    bs, groups = k * k, nb // k
    prm, sizes, mean_td, count = _sample_scalars(prm_refs, tc_ref, mt_ref, cnt_ref)
    mode, is_mode, beta = prm[0], prm[5], prm[6]
    lanes = jnp.arange(batch, dtype=jnp.int32)
    # Tier masses: each tier's block sums, gathered in lanes of `batch` and summed lane-wise, then across.
    mass = []
    for t in range(_NT):
        acc = jnp.zeros((batch,), jnp.float32)
        for start in range(0, nb, batch):
            j = start + lanes
            acc = acc + jnp.where(j < nb, bm_ref[t * nb + jnp.minimum(j, nb - 1)], 0.0)
        mass.append(jnp.sum(acc))
    total, q = _ratios_quotas(mass, sizes, mean_td, prm, batch)

    ctr = lanes.astype(jnp.uint32)
    k1, k2 = key_ref[0], key_ref[1]
    u = [threefry.uniform(k1, k2, ctr + jnp.uint32(r * batch)) for r in range(5)]
    flat = mode == _FLAT
    flat_tier = _choose([jnp.zeros((batch,), jnp.float32) + m for m in mass], u[0])
    strat_tier = (lanes >= q[0]).astype(jnp.int32) + (lanes >= q[0] + q[1]).astype(jnp.int32)
    tier = jnp.where(flat, flat_tier, strat_tier)

    row0 = tier * nb  # block sums of the draw's tier start here
    row_sum = _row_sum if tiles else _lane_sum
    group = _choose([row_sum(bm_ref, row0 + g * k, k) for g in range(groups)], u[1])
    block = group * k + _choose([bm_ref[row0 + group * k + j] for j in range(k)], u[2])
    leaf0 = (row0 + block) * bs
    sub = _choose([row_sum(pa_ref, leaf0 + i * k, k) for i in range(k)], u[3])
    leaves = [pa_ref[leaf0 + sub * k + j] for j in range(k)]
    pos = _choose(leaves, u[4])
    pa_i = _sum([jnp.where(pos == j, x, 0.0) for j, x in enumerate(leaves)])  # exact: one term is nonzero

    # replay._is_weights.
    ok = pa_i > 0
    w = _raw_weight(pa_i, tier, flat, count, sizes, mass, total, q, is_mode, beta, batch)
    w = w / jnp.maximum(jnp.max(w), _TINY)
    w = jnp.where(is_mode == _IS_OFF, 1.0, w) * ok.astype(jnp.float32)

    idx_ref[...] = block * bs + sub * k + pos
    w_ref[...] = w
    tier_ref[...] = tier


def sample_call(
    key_data, pa, block_mass, tier_count, count, tier_mean_td, params, batch_size, interpret=False
):
    """(indices i32[B], weights f32[B], tiers i32[B]) by the sample kernel; see replay._draw_kernel.
    `params`: (ratio_mode, fixed_ratios, rho_min, is_mode, beta) of ReplayParams."""
    _, nb, bs = pa.shape
    k = int(round(bs**0.5))
    mode = _mode()
    out = (
        jax.ShapeDtypeStruct((batch_size,), jnp.int32),
        jax.ShapeDtypeStruct((batch_size,), jnp.float32),
        jax.ShapeDtypeStruct((batch_size,), jnp.int32),
    )
    args = (key_data.astype(jnp.uint32), pa.reshape(-1), block_mass.reshape(-1), tier_count,
            count.reshape(1), tier_mean_td, *_scalars(params))  # fmt: skip
    if mode == "grid":
        kernel = functools.partial(_grid_sample_kernel, nb=nb, k=k)
        call = pl.pallas_call(kernel, out_shape=out, grid=(batch_size,), name="sspdqn_replay_sample_grid",
                              **_options(interpret))  # fmt: skip
        indices, raw, tiers = call(*args)
        return indices, _normalise(raw, params[3]), tiers
    kernel = functools.partial(_sample_kernel, nb=nb, k=k, tiles=mode == "tile")
    call = pl.pallas_call(kernel, out_shape=out, name="sspdqn_replay_sample", **_options(interpret))
    return call(*args)


def _options(interpret: bool) -> dict:
    return {"interpret": True} if interpret else {"compiler_params": _compiler_params()}


def _normalise(raw, is_mode):
    """The grid kernel's weights, finished as replay._is_weights does: divided by the batch maximum (a
    reduction over the programs, so in XLA: it fuses into the consumer), 1 with IS off, 0 where the draw
    found no mass (raw weight 0)."""
    ok = raw > 0
    w = raw / jnp.maximum(jnp.max(raw), _TINY)
    return jnp.where(jnp.reshape(is_mode, ()) == _IS_OFF, 1.0, w) * ok.astype(jnp.float32)


def _scalars(params):
    """The parameters as separate inputs, scalars as [1] (vectors as they are), in their own dtypes: a
    reshape is free, where stacking them into one f32 vector costs a kernel launch per call on a GPU
    (~1.1 us each, measured in session 7)."""
    return [jnp.asarray(x).reshape(-1) for x in params]


def _slot_writes(idx, d, pa_ref, prm_refs, slots):
    """What an update does to its slots, from their tier rows of p^alpha: (valid, current tier, writes:
    valid and the draw's last occurrence (a slot drawn twice takes its last TD error), p = |delta| + eps,
    p^alpha, new tier (by |delta| with retier, else the current one))."""
    n = idx.shape[0]
    member = [pa_ref[t * slots + idx] > 0 for t in range(_NT)]
    valid = member[0] | member[1] | member[2]
    cur = jnp.where(member[0], _I[0], jnp.where(member[1], _I[1], jnp.where(member[2], _I[2], _I[0])))
    later_same = (idx[None, :] == idx[:, None]) & (jnp.arange(n)[None, :] > jnp.arange(n)[:, None])
    writes = valid & (jnp.sum(later_same.astype(jnp.int32), axis=1) == _I[3])
    return valid, cur, writes, *_written(d, cur, prm_refs)


def _written(d, cur, prm_refs):
    """(p = |delta| + eps, p^alpha, new tier: by |delta| with retier, else the current one) for |delta| d."""
    alpha, eps, tau_h, tau_l, retier = (r[0] for r in prm_refs)
    p = d + eps
    pw = jnp.maximum(jnp.exp(alpha * jnp.log(p)), _TINY)
    new = jnp.where(retier > 0.5, jnp.where(d >= tau_h, _I[0], jnp.where(d >= tau_l, _I[1], _I[2])), cur)
    return p, pw, new


def _update_kernel(prio_in, pa_in, bm_in, tc_in, mp_in, mt_in, idx_ref, td_ref, tiers_ref, *refs, nb, bs,
                   interpret, mode):  # fmt: skip
    # The state inputs are aliased to the outputs: everything is read and written through the output refs
    # (in program order), so no load can be moved past a store to the same memory.
    del prio_in, pa_in, bm_in, tc_in, mp_in, mt_in
    slots, k = nb * bs, int(round(bs**0.5))
    *prm_refs, prio_ref, pa_ref, bm_ref, tc_ref, mp_ref, mt_ref = refs
    idx = idx_ref[...]
    d = jnp.abs(td_ref[...])
    given = tiers_ref[...]
    # Reads before any write (the XLA path gathers, then scatters). The scalars too: every lane loads them
    # and one lane stores them, and the warps are not in step, so a store before the barrier below could be
    # read back by a later warp (a count updated twice).
    tc0 = [tc_ref[t] for t in range(_NT)]
    mt0 = [mt_ref[t] for t in range(_NT)]
    mp0 = mp_ref[0]
    valid, cur, writes, p, pw, new = _slot_writes(idx, d, pa_ref, prm_refs, slots)
    old = jnp.where(given < 0, cur, given)
    mt = []
    for t in range(_NT):  # eq. (2) input
        hit = valid & (old == _I[t])
        n_t = jnp.sum(hit.astype(jnp.int32))
        s_t = jnp.sum(jnp.where(hit, d, 0.0))
        mt.append(jnp.where(n_t > 0, s_t / jnp.maximum(n_t, 1).astype(jnp.float32), mt0[t]))
    if not interpret:
        plgpu.debug_barrier()  # every lane has read the slots before any lane writes one (duplicates)
    plgpu.store(prio_ref.at[idx], p, mask=writes)
    for t in range(_NT):
        plgpu.store(pa_ref.at[t * slots + idx], jnp.where(new == _I[t], pw, 0.0), mask=writes)
    wi = writes.astype(jnp.int32)
    tc = [
        tc0[t] + jnp.sum(jnp.where(new == _I[t], wi, _I[3])) - jnp.sum(jnp.where(cur == _I[t], wi, _I[3]))
        for t in range(_NT)
    ]
    mp = jnp.maximum(mp0, jnp.max(jnp.where(writes, p, 0.0)))
    if not interpret and mode != "grid":  # (the interpreter runs the lanes in lockstep)
        plgpu.debug_barrier()  # every lane's writes land before the block sums are recomputed from the leaves
    for t in range(_NT):
        tc_ref[t] = tc[t]
        mt_ref[t] = mt[t]
    mp_ref[0] = mp
    if mode == "grid":  # the block sums: _grid_refresh_kernel, one program per draw, after this kernel
        return
    block = idx // bs
    for tiers in (cur, new):
        row = tiers * nb + block
        if mode == "tile":
            acc = _row_sum(pa_ref, row * bs, k)
            for i in range(1, k):  # sub-block by sub-block (one tile each, see _row_sum)
                acc = acc + _row_sum(pa_ref, row * bs + i * k, k)
        else:
            acc = _lane_sum(pa_ref, row * bs, bs)
        plgpu.store(bm_ref.at[row], acc, mask=writes)


def update_call(priority, pa, block_mass, tier_count, max_priority, tier_mean_td, indices, td, tiers, params,
                interpret=False):  # fmt: skip
    """The six updated state arrays, written in place (aliased); see replay._update_kernel.
    `params`: (alpha, epsilon, tau_h, tau_l, retier) of ReplayParams."""
    _, nb, bs = pa.shape
    state = (priority.reshape(-1), pa.reshape(-1), block_mass.reshape(-1), tier_count,
             max_priority.reshape(1), tier_mean_td)  # fmt: skip
    out = tuple(jax.ShapeDtypeStruct(x.shape, x.dtype) for x in state)
    mode = _mode()
    fused = mode == "grid" and _fused_refresh()
    if fused:
        call = pl.pallas_call(
            functools.partial(_fused_update_kernel, nb=nb, bs=bs, interpret=interpret), out_shape=out,
            grid=(indices.shape[0] + 1,), input_output_aliases={i: i for i in range(6)},
            name="sspdqn_replay_update_fused", **_options(interpret),
        )  # fmt: skip
    else:
        call = pl.pallas_call(
            functools.partial(_update_kernel, nb=nb, bs=bs, interpret=interpret, mode=mode), out_shape=out,
            input_output_aliases={i: i for i in range(6)}, name="sspdqn_replay_update", **_options(interpret),
        )  # fmt: skip
    prio, pa_o, bm, tc, mp, mt = call(*state, indices, td, tiers, *_scalars(params))
    if mode == "grid" and not fused:
        refresh = pl.pallas_call(
            functools.partial(_grid_refresh_kernel, nb=nb, k=int(round(bs**0.5))), out_shape=out[2],
            grid=(indices.shape[0],), input_output_aliases={2: 0}, name="sspdqn_replay_refresh",
            **_options(interpret),
        )  # fmt: skip
        bm = refresh(indices, pa_o, bm)
    return (prio.reshape(priority.shape), pa_o.reshape(pa.shape), bm.reshape(block_mass.shape), tc,
            mp.reshape(()), mt)  # fmt: skip


# ---------------------------------------------------------------- "grid": one program per draw
# The lane kernels above run one program per buffer, the batch's draws in the lanes of [B] vectors: every
# tree level is a dependent round of gathers (~8 with one warp), ~20 us inside the kernels on an H100
# (session 8), while two trivial kernels on the step's chain cost ~1-2.5 us (benchmarks/gpu/kernel_floor.py).
# Here each draw is its own program (grid (B,)): it loads its tier's whole block-mass table as one
# [groups, k] tile (the group and block choices then happen in registers), then the chosen block's k x k
# leaves as one tile: two memory rounds. A row's prefix sums are masked sums of one [n, n] tile.


def _pow2(n: int) -> int:
    return 1 << (n - 1).bit_length()


def _at(x, i):
    """x[i] of a vector for a traced scalar i (exact: one term is nonzero)."""
    return jnp.sum(jnp.where(jnp.arange(x.shape[0], dtype=jnp.int32) == i, x, jnp.zeros_like(x)))


def _choose_row(x, u):
    """replay._choose for one row x f32[n] (zero-padded) and a scalar u. The prefix sums are row sums of one
    [n, n] tile whose row i keeps x[:i+1]: every row goes through the same reduction tree with the later
    entries zeroed, and rounding is monotone, so they are monotone and flat exactly over zero masses, as
    the sequential chain of the XLA path. A guard returns the last child with mass should rounding ever
    land on a zero child."""
    n = x.shape[0]
    lanes = jnp.arange(n, dtype=jnp.int32)
    c = jnp.sum(jnp.where(lanes[None, :] <= lanes[:, None], x[None, :], 0.0), axis=1)
    total = jnp.max(c)
    # Two counts in one integer sum (n <= 256): prefix sums <= the target, and below the total (the clamp).
    both = jnp.sum(jnp.where(c <= u * total, 1, 0) + jnp.where(c < total, 256, 0))
    i = jnp.minimum(both & 255, both >> 8)
    # The guard in one max: i itself (+ 1024) if it has mass, else the last child with mass.
    g = jnp.max(jnp.where(x > 0, lanes + jnp.where(lanes == i, 1024, 0), _I[3]))
    return jnp.where(g >= 1024, i, g)


def _tile_offsets(rows: int, k: int):
    """([rows', k'] offsets r * k + c, mask r < rows and c < k), padded to powers of two (Triton)."""
    r = jnp.arange(_pow2(rows), dtype=jnp.int32)[:, None]
    c = jnp.arange(_pow2(k), dtype=jnp.int32)[None, :]
    ok = (r < rows) & (c < k)
    return jnp.where(ok, r * k + c, _I[3]), ok


def _grid_sample_kernel(key_ref, pa_ref, bm_ref, tc_ref, cnt_ref, mt_ref, *refs, nb, k):
    *prm_refs, idx_ref, w_ref, tier_ref = refs
    batch, j = idx_ref.shape[0], pl.program_id(0)
    bs, groups = k * k, nb // k
    prm, sizes, mean_td, count = _sample_scalars(prm_refs, tc_ref, mt_ref, cnt_ref)
    mode, is_mode, beta = prm[0], prm[5], prm[6]
    # Round 1: the three tiers' block masses as [groups, k] tiles (block g * k + c).
    off, ok = _tile_offsets(groups, k)
    tiles = [jnp.where(ok, bm_ref[t * nb + off], 0.0) for t in range(_NT)]
    group_mass = [jnp.sum(x, axis=1) for x in tiles]
    mass = [jnp.sum(g) for g in group_mass]
    total, q = _ratios_quotas(mass, sizes, mean_td, prm, batch)

    # This draw's five uniforms: jax.random.uniform(key, (5, B))[:, j].
    ctr = j.astype(jnp.uint32) + jnp.uint32(batch) * jnp.arange(8, dtype=jnp.uint32)
    u8 = threefry.uniform(key_ref[0], key_ref[1], ctr)
    u = [_at(u8, r) for r in range(5)]
    flat = mode == _FLAT
    strat_tier = (j >= q[0]).astype(jnp.int32) + (j >= q[0] + q[1]).astype(jnp.int32)
    tier = jnp.where(flat, _choose(mass, u[0]), strat_tier)

    tile = _pick(tiles, tier)
    group = _choose_row(_pick(group_mass, tier), u[1])
    rows = jnp.arange(tile.shape[0], dtype=jnp.int32)[:, None]
    block = group * k + _choose_row(jnp.sum(jnp.where(rows == group, tile, 0.0), axis=0), u[2])
    # Round 2: the block's leaves as a [k, k] tile (sub-block s, slot c).
    off, ok = _tile_offsets(k, k)
    leaves = jnp.where(ok, pa_ref[(tier * nb + block) * bs + off], 0.0)
    sub = _choose_row(jnp.sum(leaves, axis=1), u[3])
    row = jnp.sum(
        jnp.where(jnp.arange(leaves.shape[0], dtype=jnp.int32)[:, None] == sub, leaves, 0.0), axis=0
    )
    pos = _choose_row(row, u[4])
    pa_i = _at(row, pos)

    # replay._is_weights up to the batch maximum (_normalise, in XLA).
    w = _raw_weight(pa_i, tier, flat, count, sizes, mass, total, q, is_mode, beta, batch)
    idx_ref[j] = block * bs + sub * k + pos
    w_ref[j] = w
    tier_ref[j] = tier


def _grid_refresh_kernel(idx_ref, pa_ref, bm_in, bm_ref, *, nb, k):
    """Block sums of the draw's block, all three tiers, from the leaves the update kernel wrote (one
    program per draw; draws of one block write equal values)."""
    del bm_in  # aliased to bm_ref
    bs = k * k
    block = jnp.minimum(idx_ref[pl.program_id(0)] // bs, nb - 1)
    off, ok = _tile_offsets(k, k)
    for t in range(_NT):
        bm_ref[t * nb + block] = jnp.sum(jnp.where(ok, pa_ref[(t * nb + block) * bs + off], 0.0))


def _fused_refresh() -> bool:
    # SSPDQN_PALLAS_REFRESH: "fused" (default: the grid update is one kernel, _fused_update_kernel; 20.8-23.5
    # us per sample + update on an H100, session 10) or "kernel" (the update kernel, then
    # _grid_refresh_kernel: 23.4-24.1 us). Read when a kernel is traced.
    mode = os.environ.get("SSPDQN_PALLAS_REFRESH", "fused")
    if mode not in ("kernel", "fused"):
        raise ValueError(f'SSPDQN_PALLAS_REFRESH must be "kernel" or "fused", got {mode!r}')
    return mode == "fused"


# The program that writes the slots in _fused_update_kernel. The interpreter runs programs in order, so the
# tests set it to the last one too: then every other program reads the slots before they are written.
_WRITER = 0


def _fused_update_kernel(prio_in, pa_in, bm_in, tc_in, mp_in, mt_in, idx_ref, td_ref, tiers_ref, *refs, nb,
                         bs, interpret):  # fmt: skip
    """The grid update in one kernel of n + 1 programs: one (_WRITER) runs the lane update (reads, then its
    writes of the slots and the scalars), each of the n others recomputes one draw's block sums (both
    halves at once: the kernel takes as long as the longer, not the two in a row).

    That program is the only one that writes slots, so the others may read a slot before or after it is
    written. They use only what the write does not change: whether the slot is valid (a written slot stays
    valid), its tier when retier is off (kept) and the leaves this update does not write. Each leaf of the
    block that some draw hits takes the value the last such draw writes (p^alpha of its |delta|, in its new
    tier), so each block sum is the same whichever order the programs run in (and equal across the
    programs that share a block). The last draw per leaf is one [draws, leaves] max, where the duplicate
    check over draw pairs would be another [n, n] tile and a per-tier overlay three more."""
    *prm_refs, prio_ref, pa_ref, bm_ref, tc_ref, mp_ref, mt_ref = refs
    j, n = pl.program_id(0), idx_ref.shape[0]
    writer = _WRITER % (n + 1)

    @pl.when(j == writer)
    def _():
        _update_kernel(prio_in, pa_in, bm_in, tc_in, mp_in, mt_in, idx_ref, td_ref, tiers_ref, *refs, nb=nb,
                       bs=bs, interpret=interpret, mode="grid")  # fmt: skip

    @pl.when(j != writer)
    def _():
        _refresh_overlaid(
            j - (j > writer).astype(jnp.int32), idx_ref, td_ref, pa_ref, bm_ref, prm_refs, nb, bs
        )


def _refresh_overlaid(draw, idx_ref, td_ref, pa_ref, bm_ref, prm_refs, nb, bs):
    """_fused_update_kernel's refresh of one draw's block: its three tier sums over the leaves, each leaf
    some draw hits taken as the last such draw writes it."""
    n = idx_ref.shape[0]
    block = jnp.minimum(idx_ref[draw] // bs, nb - 1)
    rel = idx_ref[...] - block * bs
    leaf = jnp.arange(_pow2(bs), dtype=jnp.int32)
    ok = leaf < bs
    draws = jnp.arange(n, dtype=jnp.int32)[:, None]
    last = jnp.max(jnp.where((rel[:, None] == leaf[None, :]) & ok[None, :], draws, -1), axis=0)
    old = [jnp.where(ok, pa_ref[(t * nb + block) * bs + jnp.where(ok, leaf, _I[3])], 0.0) for t in range(_NT)]
    member = [x > 0 for x in old]
    cur = jnp.where(member[0], _I[0], jnp.where(member[1], _I[1], _I[2]))
    hit = (last >= 0) & (member[0] | member[1] | member[2])
    _, pw, new = _written(jnp.abs(td_ref[jnp.maximum(last, _I[3])]), cur, prm_refs)
    for t in range(_NT):
        bm_ref[t * nb + block] = jnp.sum(jnp.where(hit, jnp.where(new == _I[t], pw, 0.0), old[t]))
