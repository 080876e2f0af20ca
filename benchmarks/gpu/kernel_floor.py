"""The floor under any per-step replay kernel: the uniform buffer's step plus 0, 1 or 2 trivial kernels.

The GPU goal of issue 3 asks that ss_per's sample + update_priorities cost at most 1.25x the uniform buffer
at 10k slots (batch 64). The Pallas path is the uniform step's own kernels plus one sample kernel and one
update kernel. This script measures what that shape costs when the two kernels do (almost) nothing: each
trivial kernel reads the step's indices (or TD errors) and a carried [B] vector and writes it back, so it
sits on the step's dependency chain like the real kernels. If the uniform step plus two trivial kernels is
already above 1.25x, no per-step sample kernel + update kernel can meet the goal, however fast inside.

  python benchmarks/gpu/kernel_floor.py [--capacity 10000] [--batch 64] [--iters 200] [--repeats 5]

On a CPU the kernels run in interpret mode (a correctness check of the script, not a timing).

Read the added microseconds rather than the ratios: the carry is not donated and each call is timed whole,
so the uniform row here (17-19 us on an H100, session 8) carries a per-call overhead that
`bench_replay.py`'s uniform row (12.6 us) does not, which lowers every ratio here.
"""

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import bench_replay as br  # noqa: E402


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


def runner(batch: int, iters: int, n_kernels: int):
    """bench_replay.uniform_runner's step, plus `n_kernels` trivial kernels: one after the draw (fed by the
    indices, as the sample kernel), one after the TD errors (as the update kernel)."""

    def step(carry, key):
        storage, count, acc, vec = carry
        k1, k2 = jax.random.split(key)
        idx = jax.random.randint(k1, (batch,), 0, count)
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
    runs = {n: jax.jit(runner(a.batch, a.iters, n)) for n in (0, 1, 2)}
    carry0 = (storage, jnp.int32(a.capacity), jnp.float32(0), jnp.zeros((a.batch,), jnp.float32))
    times = {n: [] for n in runs}
    for r in range(a.repeats + 1):  # round 0 compiles and warms up; rows interleaved round by round
        for n, run in runs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(run(carry0, jax.random.fold_in(key, r)))
            if r:
                times[n].append((time.perf_counter() - t0) / a.iters * 1e6)
    med = {n: sorted(t)[len(t) // 2] for n, t in times.items()}
    print(f"# device: {jax.devices()[0].device_kind}, jax {jax.__version__}, C={a.capacity}, B={a.batch}, "
          f"{a.iters} scan steps, median of {a.repeats}")  # fmt: skip
    print("| step | wall us/iter (median) | min | / uniform |")
    print("|---|---:|---:|---:|")
    names = {0: "uniform buffer", 1: "+ 1 trivial kernel", 2: "+ 2 trivial kernels"}
    for n in runs:
        print(f"| {names[n]} | {med[n]:.1f} | {min(times[n]):.1f} | {med[n] / med[0]:.2f}x |")


if __name__ == "__main__":
    main()
