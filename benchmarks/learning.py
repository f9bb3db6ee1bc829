"""Benchmark: does learning carry the result? Success against env steps and wall-clock, per seed.

For every cell ``algorithm:env:mode`` (default: the papers' learners on their envs in
``paper`` mode), trains its seeds at the preset (the GPU recipe, ``training.preset``)
in one ``train_many`` call (the seeds vmapped: one compilation, one wall-clock for all
of them, start-up included); ``--sequential`` trains one seed after the other instead,
so that every seed's wall-clock from its ``train`` call is its own. For each seed:

- the training-time curve: success on the held-out evaluation scenes at step 0 (the
  initial policy, ``eval_at_start``, on unless a variant turns it off) and at every
  evaluation (20 per run at the presets), with env steps and seconds since the call;
- ``evaluate()`` of the final policy on ``--queries`` fixed planning queries (the same
  set for every cell of an env): success, collision, path length;
- env steps and seconds to 80 % and 90 % training-time success (None: never reached);
  the seconds of seeds trained together are those of their shared call.

Beside the learners, each env gets the APF prior followed alone on the same queries:
a success a learner only matches is not a learning result. On a hard tier the queries
are the certified ones of ``--queries`` candidates (RRT-Connect found a path that the
env's own collision model finds free), kept in ``benchmarks/results/certified/`` so that
a GPU run does not spend its minutes certifying.

Writes ``benchmarks/results/learning_<device>.json`` and its Markdown table (``.md``)
after every cell and a PNG of the curves at the end; while a cell trains, the JSON's
``in_progress`` holds its training-time curve so far (a cell cut off by an outer limit
keeps that, and no held-out score); ``--tiny`` is a CPU smoke run (tiny sizes, meaningless numbers).

    python benchmarks/learning.py                                   # one GPU, every cell, 5 seeds
    python benchmarks/learning.py --cells sac:citrus_a:paper --seeds 3
    python benchmarks/learning.py --cells sac:citrus_a:paper,sac:citrus_a:paper:her_ratio=0.5   # a variant beside
    python benchmarks/learning.py --tiny --cells sac:citrus_a:paper --seeds 2   # CPU, a minute
    python benchmarks/learning.py --cells lstm_sac:citrus_b:paper:keep_best=true   # best policy and last, scored
    python benchmarks/learning.py --combine run1.json run2.json --envs citrus_a --name learning_paper_a --out DIR

``--combine`` trains nothing: it puts the records of several runs (of the same queries) into
one result, its table and its curves, each record with the card it ran on.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import mjx_picker  # first: sets the CPU XLA flag before jax starts
import numpy as np

from mjx_picker import evaluate as ev
from mjx_picker import stats
from mjx_picker.bench import device_info, device_slug, versions, write_result
from mjx_picker.config_utils import parse_assignments
from mjx_picker.training import preset, train, train_many

RESULTS = Path(__file__).resolve().parent / "results"
CERTIFIED = RESULTS / "certified"
DEFAULT_CELLS = ("sac:citrus_a:paper", "lstm_sac:citrus_a:paper", "ddpg:citrus_a:paper", "lstm_ddpg:citrus_a:paper",
                 "lstm_sac:citrus_b:paper", "lstm_sac:citrus_c:paper",
                 "per_ddpg:grid_ur10:paper", "ddpg:grid_ur10:paper", "dqn:grid_ur10:paper",
                 "sac:citrus_a:residual", "lstm_sac:citrus_a:residual")
THRESHOLDS = (0.8, 0.9)
TINY = dict(num_envs=16, total_steps=1_024, eval_interval=256, learning_starts=128, batch_size=32,
            update_to_data=2.0, buffer_size=4_096, scene_pool=32, eval_episodes=8)


def parse_cell(text: str) -> tuple[str, str, str, str | None]:
    """``algorithm:env:mode`` or ``algorithm:env:mode:FIELD=VALUE[;FIELD=VALUE]`` (a variant of the cell)."""
    parts = text.split(":", 3)
    if len(parts) not in (3, 4) or not all(parts):
        raise SystemExit(f"--cells: expected algorithm:env:mode or algorithm:env:mode:FIELD=VALUE[;...], got {text!r}")
    return parts[0], parts[1], parts[2], (parts[3] if len(parts) == 4 else None)


def variant_overrides(variant: str | None) -> dict:
    return parse_assignments(variant.split(";")) if variant else {}


def cell_config(algorithm: str, env: str, mode: str, overrides: dict, tiny: bool):
    train_env = f"{env}_discrete" if algorithm == "dqn" else env
    return preset(algorithm, train_env, mode, **{**(TINY if tiny else {}), **overrides})


def _progress(t0: float, log, keep=None, seed: int | None = None):
    def progress(row):
        seconds = time.perf_counter() - t0
        per_seed = row.get("per_seed", {}).get("eval_success")
        seeds = "" if per_seed is None else "  per seed " + " ".join(f"{v:.3f}" for v in per_seed)
        log(f"    {row['env_steps']:>10d} steps {seconds:7.1f} s  success {row['eval_success']:.3f}{seeds}")
        if keep is not None:
            keep(progress_row(row, seconds, seed))
    return progress


def progress_row(row: dict, seconds: float, seed: int | None = None) -> dict:
    """A training-time evaluation as a cell in progress keeps it: env steps, seconds since the
    call, success and collision (means over the seeds trained together, and each seed's), and
    the seed where the seeds train one after the other."""
    per = row.get("per_seed", {})
    kept = {"env_steps": int(row["env_steps"]), "seconds": float(seconds),
            **{k: float(row[k]) for k in ("eval_success", "eval_collision") if k in row},
            **({"per_seed": {k: [float(x) for x in per[k]] for k in ("eval_success", "eval_collision") if k in per}}
               if per else {})}
    return kept if seed is None else {"seed": seed, **kept}


def run_seeds(config, seeds: list[int], queries: ev.Queries, env: str, log, sequential: bool,
              keep=None) -> list[dict]:
    """Trains ``seeds`` (together, or one after the other) and measures each run; ``keep``
    (where given) gets every training-time evaluation as it comes (``progress_row``)."""
    if sequential:
        trained = []
        for seed in seeds:
            t0 = time.perf_counter()
            result = train(dataclasses.replace(config, seed=seed), progress_fn=_progress(t0, log, keep, seed))
            trained.append((result, time.perf_counter() - t0, 1))
    else:
        t0 = time.perf_counter()
        results = train_many(config, seeds, progress_fn=_progress(t0, log, keep))
        wall = time.perf_counter() - t0
        trained = [(r, wall, len(seeds)) for r in results]
    return [_measure(result, wall, together, queries, env) for result, wall, together in trained]


CURVE_KEYS = ("env_steps", "wall_time", "eval_success", "eval_collision")  # the curve's own fields


def learner_metrics(curve: list[dict]) -> dict[str, list[float | None]]:
    """Every other numeric field of a run's metric rows (losses, Q, entropy, training-episode
    success, ...), one list per field aligned with the curve; None where a row lacks it (the
    step-0 evaluation has no training figures). Kept so that a seed that fails can be told
    apart afterwards (a critic that diverged, an actor that stopped exploring) without a rerun."""
    names = sorted({k for m in curve for k, v in m.items()
                    if k not in CURVE_KEYS and isinstance(v, (int, float, np.number)) and not isinstance(v, bool)})
    return {k: [None if m.get(k) is None else float(m[k]) for m in curve] for k in names}


def held_out_score(planner: ev.PolicyPlanner, env: str, queries: ev.Queries) -> dict:
    """Success, collision and path length of ``planner`` on the held-out ``queries`` (untimed)."""
    summary = ev.evaluate(planner, env, queries, timed=False).summary
    return {k: summary[k] for k in ("success_rate", "collision_rate", "path_length_m")}


def _measure(result, wall: float, together: int, queries: ev.Queries, env: str) -> dict:
    curve = result.metrics  # the initial policy's evaluation first (step 0), then one per chunk
    steps = [int(m["env_steps"]) for m in curve]
    seconds = [float(m["wall_time"]) for m in curve]
    success = [float(m["eval_success"]) for m in curve]
    extra = {}
    if result.best_env_steps is not None:  # keep_best: the last policy too, on the same queries
        extra["held_out_last_policy"] = held_out_score(ev.planner_from_result(result.last_policy()), env, queries)
    return {"seed": result.config.seed, "wall_seconds": wall, "seeds_trained_together": together,
            "steps": steps, "seconds": seconds, "success": success,
            "collision": [float(m["eval_collision"]) for m in curve],
            "learner_metrics": learner_metrics(curve),
            "held_out": held_out_score(ev.planner_from_result(result), env, queries),
            # the env step of the policy scored in held_out: the last, or with keep_best the
            # best training-time evaluation's
            "policy_env_steps": steps[-1] if result.best_env_steps is None else result.best_env_steps,
            **extra,
            "to_threshold": {f"{t:.0%}": {"env_steps": stats.first_crossing(steps, success, t),
                                          "seconds": stats.first_crossing(seconds, success, t)}
                             for t in THRESHOLDS},
            "auc": stats.area_under_curve(steps, success)}


def summarize(algorithm: str, env: str, mode: str, config, runs: list[dict]) -> dict:
    reached = {}
    for t in THRESHOLDS:
        key = f"{t:.0%}"
        s = [r["to_threshold"][key]["env_steps"] for r in runs]
        w = [r["to_threshold"][key]["seconds"] for r in runs]
        hit = [x for x in s if x is not None]
        reached[key] = {"seeds_reaching": len(hit), "env_steps_per_seed": s, "seconds_per_seed": w,
                        "mean_env_steps_of_those_reaching": float(np.mean(hit)) if hit else None}
    return {"algorithm": algorithm, "env": env, "mode": mode, "seeds": [r["seed"] for r in runs],
            **_over_seeds("final_success", [r["held_out"]["success_rate"] for r in runs]),
            "wall_seconds_per_seed": [r["wall_seconds"] for r in runs],
            "seeds_trained_together": max(r["seeds_trained_together"] for r in runs), "to_threshold": reached,
            "auc_per_seed": [r["auc"] for r in runs], "runs": runs,
            "config": config.to_dict(), **_last_policy(runs)}


def _over_seeds(name: str, per_seed: list[float]) -> dict:
    """``name`` (the mean over seeds), ``name_seed_ci`` and ``name_per_seed`` of a success rate."""
    interval = stats.seed_interval(per_seed, bounds=(0.0, 1.0))
    return {name: interval.mean, f"{name}_seed_ci": list(interval.ci), f"{name}_per_seed": per_seed}


def _last_policy(runs: list[dict]) -> dict:
    """With keep_best, the last policies' held-out success beside the kept ones' (same queries)."""
    if not all("held_out_last_policy" in r for r in runs):
        return {}
    return _over_seeds("final_success_last_policy", [r["held_out_last_policy"]["success_rate"] for r in runs])


def percent(x, suffix: str = "") -> str:
    """A rate as a percentage with one decimal (``-`` where there is none)."""
    return "-" if x is None or not np.isfinite(x) else f"{100 * x:.1f}{suffix}"


def cell_label(r: dict) -> str:
    """A record's cell for a table row: algorithm, env, mode and its variant."""
    return f"{r['algorithm']} {r['env']} {r['mode']}" + (f", {r['variant']}" if r.get("variant") else "")


