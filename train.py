"""Train SS-PER-DQN and its baselines: seed sweeps and ablation grids as one jitted, vmapped program.

    python train.py                                  # small default, minutes on a CPU
    python train.py --preset paper --env grid        # the paper's Table 3 protocol (GPU)
    python train.py --variants dqn,per,ss,ss_per --reward-modes sparse,shaped --seeds 5

Every (variant x reward mode x seed) combination is one agent; all agents train in one XLA program, vmapped.
Writes results/<run>/: config.json (with provenance), agents.json, metrics.npz, eval.npz, latency.json,
summary.json, table.md and figures (see sspdqn_jax/report.py). `--resume` continues an interrupted run from its
last checkpoint to the same final numbers.
"""

import argparse
import datetime
import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

VARIANTS = ("dqn", "per", "ss", "ss_per")
REWARD_MODES = ("sparse", "shaped")
PAPER_REWARD = {"dqn": "sparse", "per": "sparse", "ss": "sparse", "ss_per": "shaped"}
SMALL_DEFAULT = dict(
    env="grid",
    variants="dqn,ss_per",
    reward_modes="paper",
    seeds=2,
    episodes=300,
    max_steps=100,
    grid_size=10,
    density=0.1,
    learning_starts=500,
    chunk_steps=500,
    eval_episodes=100,
)
PAPER = dict(
    variants="dqn,per,ss,ss_per",
    reward_modes="sparse,shaped",
    seeds=5,
    episodes=1000,
    max_steps=500,
    grid_size=20,
    density=0.2,
    learning_starts=1000,
    chunk_steps=2000,
    eval_episodes=200,
)


