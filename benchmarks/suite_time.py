"""Benchmark: how long the test suite takes here, run as the README runs it.

Runs the README's test command (``python -m pytest -q``, with this interpreter, in the
repository root; ``--durations`` added to name the slowest tests) and appends one record to
``benchmarks/results/suite_time_cpu.json``; ``suite_time_cpu.md`` beside it holds the table
of every record, which the README shows. A record states:

* when and on what: the date (UTC), the commit and whether the tree had changes, the CPU
  count and model, the 1-minute load average before and after (other work on the machine
  slows the suite, so a time means little without it);
* the cache: ``cold`` (the default) removes the clone's compilation cache (``.jax_cache``)
  first, as on a fresh clone and in CI; ``--warm`` keeps what the last run left;
* the machine's speed at the time: a fixed probe, run just before the suite in a fresh
  process with the suite's XLA flags (``probe``): seconds of a fixed pure-Python loop and
  of XLA compiling a fixed program (the suite is mostly XLA compiling), median of 3. The
  load average misses a host that is slower for reasons outside this machine (its
  neighbours); the probe does not;
* the result: tests passed / failed, wall seconds, CPU seconds (user and system) of the
  test processes and every process they started, and the slowest tests.

A failing suite is recorded too (its counts say so) and the script exits non-zero.

    python benchmarks/suite_time.py            # cold, as CI runs it
    python benchmarks/suite_time.py --warm
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
COMMAND = ["-m", "pytest", "-q"]  # the README's test command after the interpreter
_COUNT = re.compile(r"(\d+) (passed|failed|errors?|skipped|xfailed|xpassed)")
_DURATION = re.compile(r"^\s*([\d.]+)s (call|setup|teardown)\s+(\S+)")


def summary_counts(output: str) -> dict:
    """``{"passed": n, "failed": n, ...}`` from pytest's last summary line (``errors`` as ``error``)."""
    lines = [line for line in output.splitlines() if re.search(r" in [\d.]+s", line) and _COUNT.search(line)]
    if not lines:
        return {}
    return {kind.rstrip("s") if kind.startswith("error") else kind: int(n)
            for n, kind in _COUNT.findall(lines[-1])}


def slowest(output: str, n: int) -> list[dict]:
    """The ``n`` longest phases from pytest's ``--durations`` report, longest first."""
    rows = [{"test": m[3], "phase": m[2], "seconds": float(m[1])}
            for m in map(_DURATION.match, output.splitlines()) if m]
    return sorted(rows, key=lambda r: -r["seconds"])[:n]


# Fixed work, timed in a fresh process: a pure-Python loop, and XLA compiling a chain of
# 300 small array operations with the suite's own flags (as tests/conftest.py sets them).
_PROBE = """
import time
import mjx_picker
from mjx_picker import _xla
_xla.add_flag(_xla.SUITE_OPT_FLAG)
import jax, jax.numpy as jnp
t = time.perf_counter(); sum(i * i for i in range(5_000_000)); python_s = time.perf_counter() - t
def f(x):
    for i in range(300):
        x = jnp.tanh(x @ x.T * 0.01 + i)
    return x
lowered = jax.jit(f).lower(jnp.ones((32, 32)))
t = time.perf_counter(); lowered.compile(); compile_s = time.perf_counter() - t
print(python_s, compile_s)
"""


