"""`replay.sample` and `replay.update_priorities` as two Pallas (Triton) GPU kernels, over the same
`replay.ReplayState`: an opt-in buffer, `PALLAS`, chosen by passing it (`trainer.make_train(..., buffer=PALLAS)`).

On a GPU the XLA path of the replay step is a few dozen small kernels, launch bound rather than work bound;
these two kernels do the same arithmetic (`replay.tier_ratios`, `tier_quotas`, the four-level inverse-CDF
descent, `_is_weights`, the priority update with re-tiering and exact block sums) with the draws' uniforms
from an in-kernel threefry-2x32 equal to `jax.random.uniform`'s, so from the same key and state they draw
what `replay.sample` draws (a uniform within float rounding of a boundary may pick the neighbour: a few
sums are taken in another order). `init`, `add`, `tier_sizes` and `tier_ratios` are `replay`'s own.

- sample: one program per draw (grid (B,)): the draw's tier's whole block-mass table as one [groups, k]
  tile (the group and block choices then happen in registers), then the chosen block's k x k leaves as
  one tile (two memory rounds); the weights' division by the batch maximum is left to XLA.
- update: one kernel of B + 1 programs: one writes the slots and the scalars while each other recomputes
  one draw's block sums (see `_fused_update_kernel`).

Limits (a `ValueError` past them): fan-out k <= MAX_FANOUT (capacity up to 65,536 slots at the default
fan-out), batch a power of two <= MAX_BATCH (Triton vectors), update mini-batches of at most MAX_UPDATE
draws (the duplicate check is an [n, n] tile), a threefry key with jax's partitionable counters.
`make_buffer(interpret=True)` runs the kernels in Pallas' interpreter on any backend (slowly): the tests'
way of checking them against `replay` on a CPU. Figures: docs/accel.md.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import pallas as pl

from sspdqn_jax import replay
from sspdqn_jax.accel import threefry
from sspdqn_jax.replay_params import IS_MODES, NUM_TIERS, RATIO_MODES

try:  # Triton-specific loads/stores with masks; absent on some jaxlib builds
    from jax.experimental.pallas import triton as plgpu
except ImportError:  # pragma: no cover
    plgpu = None

MAX_FANOUT = 16
MAX_BATCH = 1024
MAX_UPDATE = 128
_NT = NUM_TIERS
_FLAT, _FIXED = RATIO_MODES["flat"], RATIO_MODES["fixed"]
_IS_OFF, _IS_GLOBAL = IS_MODES["off"], IS_MODES["global"]
_TINY = float(jnp.finfo(jnp.float32).tiny)
# Strongly typed int32 constants 0, 1, 2 (tier labels) and 0: the Triton lowering wants matching types.
_I = tuple(np.int32(v) for v in (0, 1, 2, 0))
# The program that writes the slots in _fused_update_kernel. The interpreter runs programs in order, so the
# tests set it to the last one too: then every other program reads the slots before they are written.
_WRITER = 0


def _options(interpret: bool) -> dict:
    # One warp per program: the fastest of 1, 2 and 4 on an H100 at batch 64.
    if interpret:
        return {"interpret": True}
    return {"compiler_params": plgpu.CompilerParams(num_warps=1, num_stages=1)}


def _check(state: replay.ReplayState, batch: int, what: str) -> int:
    """The fan-out k, after checking the call is one these kernels handle (else a ValueError naming why)."""
    if plgpu is None:  # pragma: no cover
        raise ValueError("accel.PALLAS needs jax.experimental.pallas.triton, absent from this jaxlib")
    k = int(round(state.priority.shape[1] ** 0.5))
    if k > MAX_FANOUT:
        raise ValueError(
            f"accel.PALLAS handles fan-out <= {MAX_FANOUT} (capacity up to {MAX_FANOUT**4}), got {k}"
        )
    if what == "batch_size" and not (1 <= batch <= MAX_BATCH and batch & (batch - 1) == 0):
        raise ValueError(f"accel.PALLAS: batch_size must be a power of two in [1, {MAX_BATCH}], got {batch}")
    if what == "indices" and not (1 <= batch <= MAX_UPDATE):
        raise ValueError(f"accel.PALLAS: update_priorities takes 1 to {MAX_UPDATE} indices, got {batch}")
    return k


def _key_words(key: jax.Array) -> jax.Array:
    """u32[2] words of a threefry key (typed or raw), after checking the in-kernel threefry applies."""
    typed = jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
    fits = "threefry" in str(jax.random.key_impl(key)) if typed else key.shape[-1:] == (2,)
    if not (fits and jax.config.jax_threefry_partitionable):
        raise ValueError("accel.PALLAS needs a threefry key with jax_threefry_partitionable (the default)")
    return (jax.random.key_data(key) if typed else key).astype(jnp.uint32)


# ---------------------------------------------------------------- replay's arithmetic on scalars
# Triton has no vectors of length 3 (sizes must be powers of two): per-tier values are lists of scalars.


def _choose(xs, u):
    """replay._choose over children masses xs (a list): sequential chain, count, clamp."""
    cs = [xs[0]]
    for x in xs[1:]:
        cs.append(cs[-1] + x)
    total = cs[-1]
    target = u * total
    i = sum((c <= target).astype(jnp.int32) for c in cs)
    last = sum((c < total).astype(jnp.int32) for c in cs)
    return jnp.minimum(i, last)


def _ratios_quotas(mass, sizes, mean_td, prm, batch):
    """(total mass, quotas): replay.tier_ratios and replay.tier_quotas on scalars (lists of three)."""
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


def _pick(vals, t):
    """vals[t] for a vector of tier labels t (vals: three scalars or vectors)."""
    return jnp.where(t == _I[0], vals[0], jnp.where(t == _I[1], vals[1], vals[2]))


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


def _normalise(raw, is_mode):
    """The sample kernel's weights, finished as replay._is_weights does: divided by the batch maximum (a
    reduction over the programs, so in XLA: it fuses into the consumer), 1 with IS off, 0 where the draw
    found no mass (raw weight 0)."""
    w = raw / jnp.maximum(jnp.max(raw), _TINY)
    return jnp.where(jnp.reshape(is_mode, ()) == _IS_OFF, 1.0, w) * (raw > 0).astype(jnp.float32)


def _scalars(values):
    """The parameters as separate inputs, scalars as [1], vectors as they are, in their own dtypes (a
    reshape is free; stacking them into one vector would cost a kernel launch per call)."""
    return [jnp.asarray(x).reshape(-1) for x in values]


# ---------------------------------------------------------------- tiles


def _pow2(n: int) -> int:
    return 1 << (n - 1).bit_length()


def _at(x, i):
    """x[i] of a vector for a traced scalar i (exact: one term is nonzero)."""
    return jnp.sum(jnp.where(jnp.arange(x.shape[0], dtype=jnp.int32) == i, x, jnp.zeros_like(x)))


def _choose_row(x, u):
    """replay._choose for one row x f32[n] (zero-padded) and a scalar u. The prefix sums are row sums of one
    [n, n] tile whose row i keeps x[:i+1]: every row goes through the same reduction tree with the later
    entries zeroed, and rounding is monotone, so they are monotone and flat exactly over zero masses, as
    replay's sequential chain. A guard returns the last child with mass should rounding ever land on a
    zero child."""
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


# ---------------------------------------------------------------- sample


def _sample_kernel(key_ref, pa_ref, bm_ref, tc_ref, cnt_ref, mt_ref, *refs, nb, k):
    mode_ref, fixed_ref, rho_ref, is_ref, beta_ref, idx_ref, w_ref, tier_ref = refs
    batch, j = idx_ref.shape[0], pl.program_id(0)
    bs, groups = k * k, nb // k
    prm = [mode_ref[0], *(fixed_ref[t] for t in range(_NT)), rho_ref[0]]
    mode, is_mode, beta = mode_ref[0], is_ref[0], beta_ref[0]
    sizes = [tc_ref[t] for t in range(_NT)]
    count = cnt_ref[0].astype(jnp.float32)
    # Round 1: the three tiers' block masses as [groups, k] tiles (block g * k + c).
    off, ok = _tile_offsets(groups, k)
    tiles = [jnp.where(ok, bm_ref[t * nb + off], 0.0) for t in range(_NT)]
    group_mass = [jnp.sum(x, axis=1) for x in tiles]
    mass = [jnp.sum(g) for g in group_mass]
    total, q = _ratios_quotas(mass, sizes, [mt_ref[t] for t in range(_NT)], prm, batch)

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


def sample(
    key: jax.Array,
    state: replay.ReplayState,
    batch_size: int,
    params: replay.ReplayParams,
    *,
    interpret=False,
) -> replay.Sample:
    """`replay.sample` by the sample kernel (same law; see the module docstring for what may differ)."""
    k = _check(state, batch_size, "batch_size")
    _, nb, _ = state.pa.shape
    out = (
        jax.ShapeDtypeStruct((batch_size,), jnp.int32),
        jax.ShapeDtypeStruct((batch_size,), jnp.float32),
        jax.ShapeDtypeStruct((batch_size,), jnp.int32),
    )
    prm = (params.ratio_mode, params.fixed_ratios, params.rho_min, params.is_mode, params.beta)
    call = pl.pallas_call(
        functools.partial(_sample_kernel, nb=nb, k=k), out_shape=out, grid=(batch_size,),
        name="sspdqn_replay_sample", **_options(interpret),
    )  # fmt: skip
    indices, raw, tiers = call(
        _key_words(key), state.pa.reshape(-1), state.block_mass.reshape(-1), state.tier_count,
        state.count.reshape(1), state.tier_mean_td, *_scalars(prm),
    )  # fmt: skip
    transitions = jax.tree.map(lambda x: x[indices], state.storage)
    return replay.Sample(transitions, indices, _normalise(raw, params.is_mode), tiers)


# ---------------------------------------------------------------- update


def _written(d, cur, prm_refs):
    """(p = |delta| + eps, p^alpha, new tier: by |delta| with retier, else the current one) for |delta| d."""
    alpha, eps, tau_h, tau_l, retier = (r[0] for r in prm_refs)
    p = d + eps
    pw = jnp.maximum(jnp.exp(alpha * jnp.log(p)), _TINY)
    new = jnp.where(retier > 0.5, jnp.where(d >= tau_h, _I[0], jnp.where(d >= tau_l, _I[1], _I[2])), cur)
    return p, pw, new


def _write_slots(
    idx_ref, td_ref, tiers_ref, prm_refs, prio_ref, pa_ref, tc_ref, mp_ref, mt_ref, slots, interpret
):
    """The writing program of _fused_update_kernel: replay.update_priorities without the block sums, on the
    batch's draws in the lanes of [n] vectors."""
    n = idx_ref.shape[0]
    idx = idx_ref[...]
    d = jnp.abs(td_ref[...])
    given = tiers_ref[...]
    # Reads before any write (as replay gathers, then scatters). The scalars too: every lane loads them and
    # one lane stores them, and the warps are not in step, so a store before the barrier below could be
    # read back by a later warp (a count updated twice).
    tc0 = [tc_ref[t] for t in range(_NT)]
    mt0 = [mt_ref[t] for t in range(_NT)]
    mp0 = mp_ref[0]
    member = [pa_ref[t * slots + idx] > 0 for t in range(_NT)]
    valid = member[0] | member[1] | member[2]
    cur = jnp.where(member[0], _I[0], jnp.where(member[1], _I[1], jnp.where(member[2], _I[2], _I[0])))
    # A slot drawn twice takes its last TD error: only its last occurrence writes.
    later_same = (idx[None, :] == idx[:, None]) & (jnp.arange(n)[None, :] > jnp.arange(n)[:, None])
    writes = valid & (jnp.sum(later_same.astype(jnp.int32), axis=1) == _I[3])
    p, pw, new = _written(d, cur, prm_refs)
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
    for t in range(_NT):
        gain = jnp.sum(jnp.where(new == _I[t], wi, _I[3])) - jnp.sum(jnp.where(cur == _I[t], wi, _I[3]))
        tc_ref[t] = tc0[t] + gain
        mt_ref[t] = mt[t]
    mp_ref[0] = jnp.maximum(mp0, jnp.max(jnp.where(writes, p, 0.0)))


