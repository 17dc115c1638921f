"""RESULTS.md, CHANGELOG.md and docs/results/ say what the committed evaluations hold: the headline
table's figures are those of docs/results/density_10/results.json, docs/results/table_ii.md is
scripts/results_tables.py's output on the committed evaluations, every page's links resolve, and the
changelog lists each bundle version once, the shipped one first."""

from __future__ import annotations

import io
import json
import re
import sys
from contextlib import redirect_stdout
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "RESULTS.md"
DENSITIES = [ROOT / "docs" / "results" / f"density_{d}" for d in ("03", "06", "10")]
PAGES = [RESULTS, ROOT / "CHANGELOG.md", ROOT / "RELIABILITY.md", *sorted((ROOT / "docs" / "results").glob("*.md"))]
HEADLINE = ["method", "acc", "re", "runs/node", "rot./node", "views/node", "turn deg/node", "mct ms"]


def _tables(text: str) -> list[list[list[str]]]:
    """Each markdown table of ``text`` as rows of cells (the separator row left out)."""
    tables, rows = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if not all(re.fullmatch(r"-+", c) for c in cells):
                rows.append(cells)
        elif rows:
            tables, rows = tables + [rows], []
    return tables


def _number(cell: str) -> float:
    return float(cell.strip("*").split(" ± ")[0])


def test_results_is_short_and_opens_with_the_headline_table():
    text = RESULTS.read_text()
    assert len(text.splitlines()) <= 200
    assert _tables(text)[0][0] == HEADLINE


def test_the_headline_figures_are_those_of_the_committed_evaluation():
    """acc, re, runs per node and mct of every row, as results.json at density 1.0 holds them."""
    methods = {m["name"] + (f" ({m['n_seeds']} seeds)" if m.get("n_seeds", 1) > 1 else ""): m
               for m in json.loads((DENSITIES[2] / "results.json").read_text())["methods"].values()}
    rows = _tables(RESULTS.read_text())[0][1:]
    assert len(rows) >= 10
    for method, acc, re_, runs, *_, mct in rows:
        m = methods[method.strip("*")]
        assert (_number(acc), _number(re_), _number(runs), _number(mct)) == (
            round(m["avg"]["acc"], 3), round(m["avg"]["re"], 2), round(m["avg"]["runs_per_node"], 2),
            round(m["mct"]["ms_per_node"], 1)), method


def test_table_ii_page_is_what_results_tables_prints():
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import results_tables
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    out = io.StringIO()
    with redirect_stdout(out):
        assert results_tables.main([str(d) for d in DENSITIES]) == 0
    assert out.getvalue().strip() in (ROOT / "docs" / "results" / "table_ii.md").read_text()


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_local_link_of_a_page_resolves(page):
    links = re.findall(r"\]\(([^)#\s]+)\)", page.read_text())
    missing = [link for link in links if "://" not in link and not (page.parent / link).exists()]
    assert missing == []


def test_changelog_lists_each_bundle_version_once_the_shipped_one_first():
    versions = re.findall(r"^## (\d+\.\d+\.\d+) ", (ROOT / "CHANGELOG.md").read_text(), flags=re.M)
    shipped = json.loads((ROOT / "models" / "default" / "manifest.json").read_text())["version"]
    assert versions[0] == shipped
    assert len(versions) == len(set(versions))
    assert {"1.0.0", "2.0.0"} <= set(versions)
