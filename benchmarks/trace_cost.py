"""Benchmark: what a process pays before its programs run: tracing and lowering, and a whole
``train --quick``, against a baseline source tree in the same run.

For each env, one process builds the env twice (``make_env`` each time, as tests and
notebooks do) and times ``jit(vmap(f)).lower(...)`` of the scene sampler, ``reset`` and
``step`` at 64 envs: tracing plus lowering to StableHLO, no XLA compilation. Then the whole
command ``mjx-picker train --quick`` is timed from the outside, once with an empty
compilation cache and once warm, and with it its start-up: the run's own clock at the
end of its first evaluation chunk (``wall_time`` of the history's first row past step 0),
from the call of ``train()`` through every compile to its first chunk's env steps trained. With
``--baseline TREE`` (a checkout of another commit, e.g. ``git worktree add /tmp/base
<commit>``) every measurement runs for both trees in turn, baseline first, ``--rounds``
times, each in a fresh process; the table gives the median of the rounds and the ratio
baseline / this tree.

Writes ``benchmarks/results/trace_cost_<device>.json`` and ``.md``.

    python benchmarks/trace_cost.py --baseline /tmp/base --rounds 2
    python benchmarks/trace_cost.py --envs citrus_a --no-train      # this tree alone, a minute
    python benchmarks/trace_cost.py --envs citrus_a --no-train --programs reset,step
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).resolve().parent / "results"
PROGRAMS = ("sample_scene", "reset", "step")


def lower_times(envs: list[str], programs: tuple[str, ...] = PROGRAMS, num: int = 64) -> dict:
    """Seconds to trace and lower each of ``programs``, for a first and a second build of each env."""
    import mjx_picker  # noqa: F401  (first: sets the CPU XLA flag before jax starts)
    import jax
    import jax.numpy as jnp
    from mjx_picker.envs import make_env

    keys = jax.random.split(jax.random.key(0), num)
    out = {}
    for name in envs:
        for build in ("first", "second"):
            env = make_env(name)
            for program in programs:
                if program == "step":  # the states' shapes, untimed
                    args = (jax.eval_shape(jax.vmap(env.reset), keys), jnp.zeros((num, env.action_size)))
                else:
                    args = (keys,)
                t = time.perf_counter()
                jax.jit(jax.vmap(getattr(env, program))).lower(*args)
                out[f"{name}/{program}/{build}"] = time.perf_counter() - t
    return out


def _run(tree: Path, argv: list[str], env: dict | None = None) -> subprocess.CompletedProcess:
    # The tree first; what the caller's PYTHONPATH held (dependencies installed there) after it.
    path = os.pathsep.join([str(tree)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []))
    environ = dict(os.environ, PYTHONPATH=path, **(env or {}))
    return subprocess.run([sys.executable, *argv], cwd=tree, env=environ, capture_output=True, text=True, check=True)


def measure(tree: Path, envs: list[str], programs: tuple[str, ...], train_quick: bool) -> dict:
    """One round of every measurement for the source tree ``tree``, each in its own process."""
    proc = _run(tree, [__file__, "--worker", ",".join(envs), "--programs", ",".join(programs)],
                {"MJX_PICKER_COMPILE_CACHE": "0"})
    row = json.loads(proc.stdout.splitlines()[-1])
    if train_quick:
        with tempfile.TemporaryDirectory() as cache:
            history = Path(cache) / "history.json"
            for state in ("cold", "warm"):
                t = time.perf_counter()
                _run(tree, ["-m", "mjx_picker.cli", "train", "--quick", "--out", str(history)],
                     {"MJX_PICKER_COMPILE_CACHE_DIR": str(Path(cache) / "jax")})
                row[f"train --quick/{state}"] = time.perf_counter() - t
                # The run's own clock at the end of its first evaluation chunk (eval_interval env
                # steps): from the call of train() (no interpreter start or imports), through building,
                # the scene pools, every compile and the step-0 evaluation, to the first updates
                # done. (Its clock at the step-0 evaluation would not compare across trees: a
                # tree that compiles the chunk ahead has compiled it by then, an older one not.)
                first = next(m for m in json.loads(history.read_text())["metrics"] if m["env_steps"] > 0)
                row[f"train --quick, call to first chunk's end/{state}"] = first["wall_time"]
    return row


def table(result: dict) -> str:
    keys = list(result["rounds"]["this"][0])
    med = {tree: {k: float(np.median([r[k] for r in rounds])) for k in keys}
           for tree, rounds in result["rounds"].items()}
    with_base = "baseline" in med
    head = "| measurement | " + ("baseline | this tree | baseline / this |" if with_base else "this tree |")
    lines = [head, "|---|" + ("---|---|---|" if with_base else "---|")]
    for k in keys:
        label = k.replace("/", ", ")
        if with_base:
            lines.append(f"| {label} | {med['baseline'][k]:.1f} | {med['this'][k]:.1f} | "
                         f"{med['baseline'][k] / med['this'][k]:.1f}x |")
        else:
            lines.append(f"| {label} | {med['this'][k]:.1f} |")
    return "\n".join(lines)


def _commit(tree: Path) -> str:
    try:
        return subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default="citrus_a,grid_ur10")
    parser.add_argument("--baseline", type=Path, default=None, help="a source tree to compare against")
    parser.add_argument("--programs", default=",".join(PROGRAMS), help="which of %(default)s to lower")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--no-train", dest="train", action="store_false", help="skip the whole train --quick")
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    programs = tuple(p for p in args.programs.split(",") if p)
    if not programs or set(programs) - set(PROGRAMS):
        raise SystemExit(f"--programs must name some of {','.join(PROGRAMS)}, got {args.programs!r}")
    if args.worker is not None:  # one process of one tree: print its lowering times
        print(json.dumps(lower_times(args.worker.split(","), programs)))
        return 0
    if args.rounds < 1:
        raise SystemExit(f"--rounds must be >= 1, got {args.rounds}")
    if args.baseline is not None and not (args.baseline / "mjx_picker" / "__init__.py").is_file():
        raise SystemExit(f"--baseline {args.baseline} is not a source tree of mjx_picker")
    from mjx_picker.bench import device_info, device_slug, versions

    info = device_info()
    envs = [e for e in args.envs.split(",") if e]
    trees = ([("baseline", args.baseline.resolve())] if args.baseline else []) + [("this", ROOT)]
    result = {"benchmark": "trace_cost", "device": info, "versions": versions(), "envs": envs,
              "programs": list(programs), "batch": 64, "load_average": os.getloadavg(),
              "rounds": {name: [] for name, _ in trees}, "trees": {name: _commit(tree) for name, tree in trees}}
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"trace_cost_{device_slug(info)}.json"
    for i in range(args.rounds):
        for name, tree in trees:
            row = measure(tree, envs, programs, args.train)
            result["rounds"][name].append(row)
            print(f"round {i + 1}, {name}: " + ", ".join(f"{k} {v:.1f} s" for k, v in row.items()), flush=True)
            path.write_text(json.dumps(result, indent=1))
    result["load_average_after"] = os.getloadavg()
    path.write_text(json.dumps(result, indent=1))
    md = table(result)
    path.with_suffix(".md").write_text(
        f"Tracing and lowering (seconds, median of {args.rounds} rounds), {info['device_kind']}, "
        f"jax {result['versions']['jax']}; trees: {result['trees']}\n\n{md}\n")
    print(md)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
