"""Benchmark: how hard the scenes are, measured on certified queries, not asserted.

For every env: ``--queries`` candidate planning queries, of which those that RRT-Connect
solves within ``--certify-s`` (path re-checked every 0.05 rad with the env's own collision
model) are kept: the certified set, and the fraction kept. On the certified set:

- the APF prior followed alone (the hand-written controller, no learning);
- the straight joint-space line from start to goal configuration;
- RRT-Connect at each of ``--budgets`` seconds (OMPL's random stream continues from the
  certification run, so its 10 s row is a second, independent try, not the certificate);
- RRT at ``--rrt-budget`` seconds;

and scene statistics: obstacles per scene, the target's clearance (distance from the
target point to the nearest obstacle surface), the free share of a ball of ``--ball`` m
around the target (points sampled uniformly in it) and the opening the goal pose's last
link comes in through (twice its axis' distance to the nearest obstacle surface).

Writes ``benchmarks/results/scene_difficulty.json`` (one record per env, method and
budget: ``env``, ``method``, ``budget_s``, ``success``, ``queries``) and its table,
``scene_difficulty.md``, after every env (``--table-only`` rewrites the table from the JSON).
An existing result with the same settings keeps its other envs' rows (``--fresh``
starts over); ``runs`` in the JSON says which run, on which device, measured which envs.
The APF prior's record states the step limit it ran under (``max_steps``): after an env's
limit changes, ``--prior-only`` measures its prior again on the certified set the JSON
records (the candidates redrawn, the kept ones taken by index; OMPL is not run).

    python benchmarks/scene_difficulty.py                                   # every env, 512 queries
    python benchmarks/scene_difficulty.py --envs citrus_a --queries 32      # a quick look
    python benchmarks/scene_difficulty.py --envs citrus_dense --prior-only  # the prior again
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import mjx_picker  # first: sets the CPU XLA flag before jax starts
import jax
import jax.numpy as jnp
import numpy as np

from mjx_picker import evaluate as ev
from mjx_picker import geometry, planners
from mjx_picker.bench import device_info, versions, write_result

RESULTS = Path(__file__).resolve().parent / "results"
ENVS = ("citrus_a", "citrus_b", "citrus_c", "grid_ur10", "citrus_dense", "grid_ur10_dense")


def scene_statistics(queries: ev.Queries, ball: float, points: int = 256, seed: int = 0) -> dict:
    """Obstacles per scene, target clearance, the free share of a ball around the target and
    the opening: twice the distance from the goal pose's last link (its axis, radius 0) to
    the nearest obstacle surface, i.e. the clear width the last link comes in through."""
    env = ev.query_env(queries)
    scenes_ = jax.tree.map(jnp.asarray, queries.scenes)
    key = jax.random.PRNGKey(seed)
    direction = jax.random.normal(key, (points, 3))
    direction = direction / jnp.linalg.norm(direction, axis=1, keepdims=True)
    radius = ball * jax.random.uniform(jax.random.fold_in(key, 1), (points, 1)) ** (1.0 / 3.0)

    def one(scene):
        def clearance(p):  # points as zero-radius, zero-length capsules, the ground included
            d = geometry.obstacle_distances(p, p, jnp.zeros(p.shape[0]), scene.obstacles,
                                            jnp.ones(p.shape[0], bool))
            return jnp.min(d, axis=1)
        origins = env.robot.fk(scene.goal_q)
        last = geometry.obstacle_distances(origins[-2:-1], origins[-1:], jnp.zeros(1), scene.obstacles,
                                           jnp.ones(1, bool))
        return (clearance(scene.target[None])[0], jnp.mean(clearance(scene.target + radius * direction) > 0.0),
                2.0 * jnp.min(last))

    target_clearance, free, opening = jax.jit(jax.vmap(one))(scenes_)
    count = np.asarray(queries.scenes.obstacles.capsule_mask).sum(1) + np.asarray(
        queries.scenes.obstacles.sphere_mask).sum(1)
    return {"obstacles_per_scene": float(count.mean()), "target_clearance_m_mean": float(np.mean(target_clearance)),
            "target_clearance_m_median": float(np.median(target_clearance)),
            "free_share_of_ball": float(np.mean(free)), "ball_m": ball,
            "opening_m_median": float(np.median(opening)), "opening_m_p10": float(np.percentile(opening, 10))}


def table(out: dict) -> str:
    """The Markdown table of a result: one row per env, success per method (%), scene statistics."""
    methods = []
    for r in out["records"]:
        name = r["method"] + ("" if r["budget_s"] is None else f" {r['budget_s']:g} s")
        if name not in methods:
            methods.append(name)
    head = ["env", "certified", "step limit"] + methods + ["obstacles", "target clearance (m)", "free share of 10 cm ball",
                                             "opening (m)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for env, cert in out["certification"].items():
        rows = {r["method"] + ("" if r["budget_s"] is None else f" {r['budget_s']:g} s"): r
                for r in out["records"] if r["env"] == env}
        stats = out["scenes"][env]
        limit = rows.get("APF prior", {}).get("max_steps")  # the prior is the one method that steps
        cells = [env, f"{cert['kept']} / {cert['candidates']}", "-" if limit is None else str(limit)]
        cells += [f"{100 * rows[m]['success']:.1f} %" if m in rows else "-" for m in methods]
        cells += [f"{stats['obstacles_per_scene']:.1f}", f"{stats['target_clearance_m_median']:.3f}",
                  f"{100 * stats['free_share_of_ball']:.1f} %",
                  f"{stats['opening_m_median']:.3f}" if "opening_m_median" in stats else "-"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def keep_others(old: dict, new: dict, envs: list[str]) -> dict:
    """``new`` with the rows of ``old``'s envs that this run does not measure, if the
    settings are the same (else ``new`` alone)."""
    if old.get("settings") != new["settings"]:
        return new
    runs = old.get("runs") or [{"envs": list(old["certification"]), "device": old["device"],
                                "versions": old["versions"], "seconds": old.get("run_seconds")}]
    for run in runs:
        run["envs"] = [e for e in run["envs"] if e not in envs]
    new["runs"] = [run for run in runs if run["envs"]]
    new["records"] = [r for r in old["records"] if r["env"] not in envs]
    for key in ("certification", "scenes"):
        new[key] = {e: v for e, v in old[key].items() if e not in envs}
    return new


def make_record(env: str, method: str, budget: float | None, summary: dict, **extra) -> dict:
    """One record of the result: an env, a method at a budget, and what it scored."""
    return {"env": env, "method": method, "budget_s": budget, "success": summary["success_rate"],
            "queries": summary["queries"], "collision": summary["collision_rate"],
            "planning_time_s": summary.get("planning_time_s"), **extra}


def prior_record(env: str, queries: ev.Queries) -> dict:
    """The APF prior followed alone, with the step limit it ran under."""
    summary = ev.evaluate(ev.apf_planner(env), env, queries).summary
    return make_record(env, "APF prior", None, summary, max_steps=ev.query_env(queries).config.max_steps)


def prior_again(path: Path, envs: list[str]) -> int:
    """The APF prior's rows of ``envs`` measured again on the certified sets ``path`` records."""
    if not path.exists():
        raise SystemExit(f"--prior-only: no result at {path}")
    out = json.loads(path.read_text())
    missing = [e for e in envs if e not in out["certification"]]
    if missing:
        raise SystemExit(f"--prior-only: {path.name} has no certified set of {missing}")
    mjx_picker.compile_cache_from_environment()
    start = time.perf_counter()
    this_run = {"envs": envs, "rows": ["APF prior"], "device": device_info(), "versions": versions(),
                "date": time.strftime("%Y-%m-%d")}
    out["runs"].append(this_run)
    for env in envs:
        kept = out["certification"][env]["kept_indices"]
        queries = ev.subset(ev.make_queries(env, out["certification"][env]["candidates"], seed=0), kept)
        records = out["records"]
        at = next(i for i, r in enumerate(records) if r["env"] == env and r["method"] == "APF prior")
        records[at] = prior_record(env, queries)
        print(f"[{env}] APF prior at {records[at]['max_steps']} steps: success {records[at]['success']:.3f}",
              flush=True)
        this_run["seconds"] = time.perf_counter() - start
        write_result(path, out, table(out))
    print(table(out))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default=",".join(ENVS))
    parser.add_argument("--queries", type=int, default=512, help="candidate queries per env")
    parser.add_argument("--certify-s", type=float, default=10.0, help="RRT-Connect budget of the certificate")
    parser.add_argument("--budgets", default="0.1,1,10", help="RRT-Connect budgets (s)")
    parser.add_argument("--rrt-budget", type=float, default=1.0)
    parser.add_argument("--ball", type=float, default=0.1, help="radius (m) of the ball around the target")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--table-only", action="store_true", help="rewrite the table from the JSON")
    parser.add_argument("--fresh", action="store_true", help="drop the other envs of an existing result")
    parser.add_argument("--prior-only", action="store_true",
                        help="measure the APF prior again on the certified sets the JSON records")
    args = parser.parse_args(argv)
    path = args.out / "scene_difficulty.json"
    if args.table_only:
        path.with_suffix(".md").write_text(table(json.loads(path.read_text())))
        return 0
    if args.prior_only:
        return prior_again(path, [e for e in args.envs.split(",") if e])
    if not planners.available():
        raise SystemExit(planners.MISSING)
    mjx_picker.compile_cache_from_environment()
    args.out.mkdir(parents=True, exist_ok=True)
    budgets = [float(b) for b in args.budgets.split(",") if b]
    envs = [e for e in args.envs.split(",") if e]
    this_run = {"envs": envs, "device": device_info(), "versions": versions(), "date": time.strftime("%Y-%m-%d")}
    out = {"benchmark": "scene_difficulty", "device": this_run["device"], "versions": this_run["versions"],
           "settings": {"queries": args.queries, "certify_s": args.certify_s, "budgets": budgets,
                        "rrt_budget": args.rrt_budget, "resolution": 0.05, "query_seed": 0},
           "records": [], "certification": {}, "scenes": {}, "runs": []}
    if path.exists() and not args.fresh:
        out = keep_others(json.loads(path.read_text()), out, envs)
    out["runs"].append(this_run)
    start = time.perf_counter()
    for env in envs:
        candidates = ev.make_queries(env, args.queries, seed=0)
        cert = planners.certify_queries(candidates, args.certify_s)
        queries = cert.queries
        out["certification"][env] = {"candidates": cert.candidates, "kept": len(cert.kept),
                                     "fraction": cert.fraction, "time_limit_s": cert.time_limit_s,
                                     "kept_indices": [int(i) for i in cert.kept]}
        print(f"[{env}] certified {len(cert.kept)} of {cert.candidates} queries ({100 * cert.fraction:.1f} %)",
              flush=True)
        out["scenes"][env] = scene_statistics(queries, args.ball)

        def record(entry):
            out["records"].append(entry)
            budget = entry["budget_s"]
            print(f"  {entry['method']:>14s} {'' if budget is None else f'{budget:g} s':>6s}: success "
                  f"{entry['success']:.3f}", flush=True)

        record(prior_record(env, queries))
        record(make_record(env, "straight line", None, ev.straight_line(queries).summary))
        for budget in budgets:
            raw, _ = planners.evaluate_planner(queries, planners.PlannerConfig("rrt_connect", time_limit_s=budget))
            record(make_record(env, "RRT-Connect", budget, raw.summary))
        raw, _ = planners.evaluate_planner(queries, planners.PlannerConfig("rrt", time_limit_s=args.rrt_budget))
        record(make_record(env, "RRT", args.rrt_budget, raw.summary))
        this_run["seconds"] = time.perf_counter() - start
        write_result(path, out, table(out))
    print(table(out))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