def preset_params(variant: str, is_weights: str = "tier"):
    """The variant's ReplayParams; with is_weights="global" the variants that correct by IS (per, ss_per) use
    each slot's true marginal probability instead of eq. (5)'s per-tier one (docs/replay.md); others unchanged."""
    import jax.numpy as jnp

    from sspdqn_jax import replay

    rp = replay.PRESETS[variant]
    if is_weights == "global" and int(rp.is_mode) != replay.IS_MODES["off"]:
        rp = rp.replace(is_mode=jnp.full_like(rp.is_mode, replay.IS_MODES["global"]))
    return rp


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    a = p.add_argument
    a(
        "--preset",
        choices=["small", "paper"],
        default="small",
        help="'small': a CPU-sized default; 'paper': Table 3's protocol (4 variants x both reward modes x 5 seeds x "
        "1,000 episodes x <= 500 steps, 20x20 grid at density 0.2, 200 test episodes). Explicit flags override it.",
    )
    a("--env", choices=["grid", "lidar"], default=None, help="environment (default grid)")
    a("--scenario", choices=["static", "dynamic"], default="static", help="lidar scenario")
    a("--variants", default=None, help=f"comma list from {','.join(VARIANTS)}")
    a(
        "--reward-modes",
        default=None,
        help="comma list from sparse,shaped (each variant runs with each), or 'paper': the paper's assignment "
        "(baselines sparse, ss_per shaped)",
    )
    a("--seeds", type=int, default=None, help="number of seeds per (variant, reward mode)")
    a("--seed-start", type=int, default=0, help="first seed")
    a("--episodes", type=int, default=None, help="training episodes per agent")
    a("--max-steps", type=int, default=None, help="max steps per episode")
    a("--grid-size", type=int, default=None, help="grid side length (grid env)")
    a("--density", type=float, default=None, help="obstacle density in [0, 0.9) (grid env)")
    a("--fixed-map", action="store_true", help="keep one map per agent across episodes (grid env)")
    a(
        "--egocentric",
        action="store_true",
        help="grid env: depth patch turned so the heading points up and goal (dx, dy) in the robot frame "
        "(docs/grid_world.md, 'Egocentric observation'; not the default reading, docs/paper-notes.md)",
    )
    a(
        "--theta-max",
        type=float,
        default=30.0,
        help="grid env: eq. (1)'s heading-change threshold in degrees (30 = the paper's constant, every 45-degree "
        "turn then pays lambda2; 45 = single turns unpenalised; docs/paper-notes.md)",
    )
    a(
        "--loss",
        choices=["squared", "huber"],
        default="squared",
        help="TD loss: 'squared' = eq. (8); 'huber' = an option beyond the paper (sspdqn_jax/losses.py)",
    )
    a("--n-envs", type=int, default=1, help="envs per agent (1 = the paper's protocol)")
    a("--batch-size", type=int, default=64, help="mini-batch size B")
    a("--buffer", type=int, default=10_000, help="replay capacity")
    a(
        "--sampler",
        choices=["tree", "race"],
        default="tree",
        help="how the replay draws batches (same law): 'tree' descends exact block sums (cheap on CPU); 'race' "
        "runs an exponential race over the whole buffer (one wide pass; slower in the train step on both CPU and "
        "an H100, so 'tree' is the default; docs/replay.md)",
    )
    a(
        "--is-weights",
        choices=["tier", "global"],
        default="tier",
        help="importance weights of the IS variants (per, ss_per): 'tier' = eq. (5) as the paper states it "
        "(N = tier size); 'global' = each slot's true marginal probability (an ablation beyond the paper)",
    )
    a("--learning-starts", type=int, default=None, help="transitions stored before the first update")
    a("--lr", type=float, default=1e-3, help="Adam learning rate")
    a("--gamma", type=float, default=0.99, help="discount factor")
    a("--target-update", type=int, default=100, help="hard target sync every C gradient updates")
    a("--eps-decay", type=float, default=0.995, help="per-episode epsilon decay")
    a("--chunk-steps", type=int, default=None, help="env steps per jitted chunk (host acts between chunks)")
    a("--eval-episodes", type=int, default=None, help="greedy test episodes per agent")
    a(
        "--time-limit",
        type=float,
        default=None,
        help="stop training after this many seconds (checked between chunks), then evaluate and report the agents "
        "as they are; config.json and table.md say the run was cut short and how many episodes each agent had",
    )
    a("--out", default="results", help="parent folder of run folders")
    a("--run-name", default=None, help="run folder name (default: derived from the settings)")
    a("--overwrite", action="store_true", help="replace an existing run folder")
    a("--resume", action="store_true", help="continue an interrupted run from its last checkpoint")
    a("--no-figures", action="store_true", help="skip the figures")
    a("--no-progress", action="store_true", help="no progress bar")
    a(
        "--checkpoint-seconds",
        type=float,
        default=60.0,
        help="save a checkpoint after a chunk once this many seconds passed since the last (0 = every chunk)",
    )
    a(
        "--stop-after-chunks",
        type=int,
        default=None,
        help="stop after N chunks, as an interruption would (tests)",
    )
    a("--devices", type=int, default=None, help="shard the agents over the first N devices (default: all)")
    a(
        "--distributed",
        action="store_true",
        help="several processes (one per host): call jax.distributed.initialize() first; the agents are "
        "sharded over every process's devices, process 0 writes the files (see docs/sharding.md)",
    )
    a(
        "--coordinator",
        default=None,
        help="with --distributed: process 0's host:port (default: $JAX_COORDINATOR_ADDRESS, else detected "
        "from SLURM/Open MPI)",
    )
    a(
        "--num-processes",
        type=int,
        default=None,
        help="with --distributed: number of processes (default: $JAX_NUM_PROCESSES, else detected)",
    )
    a(
        "--process-id",
        type=int,
        default=None,
        help="with --distributed: this process's index, 0 is the coordinator (default: $JAX_PROCESS_ID, else "
        "detected)",
    )
    return p


def init_distributed(args) -> None:
    """jax.distributed.initialize from the flags, else $JAX_COORDINATOR_ADDRESS / $JAX_NUM_PROCESSES /
    $JAX_PROCESS_ID, else JAX's own cluster detection (SLURM, Open MPI, ...) for whatever is still unset."""
    import jax

    def env_int(name):
        v = os.environ.get(name)
        return int(v) if v not in (None, "") else None

    jax.distributed.initialize(
        coordinator_address=args.coordinator or os.environ.get("JAX_COORDINATOR_ADDRESS") or None,
        num_processes=args.num_processes if args.num_processes is not None else env_int("JAX_NUM_PROCESSES"),
        process_id=args.process_id if args.process_id is not None else env_int("JAX_PROCESS_ID"),
    )