def speed_probe(repeats: int = 3) -> dict:
    """``{"python_s": .., "xla_compile_s": ..}``: medians over ``repeats`` fresh processes of
    the fixed work in ``_PROBE`` (lower is faster)."""
    env = {**os.environ, "MJX_PICKER_COMPILE_CACHE": "0"}
    runs = []
    for _ in range(repeats):
        out = subprocess.run([sys.executable, "-c", _PROBE], cwd=ROOT, env=env, capture_output=True, text=True,
                             check=True).stdout.split()
        runs.append([float(x) for x in out[-2:]])
    python_s, compile_s = (sorted(col)[len(col) // 2] for col in zip(*runs))
    return {"python_s": round(python_s, 3), "xla_compile_s": round(compile_s, 3), "repeats": repeats}


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def minutes(seconds: float) -> str:
    m, s = divmod(round(seconds), 60)
    return f"{m} min {s} s"


def _tests(record: dict) -> str:
    counts = record["counts"]
    if not counts:
        return f"no summary (exit {record.get('returncode')})"
    return ", ".join([f"{counts.get('passed', 0)} passed"] + [f"{counts[k]} {k}" for k in ("failed", "error")
                                                                if counts.get(k)])


def _probe(record: dict) -> str:
    probe = record.get("probe")
    return f"{probe['python_s']:.2f} / {probe['xla_compile_s']:.2f} s" if probe else "not taken"


def table(records: list[dict]) -> str:
    head = ("| date (UTC) | commit | tests | cache | wall | CPU user + system | cores | load before / after | "
            "speed probe: Python / XLA compile | slowest test |\n|---|---|---|---|---|---|---|---|---|---|\n")
    rows = []
    for r in records:
        top = r["slowest"][0] if r["slowest"] else None
        cells = [r["date"][:16].replace("T", " "), r["commit"][:7] + ("+" if r["dirty"] else ""), _tests(r),
                 r["cache"], minutes(r["wall_s"]), f"{r['cpu_user_s'] / 60:.1f} + {r['cpu_system_s'] / 60:.1f} min",
                 str(r["cpu_count"]), f"{r['load_before']:.1f} / {r['load_after']:.1f}", _probe(r),
                 f"{top['test'].split('::')[-1]} {top['seconds']:.0f} s" if top else ""]
        rows.append("| " + " | ".join(cells) + " |")
    return ("# The test suite's time (`python -m pytest -q`, the README's command)\n\n"
            "Each row is one run of `benchmarks/suite_time.py`; `cold` started from an empty compilation "
            "cache, as a fresh clone does; a `+` after the commit marks a tree with changes. The speed probe "
            "times fixed work just before the suite (a Python loop, XLA compiling a fixed program; median of 3 "
            "fresh processes): a slower machine shows there, whatever the load average says.\n\n"
            + head + "\n".join(rows) + "\n")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--warm", action="store_true", help="keep the compilation cache the last run left")
    parser.add_argument("--slowest", type=int, default=10, help="how many of the slowest tests to keep (default 10)")
    parser.add_argument("--out", type=Path, default=RESULTS / "suite_time_cpu.json")
    args = parser.parse_args(argv)
    if args.slowest < 1:
        parser.error(f"--slowest must be >= 1, got {args.slowest}")
    if not args.warm:
        shutil.rmtree(ROOT / ".jax_cache", ignore_errors=True)
    record = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "commit": git("rev-parse", "HEAD"), "dirty": bool(git("status", "--porcelain", "--untracked-files=no")),
              "command": "python " + " ".join(COMMAND), "cache": "warm" if args.warm else "cold",
              "cpu_count": os.cpu_count(), "cpu_model": cpu_model(), "python": platform.python_version(),
              "load_before": round(os.getloadavg()[0], 2), "probe": speed_probe()}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, *COMMAND, f"--durations={args.slowest}"], cwd=ROOT,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    record.update(load_after=round(os.getloadavg()[0], 2), returncode=done.returncode, wall_s=round(wall, 1),
                  cpu_user_s=round(after.ru_utime - before.ru_utime, 1),
                  cpu_system_s=round(after.ru_stime - before.ru_stime, 1),
                  counts=summary_counts(done.stdout), slowest=slowest(done.stdout, args.slowest))
    print(done.stdout[-3000:])
    records = json.loads(args.out.read_text()) if args.out.exists() else []
    records.append(record)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(records, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(table(records))
    print(table(records[-1:]))
    return 0 if done.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
