"""The fused train step's time on one card, per (agents x envs per agent) point and precision, for the grid
(grid20's network, batch, 100k buffer) and optionally the lidar robot (lidar8's, 10k buffer); each row also
carries XLA's cost analysis of the compiled chunk and the step model's FLOPs and bytes (benchmarks/
step_model.py), so the achieved fraction of peak and the roofline bound sit beside the time.

    python benchmarks/gpu/step_bench.py --out $OUT/step --tag base               # grid, every point, default
    python benchmarks/gpu/step_bench.py --out $OUT/step --precisions bf16,highest --points 1x1,20x8,500x8
    XLA_FLAGS=--xla_gpu_enable_command_buffer= python benchmarks/gpu/step_bench.py --tag cmdbuf-off ...
    python benchmarks/gpu/step_bench.py --env lidar --points 1x1,20x8,200x8 ...  # needs mujoco / mjx
    python benchmarks/gpu/step_bench.py --smoke --out /tmp/sb                     # tiny sizes, on a CPU

A point's time is the median of --repeats chunks of --steps vectorized steps after a warm-up chunk (compile
and buffer fill excluded; updates run from the first timed step), each ended by block_until_ready. Rows are
appended to DIR/step_bench.jsonl as each point finishes (DIR/step_bench.csv rewritten), so a timeout loses
only the point under way; points left when --budget-s has passed are skipped (a row says so). A point that
fails (e.g. out of memory) writes its error and the run goes on.
"""

import argparse
import csv
import datetime
import json
import os
import statistics
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import jax  # noqa: E402
import step_model  # noqa: E402

from sspdqn_jax.core import trainer  # noqa: E402
from sspdqn_jax.run import io  # noqa: E402


def commit() -> str:
    """The commit the tree ran from, as a run records it (git, or the COMMIT file where git lags or is absent)."""
    r = io.revision(ROOT)
    return r["commit"][:12] + ("-dirty" if r["dirty"] else "")