def table(records: list[dict]) -> str:
    """One Markdown row per cell: held-out success over seeds (t interval from the seed values,
    and each seed's), seeds reaching 80 / 90 % training-time success with their mean env steps
    and seconds, the area under the success curve, and the wall-clock of the call; the APF
    prior alone on the same queries beside them. Where a cell kept its best policy
    (``keep_best``), a column gives its last policy's held-out success beside it, on the same
    queries. Records of several runs (``combine``) carry their card, which a last column names."""
    cards = any("device" in r for r in records)
    kept = any("final_success_last_policy" in r for r in records)
    head = ("| cell | seeds | held-out success %: mean [seed CI] (per seed) "
            + ("| last policy, where the best was kept: same " if kept else "")
            + "| reached 80 %: seeds, mean env steps, mean s | reached 90 %: same | success AUC | wall s from the call "
            "| path m (solved queries; mean over seeds) |" + (" card |" if cards else ""))
    rows = [head, "|" + "---|" * (8 + cards + kept)]
    for r in records:
        card = f" {r.get('device', '-')} |" if cards else ""
        if r["algorithm"] == "apf_prior":
            rows.append(f"| APF prior alone, {r['env']} | - | {percent(r['final_success'])} | {'- | ' * kept}- | - "
                        f"| - | - | {_path(r.get('held_out'))} |{card}")
            continue
        last = ""
        if kept:
            last = (f"{_success(r, 'final_success_last_policy')} | " if "final_success_last_policy" in r else "- | ")
        reach = []
        for key in ("80%", "90%"):
            t = r["to_threshold"][key]
            seconds = [x for x in t["seconds_per_seed"] if x is not None]
            steps = t["mean_env_steps_of_those_reaching"]
            reach.append(f"{t['seeds_reaching']}/{len(r['seeds'])}" + (
                f", {steps / 1e6:.2f}M, {np.mean(seconds):.0f} s" if steps is not None else ""))
        together = r["seeds_trained_together"]
        rows.append(f"| {cell_label(r)} | {len(r['seeds'])} | {_success(r, 'final_success')} | {last}"
                    f"{reach[0]} | {reach[1]} | {np.mean(r['auc_per_seed']):.3f} | "
                    f"{np.mean(r['wall_seconds_per_seed']):.0f}{' (seeds together)' if together > 1 else ''} | "
                    f"{_path(*[run.get('held_out') for run in r.get('runs', [])])} |{card}")
    return "\n".join(rows) + "\n"


