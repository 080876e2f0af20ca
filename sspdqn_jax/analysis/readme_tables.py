"""Tables of a Markdown file generated from claims output: `python -m sspdqn_jax.claims --markdown FILE`.

A generated section sits between two markers; the opening one names the kind of table and its columns, each a
budget label and a claims folder (relative to the file's folder) holding the `claims.json` that
`python -m sspdqn_jax.claims ... --out FOLDER` wrote:

    <!-- claims:grid20 begin verdicts 500k=grid20-factorial-500k-claims 1M=grid20-factorial-1M-claims -->
    ...generated, replaced on every rewrite...
    <!-- claims:grid20 end -->

Kinds: `verdicts`, a verdict-by-budget table (one row per claim and full method, a column per comparison and
budget, each cell the verdict and the pair that decides it), and `success`, each scheme's greedy success (IQM
and 95% bootstrap CI over seeds, %) per reward mode and budget, and `return`, the same of the greedy return
for an env without a success of its own (CartPole, MinAtar); and `budget_success` / `budget_return`, each scheme's greedy
success or return at every env-step budget of a run folder (its `budget_evals.json`, not a claims output). The prose around a section interprets it; the
numbers in it come only from here, and a test checks that the file equals a fresh rewrite.
"""

import json
import re
from pathlib import Path

from sspdqn_jax.analysis import runs

MARKER = re.compile(
    r"<!-- claims:(?P<name>[\w.-]+) begin (?P<kind>\w+)(?P<columns>(?: [\w.]+=[\w./-]+)+) -->\n"
    r"(?P<body>.*?)"
    r"<!-- claims:(?P=name) end -->",
    re.DOTALL,
)
COMPARISONS = ("shaped", "sparse", "paper assignment")
SCHEMES = ("dqn", "per", "ss", "ss_per", runs.GLOBAL_IS)
SCHEME_NAMES = {
    "dqn": "DQN",
    "per": "PER-DQN",
    "ss": "SS-DQN",
    "ss_per": "SS-PER-DQN, eq. (5)",
    runs.GLOBAL_IS: "SS-PER-DQN, global IS",
}


def _num(x: float) -> str:
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}"


def _signed(x: float) -> str:
    return ("+" if x >= 0 else "-") + _num(abs(x))


def deciding_pair(record: dict) -> dict | None:
    """The pair a verdict rests on: the reversed pair of smallest adjusted p (does not hold), the weakest pair
    (holds), the unseparated pair of largest adjusted p (cannot tell; None where every pair is unread)."""
    pairs = record["pairs"]
    if record["verdict"] == "does not hold":
        pairs = [p for p in pairs if p["outcome"] == "reversed"]
        return min(pairs, key=lambda p: p["p_holm"])
    if record["verdict"] == "holds":
        return max(pairs, key=lambda p: p["p_holm"])
    ns = [p for p in pairs if p["outcome"] == "n.s."]
    return max(ns, key=lambda p: p["p_holm"] if p["p_holm"] == p["p_holm"] else 2.0) if ns else None


def verdict_cell(record: dict | None) -> str:
    """The verdict, then the deciding pair's effect [CI] (success in points) and adjusted p, or, where no pair
    can be read, why."""
    if record is None:
        return "n/a"
    head = f"**{record['verdict']}**" if record["verdict"] != "cannot tell" else "cannot tell"
    pair = deciding_pair(record)
    if pair is None:
        first = next(p for p in record["pairs"] if p.get("reason"))
        return f"{head} ({first['better']} vs {first['worse']}: {first['reason']})"
    scale = 100.0 if record["metric"] == "success_rate" else 1.0
    sym = ">" if record["higher_is_better"] else "<"
    effect = ""
    if pair["effect"] is not None:
        effect = _signed(pair["effect"] * scale)
        if pair["effect_ci"]:
            lo, hi = (x * scale for x in pair["effect_ci"])
            effect += f" [{_signed(lo)}, {_signed(hi)}]"
        effect += ", "
    unread = sum(1 for p in record["pairs"] if p.get("reason"))
    tail = f"; {unread} pair{'s' * (unread > 1)} unread" if unread else ""
    return f"{head} ({pair['better']}{sym}{pair['worse']} {effect}adj. p {pair['p_holm']:.2g}{tail})"


def load_claims(folder: Path) -> list[dict]:
    path = Path(folder) / "claims.json"
    try:
        return json.loads(path.read_text())["claims"]
    except (OSError, ValueError, KeyError) as e:
        raise SystemExit(f"{path}: not a claims output ({type(e).__name__}: {e})") from None


