"""Tables and figure of the 20x20 one-setting-at-a-time map (scripts/gpu/frontier_one_at_a_time.sh's folders).

    python scripts/learnability/one_at_a_time.py results/grid-learnability/grid20-one-at-a-time [--check]

Reads each run folder's `budget_evals.json` (greedy success of every agent at every env-step budget it
reached, the same held-out episodes for all) and writes, next to the folders:
- `one_at_a_time.md`: per scheme, each arm's greedy success at every budget (mean, std, IQM with its 95%
  bootstrap CI) and each single change against the arm it starts from, at the largest budget both reached:
  difference of means with a 95% bootstrap CI, Welch's p and Holm's adjusted p over the family of that
  scheme's single changes (and, separately, over the changes made on top of grid20);
- `budget.png`: greedy success against the budget, one line per arm, a band from the lowest to the highest seed;
- and, from the program that asks why 3-step returns fail, how its agents' greedy test episodes end (success,
  collision, the time limit) for each n-step x turn penalty x collision penalty.
`--check` writes nothing and fails when the committed `one_at_a_time.md` differs from a fresh one.
"""

import argparse
import collections
import sys
from pathlib import Path

import numpy as np

from sspdqn_jax.analysis import runs, stats
from sspdqn_jax.analysis.style import SHORT_NAMES, atomic_savefig
from sspdqn_jax.run.io import atomic_write_text

# (arm, folder, settings): the agents of the folder whose sweep values equal `settings` (empty: all of them).
# The base is Table 2 with 8 envs per agent.
ARMS = (
    ("Table 2 (1 env per agent)", "g20-table2", {}),
    ("base: Table 2, 8 envs per agent", "g20-base-lr-loss", dict(lr=1e-3, loss="squared")),
    ("base + 100k buffer", "g20-base-buffer100k", {}),
    ("base + target sync 500", "g20-base-sync500", {}),
    ("base + epsilon decay 0.9995", "g20-base-eps0.9995", {}),
    ("base + lr 3e-4", "g20-base-lr-loss", dict(lr=3e-4, loss="squared")),
    ("base + Huber loss", "g20-base-lr-loss", dict(lr=1e-3, loss="huber")),
    ("base + lr 3e-4 + Huber", "g20-base-lr-loss", dict(lr=3e-4, loss="huber")),
    ("base + 3-step returns", "g20-base-nstep3", {}),
    (
        "grid20 (base + 100k buffer, sync 500, epsilon 0.9995)",
        "g20-grid20-lr-loss",
        dict(lr=1e-3, loss="squared"),
    ),
    ("grid20 + lr 3e-4", "g20-grid20-lr-loss", dict(lr=3e-4, loss="squared")),
    ("grid20 + Huber loss", "g20-grid20-lr-loss", dict(lr=1e-3, loss="huber")),
    ("grid20 + lr 3e-4 + Huber", "g20-grid20-lr-loss", dict(lr=3e-4, loss="huber")),
    # The same base and 3-step change as one program on the CPU (another device: compared only with each other).
    ("CPU: base, 1-step returns", "g20-base-nstep-cpu", dict(n_step=1)),
    ("CPU: base + 3-step returns", "g20-base-nstep-cpu", dict(n_step=3)),
    # grid20 at 1- and 3-step returns as one program (its 1-step arm repeats grid20 at 5 seeds)
    ("grid20, 1-step returns (n-step program)", "g20-grid20-nstep", dict(n_step=1)),
    ("grid20 + 3-step returns", "g20-grid20-nstep", dict(n_step=3)),
    # which of grid20's settings lets 3-step agents recover: one at a time on top of the base's 3-step arm
    ("base + 3-step + 100k buffer", "g20-base-nstep3-buffer100k", {}),
    ("base + 3-step + target sync 500", "g20-base-nstep3-sync500", {}),
    ("base + 3-step + epsilon decay 0.9995", "g20-base-nstep3-eps0.9995", {}),
)
TABLE2, BASE, NSTEP3, GRID20, CPU_BASE, GRID20_NSTEP = (ARMS[i][0] for i in (0, 1, 8, 9, 13, 15))
# Each single change and the arm it is made on; one Holm family per scheme and start arm.
CHANGES = (
    ("8 envs per agent", TABLE2, BASE),
    *((name.removeprefix("base + "), BASE, name) for name, *_ in ARMS[2:9]),
    *((name.removeprefix("grid20 + "), GRID20, name) for name, *_ in ARMS[10:13]),
    ("3-step returns", CPU_BASE, ARMS[14][0]),
    ("3-step returns", GRID20_NSTEP, ARMS[16][0]),
    *((name.removeprefix("base + 3-step + "), NSTEP3, name) for name, *_ in ARMS[17:20]),
)
START_LABELS = {
    TABLE2: "Table 2",
    BASE: "base",
    GRID20: "grid20",
    CPU_BASE: "base (CPU)",
    GRID20_NSTEP: "grid20 (n-step program)",
    NSTEP3: "base + 3-step",
}


