"""Benchmark: how many policy steps the certified queries need, against the episode's limit.

A policy moves each joint by at most ``max_joint_step`` per step and has ``max_steps``
steps; a query whose every free path needs more can't be solved by any policy, however
well it learns. For each env, on certified queries (a collision-free RRT-Connect path
known for each, ``planners.certify_queries``; the committed sets in
``benchmarks/results/certified`` where they exist, else certified here), the steps needed
up to the first pose within the goal tolerance (``evaluate.horizon_steps``):

- ``straight``: along the straight joint-space line to the goal configuration, obstacles
  ignored (what no free path to that configuration can beat);
- ``certificate``: along the certified RRT-Connect path as planned;
- ``shortcut``: along its greedy shortcut (``evaluate.shortcut``; free, so an upper bound of
  the fewest steps a free path needs);

the share of queries each fits within ``max_steps``, and the APF prior's success at
``max_steps`` and at ``--long`` times it (does the controller fail for want of steps, or
stuck in a local minimum?).

And what the env's reward (paper mode: APF shaping, no prior in the action) makes of
these fixed plans (``evaluate.replay_returns``, gamma ``--gamma``): the discounted return
of the shortcut path against that of the APF prior's own path on the same query. Where the
known way in scores higher, a learner that finds it is paid for it, and what stands in
its way is finding it (exploration); where the prior's stop scores higher, the reward
itself prefers the trap. A third table: the share of queries where the shortcut path
returns more than both the prior's path and standing still, with the repulsion and the
success bonus scaled (``what_if``; the returns are linear in the terms' weights).

Writes ``benchmarks/results/horizon_<device>.json`` and ``.md`` after every env; an
existing result of the same settings keeps the records of the envs this run does not
measure (``--fresh`` starts over).

    python benchmarks/horizon.py                                      # every env, 200 candidates
    python benchmarks/horizon.py --envs citrus_dense --queries 200
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import mjx_picker  # first: sets the CPU XLA flag before jax starts
import numpy as np

from mjx_picker import evaluate as ev
from mjx_picker import planners
from mjx_picker.bench import device_info, device_slug, versions, write_result

RESULTS = Path(__file__).resolve().parent / "results"
CERTIFIED = RESULTS / "certified"
ENVS = ("citrus_a", "citrus_b", "citrus_c", "grid_ur10", "citrus_dense", "grid_ur10_dense")
KINDS = ("straight", "certificate", "shortcut")


def certified(env: str, num: int, folder: Path, time_limit_s: float) -> tuple[planners.CertifiedQueries, str]:
    """The committed certified set of ``env`` if ``folder`` holds one of these settings, else
    one certified here (kept in memory)."""
    path = folder / planners.certified_name(env, num)
    if planners.certified_differences(path, env, num, time_limit_s=time_limit_s) == []:
        return planners.load_certified(str(path)), path.name
    return planners.certify_queries(ev.make_queries(env, num, seed=0), time_limit_s), "certified in this run"


def spread(values: np.ndarray) -> dict:
    v = np.asarray(values, np.float64)
    return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)), "max": float(v.max()),
            "mean": float(v.mean())}


def measure(env: str, cert: planners.CertifiedQueries, long: float, gamma: float) -> dict:
    queries = cert.queries
    max_steps = ev.query_env(queries).config.max_steps
    got = ev.horizon_steps(queries, cert.paths)
    steps = {"straight": got["straight"], "certificate": got["path"], "shortcut": got["shortcut"]}
    longer = int(round(long * max_steps))
    apf, prior_paths = {}, None
    for limit in (max_steps, longer):
        q = dataclasses.replace(queries, env_overrides={**queries.env_overrides, "max_steps": limit})
        result = ev.evaluate(ev.apf_planner(env), env, q, latency_queries=1, keep_paths=limit == max_steps)
        apf[str(limit)] = result.summary["success_rate"]
        prior_paths = prior_paths or result.paths
    paper_env = ev.query_env(queries)
    solution = ev.replay_returns(paper_env, queries.scenes, got["shortcut_paths"], gamma)
    prior = ev.replay_returns(paper_env, queries.scenes, prior_paths, gamma)
    still = ev.replay_returns(paper_env, queries.scenes, [np.repeat(np.asarray(q0)[None], max_steps + 1, axis=0)
                                                          for q0 in np.asarray(queries.scenes.start_q)], gamma)
    terms = [k.removeprefix("return_") for k in solution if k.startswith("return_")]
    returns = {"gamma": gamma, "reward_apf": paper_env.config.reward.apf,
               "shortcut": spread(solution["return"]), "apf_prior": spread(prior["return"]),
               "standing_still": spread(still["return"]),
               "terms": {name: {k: float(np.mean(r[f"return_{k}"])) for k in terms}
                         for name, r in (("shortcut", solution), ("apf_prior", prior), ("standing_still", still))},
               "shortcut_above_prior": float(np.mean(solution["return"] > prior["return"])),
               "shortcut_above_standing_still": float(np.mean(solution["return"] > still["return"])),
               "shortcut_replayed_success": float(np.mean(solution["success"])),
               "apf_prior_replayed_success": float(np.mean(prior["success"])),
               "shortcut_total_reward": spread(solution["total_reward"]),
               "apf_prior_total_reward": spread(prior["total_reward"])}
    return {"env": env, "queries": len(queries), "candidates": cert.candidates, "max_steps": max_steps,
            "max_joint_step": ev.query_env(queries).config.max_joint_step,
            "steps": {k: spread(v) for k, v in steps.items()},
            "within_max_steps": {k: float(np.mean(v <= max_steps)) for k, v in steps.items()},
            "shortcut_free": float(np.mean(got["shortcut_free"])),
            "apf_prior_success": apf, "returns": returns,
            "per_query": {**{k: v.astype(int).tolist() for k, v in steps.items()},
                          "return_shortcut": solution["return"].tolist(), "return_apf_prior": prior["return"].tolist(),
                          "return_standing_still": still["return"].tolist(),
                          "return_terms": {name: {k: np.round(r[f"return_{k}"], 5).tolist() for k in terms}
                                           for name, r in (("shortcut", solution), ("apf_prior", prior),
                                                           ("standing_still", still))}}}


REPULSION_SCALES = (1.0, 0.5, 0.2, 0.1)
SUCCESS_SCALES = (1.0, 2.0)


def what_if(terms: dict) -> dict:
    """The share of queries whose shortcut path returns more than both the prior's path and
    standing still, with the repulsion and success terms scaled (the returns are linear in
    the terms' weights, so the same replays answer for other weights): ``"rep x suc"``."""
    def ret(name, rep, suc):
        t = {k: np.asarray(v) for k, v in terms[name].items()}
        return sum(t[k] * (rep if k == "repulsion" else suc if k == "success" else 1.0) for k in t)
    out = {}
    for rep in REPULSION_SCALES:
        for suc in SUCCESS_SCALES:
            other = np.maximum(ret("apf_prior", rep, suc), ret("standing_still", rep, suc))
            out[f"{rep:g} x {suc:g}"] = float(np.mean(ret("shortcut", rep, suc) > other))
    return out


def table(out: dict) -> str:
    lines = ["| env | queries | max steps | steps, straight (median / p90 / max) | steps, certificate | "
             "steps, shortcut | within max steps: straight / shortcut | APF prior at max steps / longer |",
             "|---|---|---|---|---|---|---|---|"]
    for r in out["records"]:
        s, w = r["steps"], r["within_max_steps"]
        cell = lambda k: f"{s[k]['median']:.0f} / {s[k]['p90']:.0f} / {s[k]['max']:.0f}"  # noqa: E731
        apf = " / ".join(f"{100 * v:.1f} % ({k})" for k, v in r["apf_prior_success"].items())
        lines.append(f"| {r['env']} | {r['queries']} / {r['candidates']} | {r['max_steps']} | {cell('straight')} | "
                     f"{cell('certificate')} | {cell('shortcut')} | {100 * w['straight']:.1f} % / "
                     f"{100 * w['shortcut']:.1f} % | {apf} |")
    lines += ["", "| env | return (median): shortcut path / APF prior / standing still | shortcut above: prior / "
              "standing still | shortcut's return by term (mean): progress / repulsion / success / action | "
              "replayed success: shortcut / prior |", "|---|---|---|---|---|"]
    for r in out["records"]:
        g = r["returns"]
        t = g["terms"]["shortcut"]
        lines.append(f"| {r['env']} | {g['shortcut']['median']:.1f} / {g['apf_prior']['median']:.1f} / "
                     f"{g['standing_still']['median']:.1f} | {100 * g['shortcut_above_prior']:.1f} % / "
                     f"{100 * g['shortcut_above_standing_still']:.1f} % | {t['progress']:.1f} / "
                     f"{t['repulsion']:.1f} / {t['success']:.1f} / {t['action_cost']:.2f} | "
                     f"{100 * g['shortcut_replayed_success']:.1f} % / {100 * g['apf_prior_replayed_success']:.1f} % |")
    keys = [f"{rep:g} x {suc:g}" for rep in REPULSION_SCALES for suc in SUCCESS_SCALES]
    lines += ["", "| env | " + " | ".join(f"repulsion x{k.split(' x ')[0]}, success x{k.split(' x ')[1]}"
                                             for k in keys) + " |", "|---|" + "---|" * len(keys)]
    for r in out["records"]:
        w = what_if(r["per_query"]["return_terms"])
        lines.append(f"| {r['env']} | " + " | ".join(f"{100 * w[k]:.1f} %" for k in keys) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default=",".join(ENVS))
    parser.add_argument("--queries", type=int, default=200, help="candidate queries per env")
    parser.add_argument("--certify-s", type=float, default=10.0, help="RRT-Connect budget of a certificate")
    parser.add_argument("--long", type=float, default=2.0, help="the APF prior's second step limit, x max_steps")
    parser.add_argument("--gamma", type=float, default=0.99, help="discount of the replayed returns (the learners')")
    parser.add_argument("--certified", type=Path, default=CERTIFIED, help="folder of committed certified sets")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--fresh", action="store_true", help="drop the other envs of an existing result")
    parser.add_argument("--table-only", action="store_true", help="rewrite the tables from the JSON")
    args = parser.parse_args(argv)
    if args.queries < 1 or args.long <= 0:
        raise SystemExit("--queries must be >= 1 and --long > 0")
    info = device_info()
    path = args.out / f"horizon_{device_slug(info)}.json"
    if args.table_only:
        path.with_suffix(".md").write_text(table(json.loads(path.read_text())))
        return 0
    if not planners.available():
        raise SystemExit(planners.MISSING)
    mjx_picker.compile_cache_from_environment()
    args.out.mkdir(parents=True, exist_ok=True)
    out = {"benchmark": "horizon", "device": info, "versions": versions(),
           "settings": {"queries": args.queries, "certify_s": args.certify_s, "long": args.long, "gamma": args.gamma,
                        "query_seed": 0},
           "records": []}
    envs = [e for e in args.envs.split(",") if e]
    if path.exists() and not args.fresh:
        old = json.loads(path.read_text())
        if old.get("settings") == out["settings"]:
            out["records"] = [r for r in old["records"] if r["env"] not in envs]
    for env in envs:
        t0 = time.perf_counter()
        cert, source = certified(env, args.queries, args.certified, args.certify_s)
        record = measure(env, cert, args.long, args.gamma)
        record.update(certified_set=source, seconds=time.perf_counter() - t0, date=time.strftime("%Y-%m-%d"))
        out["records"].append(record)
        out["records"].sort(key=lambda r: ENVS.index(r["env"]) if r["env"] in ENVS else len(ENVS))
        s, w = record["steps"]["shortcut"], record["within_max_steps"]
        print(f"[{env}] {record['queries']} queries: shortcut steps median {s['median']:.0f} p90 {s['p90']:.0f} "
              f"max {s['max']:.0f} (limit {record['max_steps']}); within the limit: straight "
              f"{100 * w['straight']:.1f} %, shortcut {100 * w['shortcut']:.1f} %; APF prior "
              f"{record['apf_prior_success']} ({record['seconds']:.0f} s)", flush=True)
        write_result(path, out, table(out))
    print(table(out))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