def verdicts_table(columns: list[tuple[str, list[dict]]]) -> list[str]:
    """One row per (claim, full method), one column per (comparison, budget label)."""
    index = {}
    rows = []
    for label, records in columns:
        for r in records:
            row = (r["claim"], r["full_method"])
            if row not in rows:
                rows.append(row)
            index[(row, r["comparison"], label)] = r
    comparisons = [c for c in COMPARISONS if any(k[1] == c for k in index)]
    heads = [f"{c} {label}" for c in comparisons for label, _ in columns]
    lines = ["| Claim | " + " | ".join(heads) + " |", "|---|" + "---|" * len(heads)]
    for claim, full in rows:
        name = claim + ("" if full == "ss_per" else " (global IS)")
        cells = [
            verdict_cell(index.get(((claim, full), c, label))) for c in comparisons for label, _ in columns
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def scheme_table(columns: list[tuple[str, list[dict]]], metric: str = "success_rate") -> list[str]:
    """Each scheme's greedy success (%) or greedy return, IQM [95% bootstrap CI] over seeds, per reward mode
    and budget, from the records of `metric` (the values the success or return claims test)."""
    scale = 100.0 if metric == "success_rate" else 1.0
    cells = {}
    for label, records in columns:
        for r in records:
            if r["metric"] != metric or r["comparison"] not in ("shaped", "sparse"):
                continue
            for scheme, s in r["schemes"].items():
                if s["iqm"] is not None:
                    ci = f" [{_num(scale * s['ci'][0])}, {_num(scale * s['ci'][1])}]" if s["ci"] else ""
                    cells[(scheme, r["comparison"], label)] = f"{_num(scale * s['iqm'])}{ci}"
    modes = [m for m in ("shaped", "sparse") if any(k[1] == m for k in cells)]
    heads = [f"{m} {label}" for m in modes for label, _ in columns]
    lines = ["| Scheme | " + " | ".join(heads) + " |", "|---|" + "---|" * len(heads)]
    for scheme in SCHEMES:
        if any(k[0] == scheme for k in cells):
            row = [cells.get((scheme, m, label), "n/a") for m in modes for label, _ in columns]
            lines.append(f"| {SCHEME_NAMES[scheme]} | " + " | ".join(row) + " |")
    return lines


def success_table(columns: list[tuple[str, list[dict]]]) -> list[str]:
    """Greedy success (%), IQM [95% CI] per scheme, reward mode and budget."""
    return scheme_table(columns, "success_rate")


def return_table(columns: list[tuple[str, list[dict]]]) -> list[str]:
    """Greedy return, IQM [95% CI] per scheme, reward mode and column, for an env without a success of its own."""
    return scheme_table(columns, "eval_return")


def load_budget_evals(folder: Path) -> list[dict]:
    from sspdqn_jax.analysis import runs

    try:
        return runs.load_budget_evals(folder)
    except runs.ReportError as e:
        raise SystemExit(str(e)) from None


def budgets_table(columns: list[tuple[str, list[dict]]], metric: str = "success_rate") -> list[str]:
    """Each scheme's greedy score at every env-step budget of a run folder (its `budget_evals.json`: every
    agent at the same budgets, on the same held-out episodes), IQM [95% bootstrap CI] over seeds: success (%)
    or the return. PER-DQN at global IS weights is PER-DQN (one flat pool), so it is listed once."""
    from sspdqn_jax.analysis import stats

    scale = 100.0 if metric == "success_rate" else 1.0
    cells, heads = {}, []
    for label, rows in columns:
        groups = {}
        for r in rows:
            scheme = runs.scheme_of(r)
            if scheme is None:
                continue
            groups.setdefault((scheme, int(r["budget"])), []).append(scale * r[metric])
        budgets = sorted({b for _, b in groups})
        heads += [(label, b) for b in budgets]
        for (scheme, b), vals in groups.items():
            lo, hi = stats.iqm_ci([vals])
            ci = f" [{_num(lo)}, {_num(hi)}]" if lo == lo else ""
            cells[(scheme, label, b)] = f"{_num(stats.iqm(vals))}{ci}"
    names = [f"{label} {b // 1000}k" if len(columns) > 1 else f"{b // 1000}k" for label, b in heads]
    lines = ["| Scheme | " + " | ".join(names) + " |", "|---|" + "---|" * len(heads)]
    for scheme in SCHEMES:
        if any(k[0] == scheme for k in cells):
            lines.append(
                f"| {SCHEME_NAMES[scheme]} | "
                + " | ".join(cells.get((scheme, *h), "n/a") for h in heads)
                + " |"
            )
    return lines


KINDS = {
    "verdicts": verdicts_table,
    "success": success_table,
    "return": return_table,
    "budget_success": lambda columns: budgets_table(columns, "success_rate"),
    "budget_return": lambda columns: budgets_table(columns, "eval_return"),
}


def section(kind: str, columns: str, root: Path) -> str:
    if kind not in KINDS:
        raise SystemExit(f"marker kind {kind!r}: must be one of {', '.join(KINDS)}")
    cols = [c.split("=", 1) for c in columns.split()]
    load = load_budget_evals if kind.startswith("budget_") else load_claims
    return "\n".join(KINDS[kind]([(label, load(root / folder)) for label, folder in cols])) + "\n"


def rewrite(text: str, root: Path) -> str:
    """`text` with every marked section regenerated from the claims folders its marker names."""

    def one(m: re.Match) -> str:
        body = section(m["kind"], m["columns"], root)
        opening = m.group(0).split("\n", 1)[0]
        return f"{opening}\n{body}<!-- claims:{m['name']} end -->"

    return MARKER.sub(one, text)


def rewrite_file(path: Path) -> int:
    """Rewrite the marked sections of `path` in place; the number of sections."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise SystemExit(f"{path}: cannot read ({e.strerror})") from None
    n = len(MARKER.findall(text))
    if not n:
        raise SystemExit(f"{path}: no '<!-- claims:NAME begin KIND LABEL=FOLDER ... -->' section to rewrite")
    new = rewrite(text, path.parent)
    if new != text:
        path.write_text(new)
    return n