def _refresh_overlaid(draw, idx_ref, td_ref, pa_ref, bm_ref, prm_refs, nb, bs):
    """A refreshing program of _fused_update_kernel: one draw's block, its three tier sums over the leaves,
    each leaf some draw hits taken as the last such draw writes it."""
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


def _fused_update_kernel(prio_in, pa_in, bm_in, tc_in, mp_in, mt_in, idx_ref, td_ref, tiers_ref, *refs, nb, bs,
                         interpret):  # fmt: skip
    """The update in one kernel of n + 1 programs: one (_WRITER) writes the slots and the scalars, each of
    the n others recomputes one draw's block sums (both halves at once: the kernel takes as long as the
    longer, not the two in a row).

    The writing program is the only one that writes slots, so the others may read a slot before or after
    it is written. They use only what the write does not change: whether the slot is valid (a written slot
    stays valid), its tier when retier is off (kept) and the leaves this update does not write. Each leaf
    of the block that some draw hits takes the value the last such draw writes (p^alpha of its |delta|, in
    its new tier), so each block sum is the same whichever order the programs run in (and equal across the
    programs that share a block)."""
    # The state inputs are aliased to the outputs: everything is read and written through the output refs
    # (in program order), so no load can be moved past a store to the same memory.
    del prio_in, pa_in, bm_in, tc_in, mp_in, mt_in
    *prm_refs, prio_ref, pa_ref, bm_ref, tc_ref, mp_ref, mt_ref = refs
    j, n = pl.program_id(0), idx_ref.shape[0]
    writer = _WRITER % (n + 1)

    @pl.when(j == writer)
    def _():
        _write_slots(idx_ref, td_ref, tiers_ref, prm_refs, prio_ref, pa_ref, tc_ref, mp_ref, mt_ref, nb * bs,
                     interpret)  # fmt: skip

    @pl.when(j != writer)
    def _():
        _refresh_overlaid(
            j - (j > writer).astype(jnp.int32), idx_ref, td_ref, pa_ref, bm_ref, prm_refs, nb, bs
        )


