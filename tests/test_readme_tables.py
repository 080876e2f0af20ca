"""sspdqn_jax.analysis.readme_tables: generated sections of results/README.md, and the rewrite itself."""

import json
from pathlib import Path

import pytest

from sspdqn_jax.analysis import claims
from sspdqn_jax.analysis import readme_tables as rt

RESULTS = Path(__file__).resolve().parents[1] / "results"


def test_the_results_readme_s_generated_sections_equal_a_fresh_rewrite():
    text = (RESULTS / "README.md").read_text()
    names = [m["name"] for m in rt.MARKER.finditer(text)]
    assert names == ["grid20", "grid20-success", "lidar8", "lidar8-success"]
    assert rt.rewrite(text, RESULTS) == text, "run: python -m sspdqn_jax.claims --markdown results/README.md"


@pytest.mark.parametrize("doc", ["minatar-ablation/README.md", "cartpole-ablation/README.md"])
def test_the_gymnax_ablations_generated_sections_equal_a_fresh_rewrite(doc):
    path = RESULTS / doc
    text = path.read_text()
    kinds = {m["kind"] for m in rt.MARKER.finditer(text)}
    assert "budget_return" in kinds and "verdicts" in kinds
    assert rt.rewrite(text, path.parent) == text, f"run: python -m sspdqn_jax.claims --markdown results/{doc}"


def test_a_budget_table_lists_per_at_global_is_once_and_reads_the_named_metric():
    rows = [dict(variant=v, is_weights=w, seed=s, budget=b, eval_return=float(10 * s + b // 1000), success_rate=0.0)
            for v, w in (("dqn", "tier"), ("per", "tier"), ("per", "global"), ("ss_per", "global"))
            for s in range(3) for b in (1000, 2000)]  # fmt: skip
    lines = rt.budgets_table([("Game", rows)], "eval_return")
    assert lines[0] == "| Scheme | 1k | 2k |"
    assert [line.split(" |")[0] for line in lines[2:]] == ["| DQN", "| PER-DQN", "| SS-PER-DQN, global IS"]
    assert lines[2].startswith("| DQN | 11 [")  # IQM of 1, 11, 21
    assert rt.budgets_table([("Game", rows)], "success_rate")[2].startswith("| DQN | 0 ")


def test_the_one_at_a_time_tables_equal_a_fresh_run_of_their_script():
    import subprocess
    import sys

    script = RESULTS.parent / "scripts" / "learnability" / "one_at_a_time.py"
    out = subprocess.run([sys.executable, str(script), str(RESULTS / "grid-learnability" / "grid20-one-at-a-time"), "--check"],
                         capture_output=True, text=True)  # fmt: skip
    assert out.returncode == 0, out.stderr


def _record(verdict, pairs, comparison="shaped", metric="success_rate"):
    return dict(claim="success ordering", metric=metric, higher_is_better=True, comparison=comparison,
                full_method="ss_per", verdict=verdict, pairs=pairs,
                schemes={"ss_per": dict(iqm=0.9, ci=[0.85, 0.95]), "dqn": dict(iqm=0.5, ci=None)})  # fmt: skip


def _pair(outcome, p_holm, effect=0.1, reason=None):
    return dict(better="ss_per", worse="dqn", outcome=outcome, p=p_holm / 2, p_holm=p_holm, effect=effect,
                effect_ci=[effect - 0.05, effect + 0.05], reason=reason)  # fmt: skip


def test_a_rewrite_replaces_only_the_marked_body(tmp_path):
    folder = tmp_path / "a-claims"
    folder.mkdir()
    recs = [_record("holds", [_pair("as claimed", 0.01), _pair("as claimed", 0.002)]),
            _record("cannot tell", [_pair("cannot tell", 1.0, reason="neither side learns")], "sparse")]  # fmt: skip
    (folder / "claims.json").write_text(json.dumps(dict(claims=recs)))
    doc = tmp_path / "README.md"
    doc.write_text(
        "prose before\n<!-- claims:x begin verdicts 1M=a-claims -->\nstale\n<!-- claims:x end -->\n"
        "<!-- claims:y begin success 1M=a-claims -->\n<!-- claims:y end -->\nprose after\n"
    )
    assert claims.main(["--markdown", str(doc)]) is None
    text = doc.read_text()
    assert text.startswith("prose before\n<!-- claims:x begin") and text.endswith("prose after\n")
    assert "stale" not in text
    # holds: the weakest pair (largest adjusted p), in points
    assert "| success ordering | **holds** (ss_per>dqn +10 [+5, +15], adj. p 0.01) |" in text
    assert "cannot tell (ss_per vs dqn: neither side learns) |" in text
    assert "| SS-PER-DQN, eq. (5) | 90 [85, 95] | 90 [85, 95] |" in text and "| DQN | 50 | 50 |" in text
    assert rt.rewrite(text, tmp_path) == text, "a rewrite of a rewrite changes nothing"


def test_bad_markers_and_missing_claims_are_one_line(tmp_path):
    doc = tmp_path / "README.md"
    doc.write_text("no markers\n")
    with pytest.raises(SystemExit, match="no '<!-- claims:NAME begin"):
        rt.rewrite_file(doc)
    doc.write_text("<!-- claims:x begin verdicts 1M=nowhere -->\n<!-- claims:x end -->\n")
    with pytest.raises(SystemExit, match="nowhere/claims.json: not a claims output"):
        rt.rewrite_file(doc)
    doc.write_text("<!-- claims:x begin pies 1M=nowhere -->\n<!-- claims:x end -->\n")
    with pytest.raises(SystemExit, match="marker kind 'pies': must be one of verdicts, success"):
        rt.rewrite_file(doc)
