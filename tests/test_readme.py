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


_PYTEST_TAIL = """\
............................                                             [100%]
============================= slowest 3 durations ==============================
101.37s call     tests/test_notebooks.py::test_notebook_runs[quickstart.ipynb]
67.94s setup    tests/test_data_parallel.py::test_a_run_on_4_devices_equals_the_one_device_run[sac]
87.78s call     tests/test_reproduce.py::test_reproduce_paper_a_quick_end_to_end_and_resumes
=========================== short test summary info ============================
FAILED tests/test_x.py::test_y - assert 1 == 2
ERROR tests/test_z.py::test_w
2 failed, 385 passed, 3 warnings, 1 error in 706.13s (0:11:46)
"""


def test_the_suite_time_record_reads_pytest_summary_and_durations():
    import suite_time
    assert suite_time.summary_counts(_PYTEST_TAIL) == {"failed": 2, "passed": 385, "error": 1}
    assert suite_time.summary_counts("no summary here") == {}
    top = suite_time.slowest(_PYTEST_TAIL, 2)
    assert [(r["seconds"], r["phase"]) for r in top] == [(101.37, "call"), (87.78, "call")]
    assert top[0]["test"] == "tests/test_notebooks.py::test_notebook_runs[quickstart.ipynb]"
    record = {"date": "2026-12-21T05:07:00+00:00", "commit": "8af2164abc", "dirty": True, "cache": "cold",
              "wall_s": 706.1, "cpu_user_s": 1255.6, "cpu_system_s": 128.4, "cpu_count": 2, "load_before": 0.4,
              "load_after": 1.9, "counts": suite_time.summary_counts(_PYTEST_TAIL), "slowest": top}
    row = suite_time.table([record]).splitlines()[-1]
    assert row == ("| 2026-12-21 05:07 | 8af2164+ | 385 passed, 2 failed, 1 error | cold | 11 min 46 s | 20.9 + 2.1 min "
                   "| 2 | 0.4 / 1.9 | not taken | test_notebook_runs[quickstart.ipynb] 101 s |")
    probed = {**record, "probe": {"python_s": 0.214, "xla_compile_s": 1.6049, "repeats": 3}}
    assert "| 0.4 / 1.9 | 0.21 / 1.60 s | test_notebook" in suite_time.table([probed])
    crashed = {**record, "counts": {}, "slowest": [], "returncode": -9}
    assert "| no summary (exit -9) | cold |" in suite_time.table([crashed])