def _success(record: dict, name: str) -> str:
    """``mean [seed CI] (per seed)`` of the success rate ``name`` (``_over_seeds``'s fields), in %."""
    ci = record[f"{name}_seed_ci"]
    per = " / ".join(percent(x) for x in record[f"{name}_per_seed"])
    return f"{percent(record[name])} [{percent(ci[0])}, {percent(ci[1])}] ({per})"


def _path(*held_out: dict | None) -> str:
    """Mean path length over the given held-out evaluations (seeds that solved no query,
    whose length is NaN, left out), or ``-``."""
    lengths = [h["path_length_m"] for h in held_out if h and h.get("path_length_m") is not None]
    lengths = [x for x in lengths if np.isfinite(x)]
    return f"{np.mean(lengths):.3f}" if lengths else "-"


def combine(paths: list[Path], envs: set[str] | None = None, folder: Path | None = None) -> dict:
    """The records of several learning runs as one result (in the order of ``paths``, only
    ``envs`` where given): each record keeps the card it ran on (``device``) and its run file
    (``source``, relative to ``folder``, where the result goes); an env's APF prior appears once
    unless two runs measured it differently. The runs must share their queries and thresholds,
    or their rows would not compare."""
    runs = [json.loads(Path(p).read_text()) for p in paths]
    names = [os.path.relpath(p, folder) if folder is not None else Path(p).name for p in paths]
    for key in ("queries", "thresholds"):
        values = {json.dumps(run[key]) for run in runs}
        if len(values) > 1:
            raise SystemExit(f"--combine: the runs differ in {key!r} ({sorted(values)}); their rows would not compare")
    if any(run["tiny"] for run in runs):
        raise SystemExit("--combine: a --tiny run's numbers are meaningless beside others")
    records, priors = [], set()
    for name, run in zip(names, runs):
        for r in run["records"]:
            if envs is not None and r["env"] not in envs:
                continue
            if r["algorithm"] == "apf_prior":
                if (r["env"], r["final_success"]) in priors:
                    continue
                priors.add((r["env"], r["final_success"]))
            records.append({**r, "device": run["device"]["device_kind"], "source": name})
    return {"benchmark": "learning", "combined_from": [
                {"file": name, "device": run["device"], "versions": run["versions"],
                 "run_seconds": run.get("run_seconds"), "not_started": run.get("not_started", []),
                 **({"cut_short": run["in_progress"]["cell"]} if "in_progress" in run else {})}
                for name, run in zip(names, runs)],
            "tiny": False, "queries": runs[0]["queries"], "thresholds": runs[0]["thresholds"], "records": records}