def _matches(row: dict, settings: dict) -> bool:
    return all(np.isclose(row[k], v) if isinstance(v, float) else row[k] == v for k, v in settings.items())


def load(root: Path) -> dict:
    """{(arm, variant): {budget: [success per agent, %]}}, the arms of ARMS found under root."""
    out = collections.defaultdict(lambda: collections.defaultdict(list))
    for arm, folder, settings in ARMS:
        if not (root / folder / "budget_evals.json").is_file():
            continue
        for r in runs.load_budget_evals(root / folder):
            if not _matches(r, settings):
                continue
            out[(arm, r["variant"])][int(r["budget"])].append(100.0 * r["success_rate"])
    return out


def load_test_epsilons(root: Path) -> dict:
    """{(arm, variant): (test epsilons, success per epsilon: greedy first, %)} of the final test (eval.npz)."""
    out = {}
    for arm, folder, settings in ARMS:
        run = root / folder
        if not (run / "eval.npz").is_file():
            continue
        ev = runs.read_npz(run / "eval.npz")
        agents = runs.read_json(run / "agents.json")
        for variant in sorted({a["variant"] for a in agents}):
            idx = [i for i, a in enumerate(agents) if a["variant"] == variant and _matches(a, settings)]
            if not idx:
                continue
            rates = [100.0 * ev["success"][idx].mean()]
            rates += [
                100.0 * ev["success_at_epsilon"][idx, j].mean() for j in range(len(ev["test_epsilons"]))
            ]
            out[(arm, variant)] = ([0.0, *map(float, ev["test_epsilons"])], rates)
    return out


def epsilon_table(root: Path) -> list[str]:
    rows = load_test_epsilons(root)
    if not rows:
        return []
    eps = next(iter(rows.values()))[0]
    lines = ["### Final test at each test epsilon (mean success over seeds, %; the same held-out maps)", ""]
    lines.append("| Arm | Scheme | " + " | ".join(f"epsilon {e:g}" for e in eps) + " |")
    lines.append("|---|---|" + "---:|" * len(eps))
    for (arm, variant), (_, rates) in rows.items():
        lines.append(
            f"| {arm} | {SHORT_NAMES.get(variant, variant)} | " + " | ".join(f"{r:.1f}" for r in rates) + " |"
        )
    return [*lines, ""]


# The program that asks why 3-step returns fail (scripts/gpu/frontier_one_at_a_time.sh): the base at n-step x
# turn penalty x collision penalty; its agents are compared only with each other.
REWARD_PROGRAM = "g20-base-nstep-reward"
REWARD_AXES = ("n_step", "lambda2", "r_collision")


