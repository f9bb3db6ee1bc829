"""The README's result tables are the committed result files' tables, copied, never retyped; the
suite's file order that the README describes names files that exist."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import render_readme  # noqa: E402


def test_every_marked_readme_table_is_its_committed_source():
    readme = (ROOT / "README.md").read_text()
    marks = render_readme.marked(readme)
    assert len(marks) >= 6  # paper A: table, convergence, ablation, claims; paper B: table, claims
    lines = readme.splitlines()
    for i, end, table in marks:
        assert lines[i + 1:end] == table, f"README line {i + 2}: run benchmarks/render_readme.py"


def test_the_measured_sections_hold_no_unmarked_table():
    lines = (ROOT / "README.md").read_text().splitlines()
    section, previous = "", ""
    for line in lines:
        if line.startswith("#"):
            section = line
        if "Measured:" in section and line.startswith("|") and not previous.startswith("|"):
            assert render_readme.MARK.match(previous), f"a table without its source in {section!r}: {line[:60]}"
        previous = line


def test_the_suite_order_names_test_files_that_exist():
    import conftest
    names = conftest._LONGEST_FIRST
    assert len(set(names)) == len(names)
    missing = [n for n in names if not (ROOT / "tests" / n).exists()]
    assert not missing, f"tests/conftest.py orders files that do not exist: {missing}"
