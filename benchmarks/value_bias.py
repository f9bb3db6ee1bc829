"""Benchmark: does a DDPG critic believe its own policy? Q against the return the policy realises.

For every cell ``algorithm:env:mode[:FIELD=VALUE;...]`` (as ``benchmarks/learning.py``;
DDPG and PER-DDPG, MLP: a deterministic policy, one critic or TD3's two) trains its seeds together
(``train_many``) and, for each seed, runs the final deterministic policy on the fixed
held-out queries. On every query's start observation ``s0`` it compares the critic's
``Q(s0, mu(s0))`` (with twin critics the first, the one the actor climbs) with the discounted return (the learner's ``gamma``) that the policy's
own path earns in the env (``evaluate.replay_returns``): the critic's bias, ``Q - G``,
over all queries and over the failed and the solved ones apart. Beside it: the training
curve of the batch mean of ``Q`` (the learner's ``q`` metric), the held-out success,
and how saturated the start actions are (fraction of joint commands at ``|a| > 0.99``).

A critic that overrates the policy where it fails (large positive bias on failures)
pushes the actor towards actions that only its error favours: the question this asks
of hindsight goals with DDPG, which lower its success where they raise SAC's.

Writes ``benchmarks/results/value_bias_<device>.json`` and its table (``.md``) after every
cell; ``--merge`` joins the records of several such files (runs of the same settings) into
one file and table (a cell that several files hold: the last file's record).

    python benchmarks/value_bias.py --cells ddpg:grid_ur10:paper,ddpg:grid_ur10:paper:her_ratio=0.5 --seeds 3
    python benchmarks/value_bias.py --tiny --cells ddpg:grid_ur10:paper --seeds 2   # CPU smoke run
    python benchmarks/value_bias.py --merge a.json b.json --out DIR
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from learning import RESULTS, cell_config, cell_label, parse_cell, percent, variant_overrides  # noqa: E402

from mjx_picker import evaluate as ev  # noqa: E402
from mjx_picker import stats  # noqa: E402
from mjx_picker.agents import base  # noqa: E402
from mjx_picker.bench import device_info, device_slug, versions, write_result  # noqa: E402
from mjx_picker.config_utils import parse_assignments  # noqa: E402
from mjx_picker.training import train_many  # noqa: E402

ALGORITHMS = ("ddpg", "per_ddpg")


def critic_values(config, env, agent_state, obs: jax.Array) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Q_1(obs, mu(obs)), min_j Q_j(obs, mu(obs)), mu(obs))`` of a DDPG learner state.

    ``Q_1`` is the critic the actor climbs; with ``twin_critics`` the targets take the
    minimum of the two (one critic: both are it)."""
    actor, critic, _, _ = base.actor_critic(env.action_size, config.learner, stochastic=False)
    first = jnp.ones((obs.shape[0],), bool)

    def one(params, o, action):
        _, feats = critic.apply(params, (), o, first, method="step")
        return critic.apply(params, feats, action, method="q")

    def values(state, o):
        _, a_feats = actor.apply(state.actor, (), o, first, method="step")
        action = actor.apply(state.actor, a_feats, method="head_out")
        critics = state.critic if config.learner.twin_critics else jax.tree.map(lambda x: x[None], state.critic)
        qs = jax.vmap(one, in_axes=(0, None, None))(critics, o, action)
        return qs[0], jnp.min(qs, axis=0), action
    q, q_min, action = jax.jit(values)(agent_state, obs)
    return np.asarray(q), np.asarray(q_min), np.asarray(action)


def measure(result, queries: ev.Queries) -> dict:
    """The seed's held-out success, its critic's bias at the start states and the start actions' saturation."""
    config = result.config
    planner = ev.planner_from_result(result)
    evaluated = ev.evaluate(planner, queries.env, queries, keep_paths=True, latency_queries=1)
    env = ev.query_env(queries, planner)
    scenes_ = jax.tree.map(jnp.asarray, queries.scenes)
    start_obs = jax.vmap(env.reset_to)(scenes_).obs
    q, q_min, action = critic_values(config, env, result.agent_state, start_obs)
    # The rollout's own waypoints: each one policy step apart, so the replay takes the policy's actions.
    replayed = ev.replay_returns(env, scenes_, evaluated.paths, gamma=config.learner.gamma)
    realised = replayed["return"]
    bias = q - realised
    solved = np.asarray(evaluated.per_query["success"], bool)

    def part(mask):
        return {"queries": int(mask.sum()),
                "q": float(q[mask].mean()) if mask.any() else None,
                "return": float(realised[mask].mean()) if mask.any() else None,
                "bias": float(bias[mask].mean()) if mask.any() else None}
    return {"seed": config.seed, "held_out_success": float(solved.mean()),
            "replay_success_agrees": float(np.mean(replayed["success"] == solved)),
            "q_min_of_critics": float(q_min.mean()),
            "all": part(np.ones_like(solved)), "failed": part(~solved), "solved": part(solved),
            "start_action_saturation": float(np.mean(np.abs(action) > 0.99)),
            "q_curve": {"env_steps": [int(m["env_steps"]) for m in result.metrics],
                        "q": [float(m.get("q", np.nan)) for m in result.metrics],
                        "eval_success": [float(m["eval_success"]) for m in result.metrics]}}