def resolve(args: argparse.Namespace) -> argparse.Namespace:
    """Fill unset options from the preset, then validate everything before anything compiles."""
    base = dict(SMALL_DEFAULT)
    if args.preset == "paper":
        base.update(PAPER)
    for k, v in base.items():
        if getattr(args, k, None) is None:
            setattr(args, k, v)
    errors = []
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in variants if v not in VARIANTS]
    if not variants or bad:
        errors.append(f"--variants: {bad or 'empty'} not in {VARIANTS}")
    if args.reward_modes != "paper":
        modes = [m.strip() for m in args.reward_modes.split(",") if m.strip()]
        badm = [m for m in modes if m not in REWARD_MODES]
        if not modes or badm:
            errors.append(f"--reward-modes: {badm or 'empty'} not in {REWARD_MODES} (or 'paper')")
    for name, lo in (
        ("seeds", 1),
        ("episodes", 1),
        ("max_steps", 1),
        ("eval_episodes", 1),
        ("n_envs", 1),
        ("grid_size", 5),
        ("chunk_steps", 1),
    ):
        if getattr(args, name) < lo:
            errors.append(f"--{name.replace('_', '-')}={getattr(args, name)} must be >= {lo}")
    if args.seed_start < 0:
        errors.append(f"--seed-start={args.seed_start} must be >= 0")
    if getattr(args, "time_limit", None) is not None and not args.time_limit > 0:
        errors.append(f"--time-limit={args.time_limit} must be > 0 seconds")
    if not 0.0 <= args.density < 0.9:
        errors.append(f"--density={args.density} must be in [0, 0.9)")
    args.egocentric = bool(getattr(args, "egocentric", False))  # absent from configs older than the flag
    if args.egocentric and args.env != "grid":
        errors.append(f"--egocentric is a Grid World option (--env grid), not --env {args.env}")
    if errors:
        raise SystemExit("train.py: invalid options:\n  " + "\n  ".join(errors))
    args.variant_list = variants
    return args


def agent_labels(args) -> list[dict]:
    labels = []
    for v in args.variant_list:
        modes = [PAPER_REWARD[v]] if args.reward_modes == "paper" else args.reward_modes.split(",")
        for m in modes:
            for s in range(args.seed_start, args.seed_start + args.seeds):
                labels.append(dict(variant=v, reward_mode=m.strip(), seed=s))
    return labels


def make_env(args):
    if args.env == "grid":
        from envs.grid_world import GridWorld

        env = GridWorld(size=args.grid_size)

        def params_for(mode):
            return env.make_params(
                reward_mode=mode,
                obstacle_density=args.density,
                fixed_map=args.fixed_map,
                max_steps=args.max_steps,
                egocentric=args.egocentric,
                theta_max=getattr(args, "theta_max", 30.0),  # absent from configs older than the flag
            )
    else:
        from envs.lidar_nav import LidarNav

        env = LidarNav()

        def params_for(mode):
            return env.make_params(reward_mode=mode, scenario=args.scenario, max_steps=args.max_steps)

    return env, params_for


