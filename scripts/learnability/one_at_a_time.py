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
from typing import NamedTuple

import numpy as np

from sspdqn_jax.analysis import runs, stats
from sspdqn_jax.analysis.style import SHORT_NAMES, atomic_savefig
from sspdqn_jax.run.io import atomic_write_text


class Arm(NamedTuple):
    """One arm of the map: the agents of `folder` whose sweep values equal `settings` (empty: all of them)."""

    name: str
    folder: str
    settings: dict
    group: str  # the program family it belongs to (its line style in the figure)
    start: str | None = None  # the arm it changes one setting of (None: a starting point)
    change: str | None = None  # that change, as the tables name it
    short: str | None = None  # how the tables name it as a start arm


# The base is Table 2 with 8 envs per agent; each arm with a `start` is one change made on it.
ARMS = (
    Arm("Table 2 (1 env per agent)", "g20-table2", {}, "base", short="Table 2"),
    Arm("base: Table 2, 8 envs per agent", "g20-base-lr-loss", dict(lr=1e-3, loss="squared"), "base",
        start="Table 2 (1 env per agent)", change="8 envs per agent", short="base"),
    *(Arm(f"base + {change}", folder, settings, "base", start="base: Table 2, 8 envs per agent", change=change)
      for change, folder, settings in (
          ("100k buffer", "g20-base-buffer100k", {}),
          ("target sync 500", "g20-base-sync500", {}),
          ("epsilon decay 0.9995", "g20-base-eps0.9995", {}),
          ("lr 3e-4", "g20-base-lr-loss", dict(lr=3e-4, loss="squared")),
          ("Huber loss", "g20-base-lr-loss", dict(lr=1e-3, loss="huber")),
          ("lr 3e-4 + Huber", "g20-base-lr-loss", dict(lr=3e-4, loss="huber")),
      )),
    Arm("base + 3-step returns", "g20-base-nstep3", {}, "base", start="base: Table 2, 8 envs per agent",
        change="3-step returns", short="base + 3-step"),
    Arm("grid20 (base + 100k buffer, sync 500, epsilon 0.9995)", "g20-grid20-lr-loss",
        dict(lr=1e-3, loss="squared"), "grid20", short="grid20"),
    *(Arm(f"grid20 + {change}", "g20-grid20-lr-loss", settings, "grid20",
          start="grid20 (base + 100k buffer, sync 500, epsilon 0.9995)", change=change)
      for change, settings in (
          ("lr 3e-4", dict(lr=3e-4, loss="squared")),
          ("Huber loss", dict(lr=1e-3, loss="huber")),
          ("lr 3e-4 + Huber", dict(lr=3e-4, loss="huber")),
      )),
    # The same base and 3-step change as one program on the CPU (another device: compared only with each other).
    Arm("CPU: base, 1-step returns", "g20-base-nstep-cpu", dict(n_step=1), "cpu", short="base (CPU)"),
    Arm("CPU: base + 3-step returns", "g20-base-nstep-cpu", dict(n_step=3), "cpu",
        start="CPU: base, 1-step returns", change="3-step returns"),
    # grid20 at 1- and 3-step returns as one program (its 1-step arm repeats grid20 at 5 seeds)
    Arm("grid20, 1-step returns (n-step program)", "g20-grid20-nstep", dict(n_step=1), "grid20 n-step",
        short="grid20 (n-step program)"),
    Arm("grid20 + 3-step returns", "g20-grid20-nstep", dict(n_step=3), "grid20 n-step",
        start="grid20, 1-step returns (n-step program)", change="3-step returns"),
    # which of grid20's settings lets 3-step agents recover: one at a time on top of the base's 3-step arm
    *(Arm(f"base + 3-step + {change}", folder, {}, "3-step + one", start="base + 3-step returns", change=change)
      for change, folder in (
          ("100k buffer", "g20-base-nstep3-buffer100k"),
          ("target sync 500", "g20-base-nstep3-sync500"),
          ("epsilon decay 0.9995", "g20-base-nstep3-eps0.9995"),
      )),
)  # fmt: skip
LINESTYLES = {"base": "-", "grid20": "--", "cpu": ":", "grid20 n-step": "-.", "3-step + one": (0, (1, 3))}
SHORT = {a.name: a.short for a in ARMS if a.short}


def family(arm: Arm) -> str:
    """The start arm that names the Holm family of `arm`'s change (Table 2 -> base counts with the base's)."""
    return ARMS[1].name if arm.start == ARMS[0].name else arm.start


def _matches(row: dict, settings: dict) -> bool:
    return all(np.isclose(row[k], v) if isinstance(v, float) else row[k] == v for k, v in settings.items())


def load(root: Path) -> dict:
    """{(arm, variant): {budget: [success per agent, %]}}, the arms of ARMS found under root."""
    out = collections.defaultdict(lambda: collections.defaultdict(list))
    for arm, folder, settings, *_ in ARMS:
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
    for arm, folder, settings, *_ in ARMS:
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
        rows = []  # [change, start, budget, start mean, arm mean, diff, lo, hi, p, family]
        for arm in ARMS:
            a, b = data.get((arm.name, variant)), data.get((arm.start, variant))
            if arm.start is None or not a or not b:
                continue
            budget = max(set(a) & set(b))
            x, y = np.asarray(a[budget]), np.asarray(b[budget])
            diff, lo, hi = stats.mean_difference_ci(x, y)
            p = stats.welch_t(x, y)[1]
            rows.append([arm.change, arm.start, budget, y.mean(), x.mean(), diff, lo, hi, p, family(arm)])
        p_holm = {}  # one Holm family per scheme and start arm
        for fam in dict.fromkeys(r[9] for r in rows):
            members = [i for i, r in enumerate(rows) if r[9] == fam]
            p_holm |= dict(zip(members, stats.holm([rows[i][8] for i in members]), strict=True))
        for i, (change, start, budget, y, x, diff, lo, hi, p, _) in enumerate(rows):
            lines.append(
                f"| {change} | {SHORT[start]} | {_fmt_budget(budget)} | {y:.1f} | {x:.1f} | "
                f"{diff:+.1f} [{lo:+.1f}, {hi:+.1f}] | {p:.2g} | {p_holm[i]:.2g} |"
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
        for i, arm in enumerate(ARMS):
            per = data.get((arm.name, variant))
            if not per:
                continue
            b = sorted(per)
            x = np.asarray(b) / 1e3
            mean = [np.mean(per[k]) for k in b]
            style = dict(color=colors(i), linestyle=LINESTYLES[arm.group], marker="o", markersize=3)
            ax.plot(x, mean, label=arm.name, **style)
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