def prior_record(env: str, queries: ev.Queries, gamma: float) -> dict:
    """The APF prior followed alone on the same queries: its success and the return its paths earn."""
    evaluated = ev.evaluate(ev.apf_planner(env), env, queries, keep_paths=True, latency_queries=1)
    scenes_ = jax.tree.map(jnp.asarray, queries.scenes)
    replayed = ev.replay_returns(ev.query_env(queries), scenes_, evaluated.paths, gamma=gamma)
    return {"algorithm": "apf_prior", "env": env, "mode": None, "variant": None, "seeds": [],
            "held_out_success": float(np.mean(evaluated.per_query["success"])),
            "realised_return": float(np.mean(replayed["return"])), "gamma": gamma}


def _num(x) -> str:
    return "-" if x is None else f"{x:.2f}"


def table(records: list[dict]) -> str:
    """One row per cell: success, the critic's Q at the start, the realised return, the bias, per seed."""
    head = ("| cell | held-out success: mean [seed CI] (per seed) | Q(s0, mu(s0)) | realised return G | bias Q - G: all "
            "(per seed) | bias: failed / solved queries | start actions at the bound |")
    rows = [head, "|" + "---|" * 7]
    for r in records:
        if r["algorithm"] == "apf_prior":
            rows.append(f"| APF prior alone, {r['env']} | {percent(r['held_out_success'], ' %')} | - | "
                        f"{r['realised_return']:.2f} | - | - | - |")
            continue
        per = " / ".join(percent(x) for x in r["held_out_success_per_seed"])
        q = float(np.mean([run["all"]["q"] for run in r["runs"]]))
        g = float(np.mean([run["all"]["return"] for run in r["runs"]]))
        bias = " / ".join(f"{x:.1f}" for x in r["bias_all_per_seed"])
        ci = stats.seed_interval(r["held_out_success_per_seed"], bounds=(0.0, 1.0))
        rows.append(f"| {cell_label(r)} | {percent(r['held_out_success'], ' %')} "
                    f"[{percent(ci.low)}, {percent(ci.high)}] ({per}) | "
                    f"{q:.2f} | {g:.2f} | "
                    f"{_num(r['bias_all'])} ({bias}) | {_num(r['bias_failed'])} / {_num(r['bias_solved'])} | "
                    f"{percent(r['start_action_saturation'], ' %')} |")
    return "\n".join(rows) + "\n\n" + hindsight_table(records)


def _settings(r: dict) -> tuple:
    """A record's cell with its variant as sorted (field, value) pairs, ``her_ratio`` apart."""
    fields = variant_overrides(r.get("variant"))
    her = fields.pop("her_ratio", 0.0)
    return (r["algorithm"], r["env"], r["mode"], tuple(sorted((k, repr(v)) for k, v in fields.items()))), her


def hindsight_table(records: list[dict]) -> str:
    """What hindsight goals change, cell by cell: each record with ``her_ratio`` against the
    record of the same settings without it; differences of seed means, Welch intervals
    over the seeds (``stats.seed_difference``)."""
    rows = ["| settings | her_ratio | success: with - without [seed CI] | bias: with - without [seed CI] | seeds |",
            "|---|---|---|---|---|"]
    learners = [(r, *_settings(r)) for r in records if r["algorithm"] != "apf_prior"]
    plain = {key: r for r, key, her in learners if not her}
    for r, key, her in learners:
        if not her or key not in plain:
            continue
        base_ = plain[key]
        d = stats.seed_difference(r["held_out_success_per_seed"], base_["held_out_success_per_seed"])
        b = stats.seed_difference(r["bias_all_per_seed"], base_["bias_all_per_seed"])
        settings = ", ".join(f"{k}={v}" for k, v in key[3]) or "plain"
        rows.append(f"| {key[0]} {key[1]} {key[2]}, {settings} | {her} | {100 * d.mean:+.1f} points "
                    f"[{100 * d.low:+.1f}, {100 * d.high:+.1f}] | {b.mean:+.2f} [{b.low:+.2f}, {b.high:+.2f}] | "
                    f"{len(r['seeds'])} / {len(base_['seeds'])} |")
    return "\n".join(rows) + "\n"