def provenance() -> dict:
    import jax

    def git(*cmd):
        try:
            return subprocess.run(
                ["git", *cmd], capture_output=True, text=True, timeout=10, cwd=Path(__file__).parent
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    versions = {}
    for pkg in ("jax", "jaxlib", "flax", "optax", "chex", "mujoco", "mujoco-mjx", "numpy"):
        try:
            versions[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            pass
    d = jax.devices()[0]
    return dict(
        command=" ".join(["python", *sys.argv]),
        git_commit=(lambda h: h if len(h) == 40 else "unknown")(git("rev-parse", "HEAD")),
        git_dirty=bool(git("status", "--porcelain", "--untracked-files=no")),
        device=f"{d.platform}: {getattr(d, 'device_kind', '?')} x{jax.device_count()}",
        processes=jax.process_count(),
        date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        versions=versions,
        python=sys.version.split()[0],
    )


def atomic_write_json(path: Path, obj) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=1, default=float)
    os.replace(tmp, path)


def atomic_savez(dest: Path, **arrays) -> None:
    import numpy as np

    fd, tmp = tempfile.mkstemp(dir=dest.parent, prefix=f".{dest.stem}.", suffix=".npz")
    with os.fdopen(fd, "wb") as f:
        np.savez(f, **arrays)
    os.replace(tmp, dest)


def run(argv=None) -> Path:
    args = build_parser().parse_args(argv)
    if args.distributed:
        init_distributed(args)
    # With several processes, every process runs this whole function (the collectives need all of them);
    # only process 0 touches the run folder, and every host read goes through sharding.to_host.
    if args.resume:
        # A resumed run takes every setting from its own config.json, whatever else the command line says.
        if not args.run_name:
            raise SystemExit("train.py: --resume needs --run-name (the folder under --out to continue)")
        cfg_path = Path(args.out) / args.run_name / "config.json"
        if not cfg_path.exists():
            raise SystemExit(f"train.py: --resume: {cfg_path} not found")
        saved = json.loads(cfg_path.read_text())["args"]
        saved.update(
            resume=True,
            stop_after_chunks=args.stop_after_chunks,
            no_progress=args.no_progress,
            out=args.out,
            run_name=args.run_name,
        )
        args = argparse.Namespace(**saved)
    args = resolve(args)

    import jax
    import jax.numpy as jnp
    import numpy as np

    from sspdqn_jax import report, sharding, trainer
    from sspdqn_jax.evaluate import decision_latency_ms_per_agent, make_evaluate

    main = sharding.is_main()
    # Every process must name the same folder: the default name's time stamp is process 0's.
    stamp = sharding.agree(int(time.time())) if jax.process_count() > 1 else None
    now = datetime.datetime.now() if stamp is None else datetime.datetime.fromtimestamp(stamp)
    run_name = args.run_name or (
        f"{args.env}{'-' + args.scenario if args.env == 'lidar' else ''}-{args.preset}-"
        f"{now.strftime('%Y%m%d-%H%M%S')}"
    )
    run_dir = Path(args.out) / run_name
    refusal = None
    if run_dir.exists() and not (args.resume or args.overwrite):
        refusal = f"train.py: {run_dir} exists; pass --resume to continue it or --overwrite to replace it"
    elif args.resume and not (run_dir / "checkpoints" / "state.npz").exists():
        refusal = f"train.py: --resume: no checkpoint in {run_dir / 'checkpoints'}"
    # All processes check before process 0 creates anything, and all stop if any of them refuses.
    if sharding.any_process(refusal is not None):
        raise SystemExit(refusal or f"train.py: another process refused to start {run_dir}; see its output")

    labels = agent_labels(args)
    env, params_for = make_env(args)
    config = trainer.TrainConfig(
        n_episodes=args.episodes,
        batch_size=args.batch_size,
        buffer_capacity=args.buffer,
        learning_starts=args.learning_starts,
        target_update_every=args.target_update,
        n_envs=args.n_envs,
        chunk_steps=args.chunk_steps,
        eps_decay=args.eps_decay,
        replay_impl="stratified_race" if getattr(args, "sampler", "tree") == "race" else "stratified",
    )
    env_params = {m: params_for(m) for m in {lab["reward_mode"] for lab in labels}}
    hps = trainer.stack(
        [
            trainer.make_hparams(
                preset_params(lab["variant"], getattr(args, "is_weights", "tier")),
                env_params[lab["reward_mode"]],
                args.lr,
                args.gamma,
                loss=getattr(args, "loss", "squared"),
            )
            for lab in labels
        ]
    )
    # Common random numbers: agents that share a seed share network init, maps and exploration stream, so
    # variant comparisons are paired; different seeds differ in all three.
    keys = jnp.stack([jax.random.key_data(jax.random.key(lab["seed"])) for lab in labels])
    keys = jax.random.wrap_key_data(keys)
    # Agents are split over the devices; padded agents (copies of the last) are dropped before any write.
    mesh = sharding.make_mesh(getattr(args, "devices", None))
    args.devices = mesh.size
    (hps, keys), n_real = sharding.pad_agents((hps, keys), mesh.size)
    hps, keys = sharding.shard_agents((hps, keys), mesh)

    cfg = dict(
        run_name=run_name,
        args={k: v for k, v in vars(args).items() if k != "variant_list"},
        train_config=config.__dict__,
        provenance=provenance(),
    )
    if main:
        if args.overwrite and not args.resume and run_dir.exists():
            shutil.rmtree(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "checkpoints").mkdir(exist_ok=True)
        atomic_write_json(run_dir / "config.json", cfg)
        atomic_write_json(run_dir / "agents.json", labels)

    tr = trainer.make_train(env, config, example_env_params=next(iter(env_params.values())))
    init = jax.jit(jax.vmap(tr.init))
    chunk = jax.jit(jax.vmap(tr.run_chunk), donate_argnums=0)
    state = init(hps, keys)
    n_chunks = 0
    cap_steps = args.episodes * args.max_steps
    max_chunks = -(-cap_steps // (args.chunk_steps * args.n_envs)) + 1
    n_agents, total_eps = len(labels), len(labels) * args.episodes

    # Host reads gather every process's shards (sharding.to_host, a collective all processes make); only
    # process 0 writes.
    def host_metrics(st):
        return sharding.unpad(sharding.to_host(st.metrics), n_real)

    def save_metrics(m):
        if main:
            atomic_savez(run_dir / "metrics.npz", **{k: np.asarray(v) for k, v in m.__dict__.items()})

    def save_checkpoint(st, n_done):
        # PRNG keys are saved as their raw data (to_host) and re-wrapped on load.
        host = jax.tree.leaves(sharding.to_host(st))
        if main:
            atomic_savez(
                run_dir / "checkpoints" / "state.npz",
                n_chunks=n_done,
                **{f"a{i}": x for i, x in enumerate(host)},
            )

    def load_checkpoint(template):
        ck = np.load(run_dir / "checkpoints" / "state.npz")
        tl, td = jax.tree.flatten(template)
        if len(tl) != len(ck.files) - 1:
            raise SystemExit(f"train.py: --resume: checkpoint in {run_dir} does not match these settings")
        leaves = [
            jax.random.wrap_key_data(jnp.asarray(ck[f"a{i}"]))
            if jnp.issubdtype(t.dtype, jax.dtypes.prng_key)
            else jnp.asarray(ck[f"a{i}"], t.dtype)
            for i, t in enumerate(tl)
        ]
        return jax.tree.unflatten(td, leaves), int(ck["n_chunks"])

    if args.resume:
        state, n_chunks = load_checkpoint(state)
        state = sharding.shard_agents(state, mesh)
    bar = None
    if not args.no_progress and main:
        from tqdm import tqdm

        bar = tqdm(total=total_eps, unit="ep", desc=f"{n_agents} agents", dynamic_ncols=True)
    t0 = last_ckpt = time.time()
    cut_short = False
    while n_chunks < max_chunks:
        if args.stop_after_chunks is not None and n_chunks >= args.stop_after_chunks:
            raise SystemExit(
                f"train.py: stopped after {n_chunks} chunks (--stop-after-chunks); --resume continues"
            )
        done = sharding.to_host(trainer.is_done(state, hps, config))
        if done.all():
            break
        # At least one chunk, so there is a record; process 0's clock decides, so every process breaks together.
        if (
            args.time_limit is not None
            and n_chunks > 0
            and sharding.agree(time.time() - t0 >= args.time_limit)
        ):
            cut_short = True
            break
        state = chunk(state, hps)
        n_chunks += 1
        m = host_metrics(state)
        episodes = sharding.to_host(state.episode)  # a collective: every process, bar or not
        if bar is not None:
            recent = np.asarray(m.success)[np.asarray(m.written)]
            bar.n = int(episodes[:n_real].sum())
            bar.set_postfix(success=f"{recent[-50 * n_agents :].mean() if recent.size else 0:.2f}")
            bar.refresh()
        # Process 0's clock decides, so every process joins the checkpoint's gather.
        if sharding.agree(time.time() - last_ckpt >= args.checkpoint_seconds):
            save_checkpoint(state, n_chunks)
            last_ckpt = time.time()
        save_metrics(m)
        bad, at = sharding.to_host((state.nonfinite, state.nonfinite_at))
        bad = bad[:n_real]
        if bad.any():
            msgs = [
                f"agent {i} ({labels[i]['variant']}, {labels[i]['reward_mode']}, seed {labels[i]['seed']}): "
                f"episode {at[i, 0]}, step {at[i, 1]}"
                for i in np.nonzero(bad)[0]
            ]
            raise SystemExit(
                "train.py: non-finite loss or Q-values; metrics so far are in "
                f"{run_dir}:\n  " + "\n  ".join(msgs)
            )
    if bar is not None:
        bar.close()
    train_seconds = time.time() - t0
    save_metrics(host_metrics(state))

    # Greedy evaluation on the same test episodes for every agent (paired comparison), sharded like training
    # (padded agents included, dropped from the gathered results).
    evaluate = make_evaluate(env, tr.network, n_episodes=args.eval_episodes, max_steps=args.max_steps)
    eval_key = jax.random.key(10_000 + args.seed_start)
    mesh_key = sharding.replicate(eval_key, mesh)
    ev = jax.jit(jax.vmap(evaluate, in_axes=(0, 0, None)))(state.params, state.env_params, mesh_key)
    ev = sharding.unpad(sharding.to_host(ev), n_real)
    if args.env == "grid":
        # Figure 3: every agent's path on test map 0 (the same map for all agents of a seed).
        ev1 = make_evaluate(env, tr.network, n_episodes=1, max_steps=args.max_steps, record_path=True)
        p = jax.jit(jax.vmap(ev1, in_axes=(0, 0, None)))(state.params, state.env_params, mesh_key)
        ev["path"] = sharding.unpad(sharding.to_host(p["path"]), n_real)[:, 0]
    params, env_params0 = sharding.to_host((state.params, jax.tree.map(lambda x: x[:1], state.env_params)))
    if not main:
        # Everything left is host-side and written by process 0; wait for it so all processes end together.
        sharding.barrier("train.py: process 0 wrote the results")
        return run_dir
    if args.env == "grid":
        test_params = env.refresh_bank(
            jax.random.split(eval_key)[0], jax.tree.map(lambda x: x[0], env_params0)
        )
        _, s0 = env.reset_to(test_params, 0)
        ev["fig3_map"], ev["fig3_start"], ev["fig3_goal"] = (
            np.asarray(s0.obstacles),
            np.asarray(s0.pos),
            np.asarray(s0.goal),
        )
    atomic_savez(run_dir / "eval.npz", **ev)
    # Planning time: one jitted greedy decision at batch 1, measured for every agent's own network.
    obs0, _ = env.reset(jax.random.key(0), next(iter(env_params.values())))
    per_agent = decision_latency_ms_per_agent(tr.network, jax.tree.map(lambda x: x[:n_real], params), obs0)
    atomic_write_json(run_dir / "latency.json", {"per_agent": per_agent})
    cfg["train_seconds"] = train_seconds
    cfg["chunks"] = n_chunks
    if cut_short:
        eps = sharding.to_host(state.episode)
        cfg["cut_short"] = dict(
            time_limit_s=args.time_limit, episodes_min=int(eps.min()), episodes_max=int(eps.max())
        )
    atomic_write_json(run_dir / "config.json", cfg)
    report.make_report(run_dir, figures=not args.no_figures)
    print(f"\nwrote {run_dir}  (training {train_seconds:.0f} s)")
    print((run_dir / "table.md").read_text())
    sharding.barrier("train.py: process 0 wrote the results")
    return run_dir


if __name__ == "__main__":
    run()