def finish(path: Path, out: dict) -> None:
    """Writes a result whole: the curves' PNG beside ``path`` (named in ``curves_png``; None
    without matplotlib), then the JSON and its table."""
    out["curves_png"] = plot(out["records"], path.with_suffix(".png")) and path.with_suffix(".png").name
    write_result(path, out, table(out["records"]))


def plot(records: list[dict], path: Path) -> str | None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    envs = sorted({r["env"] for r in records})
    fig, axes = plt.subplots(2, len(envs), figsize=(4.5 * len(envs), 7), squeeze=False)
    for j, env in enumerate(envs):
        for rec in (r for r in records if r["env"] == env and r["runs"]):
            label = f"{rec['algorithm']} ({rec['mode']}{', ' + rec['variant'] if rec.get('variant') else ''})"
            if rec.get("device"):  # a combined result: the same cell may have run on two cards
                label += f" {rec['device'].removeprefix('NVIDIA ').split()[0]}"
            for row, x_key in ((0, "steps"), (1, "seconds")):
                xs = [np.asarray(run[x_key], float) for run in rec["runs"]]
                ys = [np.asarray(run["success"], float) for run in rec["runs"]]
                n = min(len(y) for y in ys)
                x, y = np.mean([x[:n] for x in xs], 0), np.stack([y[:n] for y in ys])
                line, = axes[row, j].plot(x, y.mean(0), label=label)
                axes[row, j].fill_between(x, y.min(0), y.max(0), color=line.get_color(), alpha=0.2)
        for row, name in ((0, "env steps"), (1, "seconds since the call")):
            axes[row, j].set_xlabel(name)
            axes[row, j].set_ylabel("held-out success (mean, min-max over seeds)")
            axes[row, j].set_title(env)
        prior = next((r for r in records if r["env"] == env and r["algorithm"] == "apf_prior"), None)
        if prior:
            for row in (0, 1):
                axes[row, j].axhline(prior["final_success"], color="k", ls="--", label="APF prior alone")
        axes[0, j].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def evaluation_queries(env: str, num: int, folder: Path, time_limit_s: float, log) -> tuple[ev.Queries, dict | None]:
    """The fixed queries of ``env`` (seed 0): ``num`` of them, or on a hard tier the certified
    ones of ``num`` candidates (``planners.certified_set``, kept in ``folder``), with the
    certificate's summary."""
    if not mjx_picker.envs.is_hard_tier(env):
        return ev.make_queries(env, num, seed=0), None
    from mjx_picker import planners

    path = folder / planners.certified_name(env, num, seed=0)
    cert = planners.certified_set(env, num, path, seed=0, time_limit_s=time_limit_s, log=log)
    return cert.queries, {**planners.certificate_summary(path), "file": path.name}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cells", default=",".join(DEFAULT_CELLS), help="comma-separated algorithm:env:mode")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--queries", type=int, default=200, help="fixed planning queries per env")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="TrainConfig override for every cell")
    parser.add_argument("--tiny", action="store_true", help="CPU smoke run at tiny sizes")
    parser.add_argument("--sequential", action="store_true",
                        help="train the seeds one after the other (own wall-clock each) instead of vmapped")
    parser.add_argument("--time-budget", type=float, default=None,
                        help="seconds; a cell is not started once less of the budget is left than the "
                             "longest cell so far took (a cell cut off by an outer limit keeps its training-time "
                             "curve so far, under in_progress, and no held-out score)")
    parser.add_argument("--certified", type=Path, default=CERTIFIED,
                        help="folder of the hard tiers' certified query sets (made here if missing)")
    parser.add_argument("--certify-s", type=float, default=10.0, help="RRT-Connect budget of a certificate")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--combine", type=Path, nargs="+", metavar="RUN_JSON",
                        help="train nothing: write the records of these runs as one result (see --envs, --name)")
    parser.add_argument("--envs", default=None, help="with --combine: only these envs, comma-separated")
    parser.add_argument("--name", default="learning_combined", help="with --combine: the result's file stem")
    args = parser.parse_args(argv)
    if args.combine:
        out = combine(args.combine, set(args.envs.split(",")) if args.envs else None, args.out)
        args.out.mkdir(parents=True, exist_ok=True)
        path = args.out / f"{args.name}.json"
        finish(path, out)
        print(table(out["records"]), end="")
        print(f"wrote {path}")
        return 0
    mjx_picker.compile_cache_from_environment()  # as the CLI: MJX_PICKER_COMPILE_CACHE=0 turns it off
    if args.seeds < 1:
        raise SystemExit(f"--seeds must be >= 1, got {args.seeds}")
    cells = [parse_cell(c) for c in args.cells.split(",") if c]
    overrides = parse_assignments(args.set)
    configs = [cell_config(a, e, m, {**overrides, **variant_overrides(v)}, args.tiny)
               for a, e, m, v in cells]  # bad cells fail before any work
    info = device_info()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"learning_{device_slug(info)}{'_tiny' if args.tiny else ''}.json"
    log = lambda m: print(m, flush=True)  # noqa: E731
    start = time.perf_counter()
    records: list[dict] = []
    out = {"benchmark": "learning", "device": info, "versions": versions(), "tiny": args.tiny,
           "queries": args.queries, "thresholds": list(THRESHOLDS), "records": records}

    def save():
        out["run_seconds"] = time.perf_counter() - start
        write_result(path, out, table(records))

    queries, longest = {}, 0.0
    for env in dict.fromkeys(e for _, e, _, _ in cells):
        queries[env], certificate = evaluation_queries(env, args.queries, args.certified, args.certify_s, log)
        if certificate is not None:
            out.setdefault("certification", {})[env] = certificate
        prior = held_out_score(ev.apf_planner(env), env, queries[env])
        records.append({"algorithm": "apf_prior", "env": env, "mode": None, "seeds": [],
                        "final_success": prior["success_rate"], "final_success_per_seed": [],
                        "held_out": prior, "runs": []})
        log(f"[{env}] APF prior alone: success {prior['success_rate']:.3f} on {len(queries[env])} queries")
        save()
    seeds = list(range(args.seeds))
    for (algorithm, env, mode, variant), config in zip(cells, configs):
        cell = ":".join(filter(None, (algorithm, env, mode, variant)))
        log(f"[{algorithm} / {env} / {mode}{' / ' + variant if variant else ''}] {config.num_envs} envs, batch {config.batch_size}, "
            f"{config.updates_per_iteration} updates/iteration, {config.total_steps} steps, {config.num_evals} evals")
        left = None if args.time_budget is None else args.time_budget - (time.perf_counter() - start)
        if left is not None and left < longest:
            log(f"  not started: {left:.0f} s of the time budget left, the longest cell so far took {longest:.0f} s")
            out.setdefault("not_started", []).append(cell)
            save()
            continue
        t_cell = time.perf_counter()
        # The cell's training-time curve as it comes, so that a cell cut off by an outer limit
        # keeps it (``in_progress``, no held-out score); its record replaces it when done.
        out["in_progress"] = {"cell": cell, "seeds": seeds, "config": config.to_dict(), "curve": []}
        save()

        def keep(row):
            out["in_progress"]["curve"].append(row)
            save()
        runs = run_seeds(config, seeds, queries[env], env, log, args.sequential, keep)
        del out["in_progress"]
        longest = max(longest, time.perf_counter() - t_cell)
        for run in runs:
            last = run.get("held_out_last_policy")
            log(f"  seed {run['seed']}: held-out success {run['held_out']['success_rate']:.3f}"
                + (f" (policy of step {run['policy_env_steps']}; the last policy {last['success_rate']:.3f})"
                   if last else "")
                + f", {run['wall_seconds']:.1f} s from the call ({run['seeds_trained_together']} seed(s) together)")
        records.append({**summarize(algorithm, env, mode, config, runs), "variant": variant})
        save()
    out["run_seconds"] = time.perf_counter() - start
    finish(path, out)
    log("")
    log(f"{'algorithm':>10s} {'env':>10s} {'mode':>9s} {'seeds':>5s} {'success':>8s} {'seed CI':>15s} "
        f"{'to 90 %':>8s} {'wall s':>7s}")
    for r in records:
        ci = r.get("final_success_seed_ci") or [float("nan")] * 2
        to90 = r.get("to_threshold", {}).get("90%", {})
        wall = np.mean(r["wall_seconds_per_seed"]) if r.get("wall_seconds_per_seed") else float("nan")
        log(f"{r['algorithm']:>10s} {r['env']:>10s} {str(r['mode']):>9s} {len(r['seeds']):>5d} "
            f"{r['final_success']:>8.3f} [{ci[0]:6.3f}, {ci[1]:6.3f}] "
            f"{str(to90.get('seeds_reaching', '-')) + '/' + str(len(r['seeds'])):>8s} {wall:>7.1f}"
            f"{'  ' + r['variant'] if r.get('variant') else ''}")
    log(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