def outcome_table(root: Path) -> list[str]:
    """How each agent of REWARD_PROGRAM ends its greedy test episodes at the largest budget: success,
    collision, or the time limit (the rest), mean ± std over seeds, per scheme and setting."""
    if not (root / REWARD_PROGRAM / "budget_evals.json").is_file():
        return []
    rows = runs.load_budget_evals(root / REWARD_PROGRAM)
    budget = max(r["budget"] for r in rows)
    groups = collections.defaultdict(list)
    for r in rows:
        if r["budget"] == budget:
            groups[(r["variant"], *(r[k] for k in REWARD_AXES))].append(r)
    lines = [
        f"### Why 3-step returns fail: how greedy test episodes end at {_fmt_budget(budget)} (`{REWARD_PROGRAM}/`, "
        "one program; %, mean ± std over seeds)",
        "",
        "| Scheme | n-step | turn penalty (lambda2) | collision reward | Seeds | success | collision | time limit |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    order = lambda k: (("dqn", "ss_per").index(k[0]) if k[0] in ("dqn", "ss_per") else 9, k[1], -k[2], -k[3])
    for key in sorted(groups, key=order):
        agents = groups[key]
        success = 100.0 * np.array([r["success_rate"] for r in agents])
        collision = 100.0 * np.array([r["collision_rate"] for r in agents])
        cells = [
            f"{x.mean():.1f} ± {x.std(ddof=1):.1f}" for x in (success, collision, 100.0 - success - collision)
        ]
        variant, n, lam, r_col = key
        lines.append(
            f"| {SHORT_NAMES.get(variant, variant)} | {n} | {lam:g} | {r_col:g} | {len(agents)} | "
            + " | ".join(cells)
            + " |"
        )
    return [*lines, ""]


def _fmt_budget(b: int) -> str:
    return f"{b // 1000}k"


def tables(data: dict) -> str:
    variants = sorted(
        {v for _, v in data}, key=lambda v: ("dqn", "ss_per").index(v) if v in SHORT_NAMES else 9
    )
    budgets = sorted({b for per in data.values() for b in per})
    lines = []
    for variant in variants:
        name = SHORT_NAMES.get(variant, variant)
        lines += [f"### {name}: greedy success (%) by env-step budget", ""]
        lines.append("| Arm | Seeds | " + " | ".join(_fmt_budget(b) for b in budgets) + " |")
        lines.append("|---|---:|" + "---:|" * len(budgets))
        for arm, *_ in ARMS:
            per = data.get((arm, variant))
            if not per:
                continue
            cells = []
            for b in budgets:
                x = np.asarray(per.get(b, []))
                if not len(x):
                    cells.append("not reached")
                    continue
                lo, hi = stats.iqm_ci([x])
                cells.append(
                    f"{x.mean():.1f} ± {x.std(ddof=1):.1f} (IQM {stats.iqm(x):.1f} [{lo:.1f}, {hi:.1f}])"
                )
            n = max(len(v) for v in per.values())
            lines.append(f"| {arm} | {n} | " + " | ".join(cells) + " |")
        lines += ["", f"### {name}: one change at a time (at the largest budget both arms reached)", ""]
        lines.append(
            "| Change | From | Budget | From (%) | With it (%) | Difference [95% CI] | Welch p | Holm p |"
        )
        lines.append("|---|---|---:|---:|---:|---|---:|---:|")
        rows = []
        for change, start, arm in CHANGES:
            a, b = data.get((arm, variant)), data.get((start, variant))
            if not a or not b:
                continue
            budget = max(set(a) & set(b))
            x, y = np.asarray(a[budget]), np.asarray(b[budget])
            diff, lo, hi = stats.mean_difference_ci(x, y)
            rows.append([change, start, budget, y.mean(), x.mean(), diff, lo, hi, stats.welch_t(x, y)[1]])
        # a family per start arm (Table 2 -> base counts with the base's)
        for start in (BASE, GRID20, CPU_BASE, GRID20_NSTEP, NSTEP3):
            family = [r for r in rows if (r[1] == start) or (start == BASE and r[1] == TABLE2)]
            for r, p_holm in zip(family, stats.holm([r[8] for r in family]), strict=True):
                r.append(p_holm)
        for change, start, budget, y, x, diff, lo, hi, p, p_holm in rows:
            lines.append(
                f"| {change} | {START_LABELS[start]} | {_fmt_budget(budget)} | {y:.1f} | {x:.1f} | "
                f"{diff:+.1f} [{lo:+.1f}, {hi:+.1f}] | {p:.2g} | {p_holm:.2g} |"
            )
        lines.append("")
    return "\n".join(lines)


def figure(data: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = [v for v in ("dqn", "ss_per") if any(k[1] == v for k in data)]
    colors = plt.get_cmap("tab20")  # every arm its own colour
    fig, axes = plt.subplots(1, len(variants), figsize=(6.2 * len(variants), 4.4), sharey=True, squeeze=False)
    for ax, variant in zip(axes[0], variants, strict=True):
        for i, (arm, *_) in enumerate(ARMS):
            per = data.get((arm, variant))
            if not per:
                continue
            b = sorted(per)
            x = np.asarray(b) / 1e3
            mean = [np.mean(per[k]) for k in b]
            # the base family, the grid20 family, the CPU program, grid20's n-step program, 3-step + one setting
            dash = "-" if i < 9 else "--" if i < 13 else ":" if i < 15 else "-." if i < 17 else (0, (1, 3))
            style = dict(color=colors(i), linestyle=dash, marker="o", markersize=3)
            ax.plot(x, mean, label=arm, **style)
            ax.fill_between(
                x, [min(per[k]) for k in b], [max(per[k]) for k in b], color=style["color"], alpha=0.08
            )
        ax.set_title(f"{SHORT_NAMES.get(variant, variant)}, 20x20 at density 0.2")
        ax.set_xlabel("env steps per agent (thousands)")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("greedy success on held-out maps (%)")
    axes[0][-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    atomic_savefig(fig, path)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("root", type=Path)
    p.add_argument("--check", action="store_true", help="fail if one_at_a_time.md differs from a fresh one")
    a = p.parse_args(argv)
    try:
        data = load(a.root)
        if not data:
            p.exit(2, f"{p.prog}: error: {a.root}: no run folder of the map (budget_evals.json) found\n")
        text = tables(data) + "\n".join(epsilon_table(a.root) + outcome_table(a.root))
    except (runs.ReportError, KeyError) as e:  # a missing or damaged folder: one line naming it
        p.exit(2, f"{p.prog}: error: {a.root}: {e}\n")
    target = a.root / "one_at_a_time.md"
    if a.check:
        if not target.is_file() or target.read_text() != text:
            print(f"{target} differs from a fresh run of {Path(__file__).name}", file=sys.stderr)
            return 1
        return 0
    atomic_write_text(target, text)
    figure(data, a.root / "budget.png")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
