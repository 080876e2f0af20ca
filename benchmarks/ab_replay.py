"""Side-by-side cost of two or more versions of `sspdqn_jax/replay.py`, in one process, rows interleaved.

    git archive OLD sspdqn_jax | tar x -C /tmp/old     # any directories that hold a sspdqn_jax/ package
    python benchmarks/ab_replay.py /tmp/old . --capacity 10000 --repeats 15

Each version is imported under its own name and timed on the same filled buffer contents: the ss_per step
of bench_replay.py (sample + update_priorities per lax.scan iteration), alone and vmapped over 4 agents,
beside the plain uniform ring buffer and flashbax's PER. Every round runs every row once, so a change of
load on a shared machine hits all rows alike; the minimum over rounds is the robust figure on a loaded CPU.
"""

import argparse
import importlib
import pathlib
import shutil
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import bench_replay as br  # noqa: E402


def import_version(i: int, src: str, root: pathlib.Path):
    """Copies src/sspdqn_jax to root/sspdqn_v{i} with its self-imports renamed, and imports its replay."""
    name = f"sspdqn_v{i}"
    shutil.copytree(pathlib.Path(src) / "sspdqn_jax", root / name)
    for f in (root / name).glob("*.py"):
        f.write_text(f.read_text().replace("sspdqn_jax", name))
    return importlib.import_module(f"{name}.replay")


def scan_runner(step, iters: int):
    def run(carry, key):
        carry, _ = jax.lax.scan(lambda c, k: (step(c, k), None), carry, jax.random.split(key, iters))
        return carry

    return jax.jit(run)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("versions", nargs="+", help="directories holding a sspdqn_jax/ package")
    ap.add_argument("--capacity", type=int, default=10_000)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--iters", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--agents", type=int, default=4, help="vmapped row (0: none)")
    args = ap.parse_args()
    cap, B = args.capacity, args.batch
    ex = br.transition_example((7, 7, 2), 6)
    root = pathlib.Path(tempfile.mkdtemp(prefix="ab_replay_"))
    sys.path.insert(0, str(root))
    key = jax.random.key(0)
    k1, k2, k3 = jax.random.split(key, 3)
    data, td0, td1 = (
        br.random_batch(k1, ex, cap),
        jax.random.exponential(k2, (cap,)),
        jax.random.exponential(k3, (cap,)),
    )

    rows = []  # (name, jitted run, initial carry)
    storage = jax.tree.map(jnp.copy, data)

    def uniform(c, k):
        acc = c
        ka, kb = jax.random.split(k)
        idx = jax.random.randint(ka, (B,), 0, cap)
        tr = jax.tree.map(lambda x: x[idx], storage)
        return acc + br.checksum(tr) + jnp.sum(br.fake_td(kb, tr, B))

    rows.append(("uniform ring buffer", scan_runner(uniform, args.iters), jnp.float32(0)))
    buf, fstate, _ = br.flashbax_setup(key, ex, cap, B)
    frun = jax.jit(br.flashbax_runner(buf, cap - 1, B, args.iters))
    rows.append(("flashbax PER", lambda c, k: frun(c, k)[1], (fstate, jnp.float32(0))))

    for i, src in enumerate(args.versions):
        replay = import_version(i, src, root)
        rp = replay.PRESETS["ss_per"]
        st = jax.jit(replay.add)(replay.init(ex, cap), data, td0, rp)
        st = jax.jit(replay.update_priorities)(st, jnp.arange(cap), td1, rp)

        def step(c, k, replay=replay, rp=rp):
            s, acc = c
            ka, kb = jax.random.split(k)
            smp = replay.sample(ka, s, B, rp)
            s = replay.update_priorities(s, smp.indices, br.fake_td(kb, smp.transitions, B), rp, smp.tiers)
            return s, acc + br.checksum(smp.transitions) + jnp.sum(smp.weights)

        rows.append((f"v{i} ss_per ({src})", scan_runner(step, args.iters), (st, jnp.float32(0))))
        if args.agents:
            stack = jax.tree.map(lambda x: jnp.stack([x] * args.agents), st)
            n = args.agents
            vstep = lambda c, k, step=step, n=n: jax.vmap(step)(c, jax.random.split(k, n))  # noqa: E731
            rows.append((f"v{i} ss_per x{n} vmapped", scan_runner(vstep, args.iters), (stack, jnp.zeros(n))))

    for _, run, c0 in rows:  # compile and warm up
        jax.block_until_ready(run(c0, key))
    times = {name: [] for name, _, _ in rows}
    for r in range(args.repeats):
        for name, run, c0 in rows:
            t0 = time.perf_counter()
            jax.block_until_ready(run(c0, jax.random.fold_in(key, r)))
            times[name].append((time.perf_counter() - t0) / args.iters * 1e6)
    u = min(times["uniform ring buffer"])
    dev = f"{jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}"
    print(f"capacity {cap}, batch {B}, {args.iters} iterations x {args.repeats} interleaved rounds, {dev}, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}\n")  # fmt: skip
    print("| row | median us/iter | min us/iter | min / uniform min |\n|---|---:|---:|---:|")
    for name, t in times.items():
        print(f"| {name} | {np.median(t):.1f} | {min(t):.1f} | {min(t) / u:.2f} |")
    shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