def merge(paths: list[Path], out_dir: Path) -> Path:
    """The records of several result files of this benchmark in one file (each keeps its run's facts)."""
    files = [json.loads(Path(p).read_text()) for p in paths]
    devices = {json.dumps(f["device"], sort_keys=True) for f in files}
    if len(devices) != 1 or len({f["queries"] for f in files}) != 1 or any(f["tiny"] for f in files):
        raise SystemExit("--merge: the files must come from one device, with the same queries, not --tiny")
    cells = {}  # a later file's record of a cell replaces an earlier one's (e.g. more seeds), in its place
    for i, f in enumerate(files):
        for r in f["records"]:
            if r["algorithm"] != "apf_prior":
                cells[(r["algorithm"], r["env"], r["mode"], r.get("variant"))] = dict(r, run=i)
    records = list(cells.values())
    gamma = records[0]["config"]["learner"]["gamma"]
    priors = [prior_record(env, ev.make_queries(env, files[0]["queries"], seed=0), gamma)
              for env in dict.fromkeys(r["env"] for r in records)]
    records = priors + records
    out = {"benchmark": "value_bias", "device": files[0]["device"], "tiny": False, "queries": files[0]["queries"],
           "runs": [{"run": i, "versions": f["versions"], "run_seconds": f.get("run_seconds"),
                     "cells": [[r["algorithm"], r["env"], r["mode"], r.get("variant")] for r in f["records"]
                               if r["algorithm"] != "apf_prior"]}
                    for i, f in enumerate(files)], "records": records}
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"value_bias_{device_slug(files[0]['device'])}.json"
    write_result(path, out, table(records))
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cells", default="ddpg:grid_ur10:paper,ddpg:grid_ur10:paper:her_ratio=0.5")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--queries", type=int, default=200, help="fixed planning queries per env")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="TrainConfig override for every cell")
    parser.add_argument("--tiny", action="store_true", help="CPU smoke run at tiny sizes")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--merge", type=Path, nargs="+", default=None, metavar="JSON",
                        help="join these result files into one (and its table) in --out; trains nothing")
    args = parser.parse_args(argv)
    if args.merge:
        print(f"wrote {merge(args.merge, args.out)}")
        return 0
    mjx_picker.compile_cache_from_environment()
    if args.seeds < 1:
        raise SystemExit(f"--seeds must be >= 1, got {args.seeds}")
    cells = [parse_cell(c) for c in args.cells.split(",") if c]
    for algorithm, *_ in cells:
        if algorithm not in ALGORITHMS:
            raise SystemExit(f"--cells: the critic's bias is measured for {ALGORITHMS} (one critic, a "
                             f"deterministic policy), got {algorithm!r}")
    overrides = parse_assignments(args.set)
    configs = [cell_config(a, e, m, {**overrides, **variant_overrides(v)}, args.tiny) for a, e, m, v in cells]
    for config in configs:
        if config.learner.lstm_size:
            raise SystemExit("--cells: MLP learners only (an LSTM critic's value depends on its carry)")
    info = device_info()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"value_bias_{device_slug(info)}{'_tiny' if args.tiny else ''}.json"
    start = time.perf_counter()
    records: list[dict] = []
    out = {"benchmark": "value_bias", "device": info, "versions": versions(), "tiny": args.tiny,
           "queries": args.queries, "records": records}
    queries = {env: ev.make_queries(env, args.queries, seed=0) for env in dict.fromkeys(e for _, e, _, _ in cells)}
    for env in queries:  # beside the learners, on the same queries: the prior followed alone
        records.append(prior_record(env, queries[env], configs[0].learner.gamma))
        print(f"[{env}] APF prior alone: success {records[-1]['held_out_success']:.3f}, "
              f"return {records[-1]['realised_return']:.2f}", flush=True)
    for (algorithm, env, mode, variant), config in zip(cells, configs):
        t0 = time.perf_counter()
        results = train_many(config, list(range(args.seeds)), progress_fn=lambda row: None)
        runs = [measure(r, queries[env]) for r in results]
        rec = {"algorithm": algorithm, "env": env, "mode": mode, "variant": variant,
               "seeds": [r["seed"] for r in runs], "wall_seconds": time.perf_counter() - t0,
               "config": config.to_dict(), "runs": runs}
        for key in ("held_out_success", "start_action_saturation"):
            rec[f"{key}_per_seed"] = [r[key] for r in runs]
            rec[key] = float(np.mean(rec[f"{key}_per_seed"]))
        for part in ("all", "failed", "solved"):
            vals = [r[part]["bias"] for r in runs if r[part]["bias"] is not None]
            rec[f"bias_{part}_per_seed"] = vals
            rec[f"bias_{part}"] = float(np.mean(vals)) if vals else None
        records.append(rec)
        out["run_seconds"] = time.perf_counter() - start
        write_result(path, out, table(records))
        print(f"[{algorithm}:{env}:{mode}{':' + variant if variant else ''}] {len(runs)} seeds in "
              f"{rec['wall_seconds']:.0f} s", flush=True)
    print(table(records))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
