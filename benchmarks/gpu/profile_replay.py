"""Where the replay step's time goes on a GPU: per-kernel times from a jax.profiler trace, per scan step.

    python benchmarks/gpu/profile_replay.py --out DIR [--capacity 10000] [--iters 50]

For the uniform ring buffer and the ss_per rows of bench_replay.py (tree descent by the backend's compiled
kernel with impl='kernel', and by the XLA path; exponential race without block index), runs one jitted
lax.scan of `--iters` steps under the profiler, then sums the device events
of the trace by kernel name. Writes DIR/profile_replay.md (tables: kernel, launches per step, us per step)
and the compiled HLO of each scan body (DIR/hlo_*.txt) so the kernels can be traced back to ops.
"""

import argparse
import collections
import gzip
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
import bench_replay as br  # noqa: E402

from sspdqn_jax import replay  # noqa: E402


def device_events(trace_dir: pathlib.Path):
    """(name, duration us) of every event on a device timeline of the newest trace under trace_dir."""
    files = sorted(trace_dir.rglob("*.trace.json.gz"), key=lambda p: p.stat().st_mtime)
    if not files:
        return []
    data = json.loads(gzip.open(files[-1]).read())
    pids = {
        e["pid"]: e["args"]["name"]
        for e in data.get("traceEvents", [])
        if e.get("ph") == "M" and e.get("name") == "process_name"
    }
    dev = {p for p, n in pids.items() if "/device:GPU" in n or "stream" in n.lower()}
    print("trace timelines:", sorted(pids.values()), "-> device:", sorted(pids[p] for p in dev), flush=True)
    return [
        (e["name"], float(e.get("dur", 0.0)))
        for e in data.get("traceEvents", [])
        if e.get("ph") == "X" and e.get("pid") in dev
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--capacity", type=int, default=10_000)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--out", default="profile_out")
    ap.add_argument("--cases", default="", help="comma list of the cases to run (default: all)")
    args = ap.parse_args()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cap, B, T = args.capacity, args.batch, args.iters
    ex = br.transition_example((7, 7, 2), 6)
    key = jax.random.key(0)
    rp = replay.PRESETS["ss_per"]
    cases = {
        "uniform": (br.uniform_runner(B, T), (br.random_batch(key, ex, cap), jnp.int32(cap), jnp.float32(0))),
        "ss_per_tree_kernel": (
            br.ours_runner(B, T, "compare_all@kernel"),  # C on a CPU, Pallas on a GPU
            (br.ours_filled(key, ex, cap, rp), rp, 0.0),
        ),
        "ss_per_tree_xla": (
            br.ours_runner(B, T, "compare_all@xla"),
            (br.ours_filled(key, ex, cap, rp), rp, 0.0),
        ),
        "ss_per_race_none": (
            br.ours_runner(B, T, "race:none"),
            (br.ours_filled(key, ex, cap, rp, "none"), rp, 0.0),
        ),
    }
    if args.cases:
        unknown = set(args.cases.split(",")) - set(cases)
        if unknown:
            ap.error(f"--cases: unknown {sorted(unknown)}; choose from {sorted(cases)}")
        cases = {n: c for n, c in cases.items() if n in args.cases.split(",")}
    lines = [
        f"- device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}",
        f"- date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; capacity {cap}, batch {B}, "
        f"{T} scan steps per profiled call",
        "",
    ]
    for name, (run, carry) in cases.items():
        carry = jax.tree.map(jnp.asarray, carry)
        fn = jax.jit(run)
        compiled = fn.lower(carry, key).compile()
        (out / f"hlo_{name}.txt").write_text(compiled.as_text())
        jax.block_until_ready(fn(carry, key))  # warm
        t0 = time.perf_counter()
        jax.block_until_ready(fn(carry, key))
        wall = (time.perf_counter() - t0) / T * 1e6
        tdir = out / f"trace_{name}"
        jax.profiler.start_trace(str(tdir))
        jax.block_until_ready(fn(carry, key))
        jax.profiler.stop_trace()
        ev = device_events(tdir)
        agg = collections.defaultdict(lambda: [0, 0.0])
        for n, d in ev:
            agg[n][0] += 1
            agg[n][1] += d
        busy = sum(v[1] for v in agg.values()) / T
        lines += [
            f"## {name}: wall {wall:.1f} us/step, device busy {busy:.1f} us/step, "
            f"{sum(v[0] for v in agg.values()) / T:.1f} device events/step",
            "",
            "| kernel | per step | us per step |",
            "|---|---:|---:|",
        ]
        for n, (c, d) in sorted(agg.items(), key=lambda kv: -kv[1][1])[:40]:
            lines.append(f"| `{n[:90]}` | {c / T:.2f} | {d / T:.2f} |")
        lines.append("")
        print("\n".join(lines[-45:]), flush=True)
    (out / "profile_replay.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