def measure(preset, agents, n_envs, precision, a) -> dict:
    env, cfg, hps, keys, ep = step_model.step_agents(
        preset, agents, n_envs, a.capacity, precision, a.steps, a.episodes, a.grid_size
    )
    tr = trainer.make_train(env, cfg, ep)
    t0 = time.perf_counter()
    state = jax.block_until_ready(jax.jit(jax.vmap(tr.init))(hps, keys))
    compiled = jax.jit(jax.vmap(tr.run_chunk), donate_argnums=0).lower(state, hps).compile()
    compile_s = time.perf_counter() - t0
    ca = compiled.cost_analysis()
    ca = (ca[0] if isinstance(ca, list) else ca) or {}
    t0 = time.perf_counter()
    for _ in range(-(-cfg.learning_starts // (a.steps * n_envs))):  # warm-up: past learning_starts
        state = jax.block_until_ready(compiled(state, hps))
    warm_s = time.perf_counter() - t0
    walls = []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        state = jax.block_until_ready(compiled(state, hps))
        walls.append(time.perf_counter() - t0)
    us = statistics.median(walls) / a.steps * 1e6
    updates = int(jax.device_get(state.n_updates).sum())
    f, b = step_model.totals(step_model.model(step_model.PRESETS[preset], n_envs, a.capacity))
    row = dict(
        us_per_step=us,
        us_min=min(walls) / a.steps * 1e6,
        us_max=max(walls) / a.steps * 1e6,
        agent_updates_per_s=agents / us * 1e6,
        env_steps_per_s=agents * n_envs / us * 1e6,
        compile_s=compile_s,
        warmup_s=warm_s,
        updates_done=updates,
        nonfinite_agents=int(jax.device_get(state.nonfinite).sum()),
        # XLA's cost analysis counts a while loop's body once: these are one step's
        xla_flops_step=float(ca.get("flops", 0.0)),
        xla_bytes_step=float(ca.get("bytes accessed", 0.0)),
        model_flops_step=f * agents,
        model_bytes_step=b * agents,
    )
    card = "h200" if "H200" in jax.devices()[0].device_kind else "h100"  # (a CPU is read as an H100)
    row.update(step_model.fraction_of_peak(f * agents, b * agents, us * 1e-6, card, precision))
    return row


def measure_env(preset, agents, n_envs, a) -> dict:
    """The env step alone at the point (agents x n_envs envs, uniform random actions, auto-reset), timed as the
    train step is: what share of the step is the env's (the MJX physics and ray casts on the lidar robot, which
    the step model does not count)."""
    env, _, hps, _, _ = step_model.step_agents(
        preset, agents, n_envs, a.capacity, "default", a.steps, a.episodes, a.grid_size
    )
    # [agents, n_envs]: each agent's envs share its env params, as in the trainer
    reset = jax.vmap(jax.vmap(env.reset, in_axes=(0, None)))
    env_step = jax.vmap(jax.vmap(env.step, in_axes=(0, 0, 0, None)))

    params = hps.env
    if hasattr(env, "refresh_bank"):  # each agent's map bank, as the trainer's init draws it
        params = jax.vmap(lambda k, p: env.refresh_bank(k, p, new_map=True))(
            jax.random.split(jax.random.key(2), agents), params
        )
    keys = jax.random.split(jax.random.key(1), agents * n_envs).reshape(agents, n_envs)
    _, states = jax.jit(reset)(keys, params)

    def chunk(states, key):
        def body(states, k):
            k_act, k_step = jax.random.split(k)
            actions = jax.random.randint(k_act, (agents, n_envs), 0, env.num_actions)
            ks = jax.random.split(k_step, agents * n_envs).reshape(agents, n_envs)
            return env_step(ks, states, actions, params)[1], None

        return jax.lax.scan(body, states, jax.random.split(key, a.steps))[0]

    compiled = jax.jit(chunk, donate_argnums=0).lower(states, jax.random.key(3)).compile()
    states = jax.block_until_ready(compiled(states, jax.random.key(4)))
    walls = []
    for i in range(a.repeats):
        t0 = time.perf_counter()
        states = jax.block_until_ready(compiled(states, jax.random.key(5 + i)))
        walls.append(time.perf_counter() - t0)
    return dict(env_us_per_step=statistics.median(walls) / a.steps * 1e6)


def write(out: Path, rows: list[dict]) -> None:
    keys = sorted({k for r in rows for k in r})
    with open(out / "step_bench.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=os.environ.get("OUT", "benchmarks/out") + "/step")
    p.add_argument("--env", default="grid", choices=("grid", "lidar"))
    p.add_argument("--points", default="1x1,1x8,20x1,20x8,200x1,200x8,500x1,500x8", help="AGENTSxENVS,...")
    p.add_argument("--precisions", default="default")
    p.add_argument("--capacity", type=int, default=None, help="default: grid20's 100k, lidar8's 10k")
    p.add_argument("--episodes", type=int, default=None, help="metric rows per agent (default: the preset's)")
    p.add_argument("--steps", type=int, default=100, help="vectorized steps per timed chunk")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--budget-s", type=float, default=420.0, help="skip the points left after this")
    p.add_argument("--tag", default="base", help="names this call's rows (e.g. the XLA flags it runs under)")
    p.add_argument("--grid-size", type=int, default=20)
    p.add_argument(
        "--env-time", action="store_true", help="also time the env step alone at each point (first precision)"
    )
    p.add_argument(
        "--smoke", action="store_true", help="tiny sizes (1x1, 2x2; 16 steps; 512 slots) for a CPU"
    )
    a = p.parse_args(argv)
    if a.smoke:
        a.points, a.steps, a.repeats, a.capacity, a.episodes = "1x1,2x2", 16, 2, 512, 50
    preset = "grid20" if a.env == "grid" else "lidar8"
    a.capacity = a.capacity or step_model.PRESETS[preset]["capacity"]
    a.episodes = a.episodes or (100_000 if a.env == "grid" else 16_000)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    dev = jax.devices()[0]
    meta = dict(
        card=getattr(dev, "device_kind", "?"),
        platform=dev.platform,
        jax=jax.__version__,
        commit=commit(),
        date=datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        xla_flags=os.environ.get("XLA_FLAGS", ""),
        tag=a.tag,
        env=a.env,
        capacity=a.capacity,
        steps=a.steps,
        repeats=a.repeats,
    )
    print(json.dumps(meta), flush=True)
    jsonl = out / "step_bench.jsonl"
    rows = [json.loads(x) for x in jsonl.read_text().splitlines()] if jsonl.is_file() else []
    start = time.perf_counter()
    points = [tuple(int(v) for v in x.split("x")) for x in a.points.split(",") if x]
    for precision in a.precisions.split(","):
        for agents, n_envs in points:
            row = dict(meta, agents=agents, n_envs=n_envs, precision=precision)
            if time.perf_counter() - start > a.budget_s:
                row["skipped"] = f"--budget-s {a.budget_s:g} passed"
            else:
                try:
                    row.update(measure(preset, agents, n_envs, precision, a))
                    if a.env_time and precision == a.precisions.split(",")[0]:
                        row.update(measure_env(preset, agents, n_envs, a))
                        row["env_share"] = row["env_us_per_step"] / row["us_per_step"]
                except Exception as e:  # noqa: BLE001 (one point's failure, e.g. out of memory, must not end the run)
                    row["error"] = f"{type(e).__name__}: {str(e).splitlines()[0][:300] if str(e) else ''}"
                    traceback.print_exc()
            rows.append(row)
            with open(jsonl, "a") as fh:
                fh.write(json.dumps(row) + "\n")
            write(out, rows)
            show = {k: row[k] for k in ("tag", "precision", "agents", "n_envs") if k in row}
            show |= {k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()
                     if k in ("us_per_step", "agent_updates_per_s", "frac_flops", "frac_bw", "roofline_us",
                              "measured_over_roofline", "compile_s", "env_us_per_step", "env_share", "error",
                              "skipped")}  # fmt: skip
            print(json.dumps(show), f"[{time.perf_counter() - start:.0f} s]", flush=True)


if __name__ == "__main__":
    main()