def update_priorities(
    state: replay.ReplayState,
    indices: jax.Array,
    td_errors: jax.Array,
    params: replay.ReplayParams,
    tiers: jax.Array | None = None,
    *,
    interpret=False,
) -> replay.ReplayState:
    """`replay.update_priorities` by the update kernel (the same update; block sums and p^alpha may differ
    from replay's in the last bits: other summation order, exp(alpha log p) for pow)."""
    indices = jnp.asarray(indices, jnp.int32)
    _check(state, indices.shape[0], "indices")
    _, nb, bs = state.pa.shape
    tiers = jnp.full(indices.shape, -1, jnp.int32) if tiers is None else jnp.asarray(tiers, jnp.int32)
    arrays = (state.priority.reshape(-1), state.pa.reshape(-1), state.block_mass.reshape(-1),
              state.tier_count, state.max_priority.reshape(1), state.tier_mean_td)  # fmt: skip
    out = tuple(jax.ShapeDtypeStruct(x.shape, x.dtype) for x in arrays)
    call = pl.pallas_call(
        functools.partial(_fused_update_kernel, nb=nb, bs=bs, interpret=interpret), out_shape=out,
        grid=(indices.shape[0] + 1,), input_output_aliases={i: i for i in range(6)},
        name="sspdqn_replay_update", **_options(interpret),
    )  # fmt: skip
    prm = (params.alpha, params.epsilon, params.tau_h, params.tau_l, params.retier)
    prio, pa, bm, tc, mp, mt = call(
        *arrays, indices, jnp.asarray(td_errors, jnp.float32), tiers, *_scalars(prm)
    )
    return state.replace(
        priority=prio.reshape(state.priority.shape), pa=pa.reshape(state.pa.shape),
        block_mass=bm.reshape(state.block_mass.shape), tier_count=tc, max_priority=mp.reshape(()),
        tier_mean_td=mt,
    )  # fmt: skip


def make_buffer(interpret: bool = False) -> replay.Buffer:
    """`replay.STRATIFIED` with `sample` and `update_priorities` by these kernels; `interpret=True` runs
    them in Pallas' interpreter (any backend, slow: for tests)."""
    return replay.STRATIFIED._replace(
        sample=functools.partial(sample, interpret=interpret),
        update_priorities=functools.partial(update_priorities, interpret=interpret),
    )


PALLAS = make_buffer()
"""The stratified buffer with its sample and update as Pallas kernels (a GPU is needed)."""
