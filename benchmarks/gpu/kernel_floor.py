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

  python benchmarks/gpu/kernel_floor.py [--capacity 10000] [--batch 64] [--iters 200] [--repeats 5]

On a CPU the kernels run in interpret mode (a correctness check of the script, not a timing).

Read the added microseconds rather than the ratios: the carry is not donated and each call is timed whole,
so the uniform row here (17-19 us on an H100, session 8) carries a per-call overhead that
`bench_replay.py`'s uniform row (12.6 us) does not, which lowers every ratio here.
"""

import argparse
import functools
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import bench_replay as br  # noqa: E402

from sspdqn_jax.replay_gpu import _tile_offsets  # noqa: E402


def _trivial(x_ref, acc_ref, out_ref):
    # One load of each input and one store: the least a kernel on the dependency chain can do.
    out_ref[...] = acc_ref[...] + x_ref[...].astype(jnp.float32)


def pallas_options() -> dict:
    """pallas_call options: Triton with one warp on a GPU, interpret mode elsewhere."""
    if jax.default_backend() != "gpu":
        return {"interpret": True}
    from jax.experimental.pallas import triton as plgpu

    return {"compiler_params": plgpu.CompilerParams(num_warps=1, num_stages=1)}


def trivial_call(x, acc, name):
    out = jax.ShapeDtypeStruct(acc.shape, acc.dtype)
    return pl.pallas_call(_trivial, out_shape=out, name=name, **pallas_options())(x, acc)


def _sample_shape(idx_ref, bm_ref, pa_ref, out_ref, w_ref, *, nb, k):
    # Round 1: this draw's random index and a [groups, k] tile of block masses; round 2: the [k, k] leaves
    # of a block chosen from both.
    j = pl.program_id(0)
    off, ok = _tile_offsets(nb // k, k)
    tile = jnp.where(ok, bm_ref[off], 0.0)
    block = jnp.where(jnp.sum(tile) >= 0, idx_ref[j] % nb, 0)
    off, ok = _tile_offsets(k, k)
    leaves = jnp.where(ok, pa_ref[block * k * k + off], 0.0)
    out_ref[j] = block * k * k + jnp.minimum(jnp.sum((leaves > 0.5).astype(jnp.int32)), k * k - 1)
    w_ref[j] = jnp.sum(leaves)


def _update_shape(idx_ref, td_ref, pa_in, bm_in, pa_ref, bm_ref, *, k):
    # Store this draw's slot, then its block's [k, k] leaves summed into the block's mass.
    del pa_in, bm_in  # aliased to the outputs
    j = pl.program_id(0)
    i = idx_ref[j]
    pa_ref[i] = td_ref[j]
    block = i // (k * k)
    off, ok = _tile_offsets(k, k)
    bm_ref[block] = jnp.sum(jnp.where(ok, pa_ref[block * k * k + off], 0.0))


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


def runner(batch: int, iters: int, n_kernels: int, k: int = 10):
    """bench_replay.uniform_runner's step, plus `n_kernels` trivial kernels: one after the draw (fed by the
    indices, as the sample kernel), one after the TD errors (as the update kernel). n_kernels = 3: the grid
    shapes instead (the carried vector then holds the leaves and the block masses)."""

    def step(carry, key):
        storage, count, acc, vec = carry
        k1, k2 = jax.random.split(key)
        idx = jax.random.randint(k1, (batch,), 0, count)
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


def main() -> None:
    a = parse_args(__doc__)
    key = jax.random.key(0)
    example = br.transition_example((7, 7, 2), 6)
    storage = br.random_batch(key, example, a.capacity)
    k = 10  # blocks of k x k leaves (in 16 x 16 tiles), groups of k blocks: the library's fan-out at 10k
    runs = {n: jax.jit(runner(a.batch, a.iters, n, k)) for n in (0, 1, 2, 3)}
    carry0 = (storage, jnp.int32(a.capacity), jnp.float32(0), jnp.zeros((a.batch,), jnp.float32))
    nb = k * -(-a.capacity // k**3)
    leaves = (jax.random.uniform(key, (nb * k * k,)), jnp.ones((nb,), jnp.float32))
    carries = {n: carry0 if n < 3 else (*carry0[:3], leaves) for n in runs}
    times = {n: [] for n in runs}
    for r in range(a.repeats + 1):  # round 0 compiles and warms up; rows interleaved round by round
        for n, run in runs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(run(carries[n], jax.random.fold_in(key, r)))
            if r:
                times[n].append((time.perf_counter() - t0) / a.iters * 1e6)
    med = {n: sorted(t)[len(t) // 2] for n, t in times.items()}
    print(f"# device: {jax.devices()[0].device_kind}, jax {jax.__version__}, C={a.capacity}, B={a.batch}, "
          f"{a.iters} scan steps, median of {a.repeats}")  # fmt: skip
    print("| step | wall us/iter (median) | min | / uniform |")
    print("|---|---:|---:|---:|")
    names = {0: "uniform buffer", 1: "+ 1 trivial kernel", 2: "+ 2 trivial kernels",
             3: "+ grid shapes (2-round sample, max, 1-round update)"}  # fmt: skip
    for n in runs:
        print(f"| {names[n]} | {med[n]:.1f} | {min(times[n]):.1f} | {med[n] / med[0]:.2f}x |")


if __name__ == "__main__":
    main()
