"""Committed numbers against the commands that produce them: a test fails when docs/ no longer
says what the code gives, whatever the numbers are.

docs/paper.md's measured numbers sit in generated blocks (gluepump_bringup.findings). The cheap
blocks are regenerated here; the expensive ones and docs/results.md (gluepump_bringup.results,
every scenario x controller) under the marker ``docs_expensive``, which the default run leaves
out (pytest.ini) and ``make results`` / ``make check-docs`` run.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gluepump_bringup import findings, results

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "docs" / "paper.md"
CHEAP = [name for name, (_gen, cheap) in findings.BLOCKS.items() if cheap]
EXPENSIVE = [name for name, (_gen, cheap) in findings.BLOCKS.items() if not cheap]


def test_the_page_has_every_block_and_each_names_its_command():
    text = PAPER.read_text()
    for name in findings.BLOCKS:
        assert findings.read_block(text, name) is not None, name
        assert f"<!-- gen:{name} (python -m gluepump_bringup.findings --blocks {name}" in text, name


def test_a_block_is_rewritten_in_place_and_a_stale_one_is_found(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("intro 1.5\n<!-- gen:stability (cmd) -->\nold 0.5\n<!-- /gen:stability -->\nafter 2.5\n")
    text = findings.write_block(page.read_text(), "stability", "new 0.7")
    assert text == "intro 1.5\n<!-- gen:stability (cmd) -->\nnew 0.7\n<!-- /gen:stability -->\nafter 2.5\n"
    assert findings.read_block(text, "stability") == "new 0.7"
    with pytest.raises(ValueError, match="no block"):
        findings.write_block(text, "rinf", "x")


@pytest.mark.parametrize("name", CHEAP)
def test_cheap_block_matches_what_the_code_gives(name):
    committed = findings.read_block(PAPER.read_text(), name)
    assert committed == findings.generate([name])[name], (
        f"docs/paper.md block {name} is stale: rerun python -m gluepump_bringup.findings --blocks {name} "
        "--write docs/paper.md")


@pytest.mark.docs_expensive
@pytest.mark.parametrize("name", EXPENSIVE)
def test_expensive_block_matches_what_the_code_gives(name):
    committed = findings.read_block(PAPER.read_text(), name)
    assert committed == findings.generate([name], figure=None)[name], f"docs/paper.md block {name} is stale"


@pytest.mark.docs_expensive
def test_results_md_matches_what_the_code_gives(tmp_path):
    out = tmp_path / "results.md"
    assert results.main(["--out", str(out)]) == 0
    assert out.read_text() == (ROOT / "docs" / "results.md").read_text(), (
        "docs/results.md is stale: rerun make results")


@pytest.mark.docs_expensive
def test_the_gmd_a_comparison_matches_what_the_code_gives(tmp_path):
    """docs/compare-gmd-a/compare.md (and the T* the README quotes from it) against
    ``compare --scenario gmd-a`` run again (headless, seeded: the same numbers)."""
    import json

    from gluepump_bringup import compare

    assert compare.main(["--scenario", "gmd-a", "--out", str(tmp_path)]) == 0
    committed = ROOT / "docs" / "compare-gmd-a"
    assert (tmp_path / "compare.md").read_text() == (committed / "compare.md").read_text(), (
        "docs/compare-gmd-a is stale: rerun python -m gluepump_bringup.compare --scenario gmd-a "
        "--out docs/compare-gmd-a")
    t_star = json.loads((tmp_path / "compare.json").read_text())["time_optimal_bound_s"]
    assert f"T* = {t_star:.1f} s" in (ROOT / "README.md").read_text(), "the README's gmd-a T* is stale"


def test_the_readme_quotes_the_gmd_a_comparison_as_committed():
    """The README's gmd-a paragraph against docs/compare-gmd-a/compare.json (cheap: the
    committed file, which the expensive test above checks against the code)."""
    import json

    compared = json.loads((ROOT / "docs" / "compare-gmd-a" / "compare.json").read_text())
    rows = {r["controller"]: r for r in compared["rows"]}
    closed = [r for name, r in rows.items() if name != "constant"]
    saturated = [r["saturated_fraction"] * 100 for r in closed]
    adrc, smc, ppc, pid = rows["adrc"], rows["smc"], rows["ppc_smdsc"], rows["pid"]
    readme = " ".join((ROOT / "README.md").read_text().split())
    duration = compared["duration_s"]
    quoted = [
        f"T* = {compared['time_optimal_bound_s']:.1f} s",
        f"{min(saturated):.0f}-{max(saturated):.0f} % of the samples at a limit",
        f"ADRC settles at the bound ({adrc['settling_time_s']:.1f} s, {adrc['settling_to_bound_ratio']:.3f} T*",
        f"SMC at {smc['settling_to_bound_ratio']:.1f} T*",
        f"the SMDSC laws at {ppc['settling_to_bound_ratio']:.1f} T*",
        f"{ppc['u_total_variation']:.0f} Hz of total variation in {duration:.0f} s against ADRC's "
        f"{adrc['u_total_variation']:.0f}",
        f"PID does not settle within {duration:.0f} s ({pid['overshoot_pct']:.0f} % overshoot)",
    ]
    assert pid["settling_time_s"] is None
    assert all(r["envelope_violations"] == 0 for r in closed), "the README says 0 violations"
    stale = [q for q in quoted if q not in readme]
    assert not stale, f"README's gmd-a paragraph is stale: {stale}"


@pytest.mark.docs_expensive
@pytest.mark.timeout(2700)  # 8 h of line-shift per controller and per fill, twelve runs: minutes on a loaded machine
def test_the_production_blocks_match_what_the_code_gives():
    """docs/production.md's generated blocks (the line-shift segments, the shift per controller,
    where the ratio error comes from, the two layers and the fill block) against
    ``gluepump_bringup.production`` run again (8 h headless per run, seeded: the same numbers)."""
    from gluepump_bringup import production

    assert production.main(["--check", str(ROOT / "docs" / "production.md")]) == 0, (
        "docs/production.md is stale: rerun python -m gluepump_bringup.production --write docs/production.md "
        "(or with --runs docs/compare-line-shift/runs after make results' compare)")
