"""Producing cells: training and evaluating the learners, planning with OMPL, the APF prior.

A unit of work is ``(env, kind, name)``: ``("citrus_a", "learn", "sac")``,
``("citrus_a", "residual", "sac")`` (a learner's row in residual mode beside a paper-mode
table), ``("citrus_a", "plan", "rrt")``, ``("citrus_a", "ablation", "apf off")``,
``("citrus_a", "apf", "")``. Each writes its own cells; ``jobs > 1`` splits the units
over worker processes (``python -m mjx_picker.reproduce``) that share the device.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from mjx_picker import evaluate as ev
from mjx_picker import planners
from mjx_picker._validate import ConfigError
from mjx_picker.reproduce.cells import Cells
from mjx_picker.reproduce.spec import ABLATION, ABLATION_PAPER_RUN, METHOD_NAMES, ReproduceConfig, residual_method
from mjx_picker.training import preset, train, train_many


def _device() -> str:
    from mjx_picker.bench import device_info
    return device_info()["device_kind"]


def make_cell(result: ev.EvalResult, seed, curve=None, extra=None) -> dict:
    """A cell: one method's evaluation on one query set (per-query values kept)."""
    return {"env": result.env, "method": result.method, "seed": seed, "device": _device(), "summary": result.summary,
            "per_query": {k: np.asarray(v).tolist() for k, v in result.per_query.items()},
            "curve": curve, **(extra or {})}


def train_config(cfg: ReproduceConfig, algorithm: str, env: str, env_overrides: Mapping | None = None):
    """The training config of one learner cell (the preset, resized by ``cfg``)."""
    overrides = dict(cfg.train_overrides)
    for name in ("total_steps", "num_envs", "eval_interval"):
        if getattr(cfg, name) is not None:
            overrides[name] = getattr(cfg, name)
    train_env = f"{env}_discrete" if algorithm == "dqn" else env
    if env_overrides is None:
        return preset(algorithm, train_env, cfg.mode, **overrides)
    # An ablation variant: exactly these env overrides on the paper-mode learner (the
    # actor at normal scale), labelled as a custom config (mode None).
    config = preset(algorithm, train_env, "paper", **overrides)
    return dataclasses.replace(config, env_overrides=dict(env_overrides), mode=None)


def residual_config(cfg: ReproduceConfig) -> ReproduceConfig:
    """``cfg`` for the learners' rows in residual mode (``cfg.residual_algorithms``)."""
    return dataclasses.replace(cfg, mode="residual", residual_algorithms=())


def table_run(cfg: ReproduceConfig, kind: str, algorithm: str) -> tuple[ReproduceConfig, str]:
    """The config and row name of one of the table's learner runs: kind ``"learn"`` (the
    table's mode, row ``"SAC"``) or ``"residual"`` (row ``"SAC (residual)"``)."""
    if kind == "residual":
        return residual_config(cfg), residual_method(algorithm)
    return cfg, METHOD_NAMES[algorithm]


def ablation_runs(cfg: ReproduceConfig) -> dict[str, tuple[str, ReproduceConfig, str, Mapping | None]]:
    """Each APF ablation variant's run: ``variant -> (unit kind, config, method, env
    overrides)``. A variant that is one of the table's runs names it (kind ``"learn"``, or
    ``"residual"`` for the residual-mode run beside a paper-mode table) and is shared with
    it; the others are runs of their own (kind ``"ablation"``)."""
    alg = cfg.ablation_algorithm
    out = {}
    for variant, overrides in ABLATION.items():
        if overrides is None:  # the residual-mode run: the table's own in residual mode
            kind = "learn" if cfg.mode == "residual" else "residual"
        elif cfg.mode == "paper" and variant == ABLATION_PAPER_RUN:
            kind = "learn"
        else:
            out[variant] = ("ablation", cfg, f"{METHOD_NAMES[alg]} {variant}", overrides)
            continue
        out[variant] = (kind, *table_run(cfg, kind, alg), None)
    return out


def _refuse_missing(cfg: ReproduceConfig, cells: Cells, what: str) -> None:
    if cfg.analysis_only:
        raise ConfigError(f"analysis only: {cells.dir} lacks {what}; run without --analysis-only to make it")


def learn(cfg: ReproduceConfig, cells: Cells, env: str, algorithm: str, method: str,
          env_overrides: Mapping | None, log: Callable[[str], None]) -> list[dict]:
    """Trains and evaluates the missing seeds of one (env, method); returns all its cells.

    Finished cells are checked against this run's training config and query count
    (``Cells.checked``); with ``cfg.analysis_only`` a missing seed is an error.
    """
    seeds = list(range(cfg.seeds))
    config = train_config(cfg, algorithm, env, env_overrides)
    expected = config.to_dict()
    if cfg.analysis_only:
        # Nothing is trained: the seeds of one row must agree with each other, not with
        # today's presets (a table made before the presets changed stays rebuildable).
        found = [c for c in (cells.get(env, method, s) for s in seeds) if c is not None and c.get("config")]
        expected = found[0]["config"] if found else expected
    missing = [s for s in seeds if cells.checked(env, method, s, cfg.queries, config=expected) is None]
    if missing:
        _refuse_missing(cfg, cells, f"{env} / {method} seeds {missing}")
        queries = cells.queries(env, cfg.queries)
        log(f"[{env} / {method}] training seeds {missing}: {config.num_envs} envs, {config.total_steps} steps")
        t0 = time.perf_counter()

        def progress(row):
            log(f"  [{env} / {method}] {row['env_steps']:>9d} steps {row['wall_time']:7.1f}s  "
                f"success {row['eval_success']:.3f}  collision {row['eval_collision']:.3f}")
        results = (train_many(config, missing, progress_fn=progress) if len(missing) > 1
                   else [train(dataclasses.replace(config, seed=missing[0]), progress_fn=progress)])
        train_s = time.perf_counter() - t0
        for seed, r in zip(missing, results):
            planner = ev.planner_from_result(r, name=method)
            res = ev.evaluate(planner, env, queries)
            curve = [{"env_steps": int(m["env_steps"]), "eval_success": float(m["eval_success"]),
                      "eval_collision": float(m["eval_collision"]), "wall_time": float(m["wall_time"])}
                     for m in r.metrics]
            cells.put(env, method, seed, make_cell(res, seed, curve, {"config": expected,
                                                                       "train_seconds": train_s,
                                                                       "seeds_trained_together": missing}))
            log(f"  [{env} / {method}] seed {seed}: success {res.summary['success_rate']:.3f} on "
                f"{len(queries)} queries, path {res.summary['path_length_m']:.3f} m, "
                f"{res.summary['planning_time_s'] * 1e3:.3f} ms/query")
    return [cells.get(env, method, s) for s in seeds]


def plan(cfg: ReproduceConfig, cells: Cells, env: str, log) -> dict[str, list[dict]]:
    """The OMPL rows (raw and simplified) of every planner of ``cfg`` on ``env``'s queries."""
    out = {}
    for algorithm in cfg.planners:
        name = METHOD_NAMES[algorithm]
        names = (name, f"{name} (simplified)")
        settings = {"algorithm": algorithm, "time_limit_s": cfg.planner_time_limit_s, "stop_at_tolerance": True}
        if any(cells.checked(env, n, None, cfg.queries, planner=settings) is None for n in names):
            _refuse_missing(cfg, cells, f"{env} / {name}")
            queries = cells.queries(env, cfg.queries)
            log(f"[{env} / {name}] planning {len(queries)} queries (limit {cfg.planner_time_limit_s} s each)")
            results = planners.evaluate_planner(
                queries, planners.PlannerConfig(**settings),
                progress=lambda i, n: log(f"  [{env} / {name}] {i}/{n}") if i % 25 == 0 or i == n else None)
            for r in results:
                cells.put(env, r.method, None, make_cell(r, None, extra={"planner": settings}))
        for n in names[::-1]:  # the simplified path is the main classical row, the raw one the secondary
            out[n] = [cells.get(env, n)]
    return out


APF_PRIOR = "APF prior alone"


def apf_cell(cfg: ReproduceConfig, cells: Cells, env: str) -> dict:
    """The APF prior followed alone (no learning) on ``env``'s queries."""
    apf = cells.checked(env, APF_PRIOR, None, cfg.queries)
    if apf is None:
        _refuse_missing(cfg, cells, f"{env} / {APF_PRIOR}")
        queries = cells.queries(env, cfg.queries)
        apf = make_cell(ev.evaluate(ev.apf_planner(env), env, queries), None)
        cells.put(env, APF_PRIOR, None, apf)
    return apf


# ----- work units and worker processes ------------------------------------------------
_COST = {"learn": 2.0, "residual": 2.0, "plan": 1.0, "ablation": 2.0, "apf": 0.2}


def work_units(cfg: ReproduceConfig) -> list[tuple[str, str, str]]:
    """Every unit of work of ``cfg`` (paper A's or B's: B has no planners or ablation)."""
    units = [(env, "learn", a) for env in cfg.envs for a in cfg.algorithms]
    units += [(env, "residual", a) for env in cfg.envs for a in cfg.residual_algorithms]
    units += [(env, "plan", p) for env in cfg.envs for p in cfg.planners]
    units += [(env, "apf", "") for env in cfg.envs]  # every table shows the prior alone beside the learners
    if cfg.ablation:
        env = cfg.envs[0]
        for variant, (kind, _, _, _) in ablation_runs(cfg).items():
            unit = (env, kind, variant if kind == "ablation" else cfg.ablation_algorithm)
            if unit not in units:  # a table's run that the ablation shares is made once
                units.append(unit)
    return units


def unit_cost(unit) -> float:
    env, kind, name = unit
    return _COST[kind] * (2.0 if kind in ("learn", "residual") and name.startswith("lstm") else 1.0)


def split_units(units: Sequence[tuple[str, str, str]], jobs: int) -> list[list[tuple[str, str, str]]]:
    """Units over ``jobs`` workers, greedily by cost (longest first), so loads balance."""
    shares: list[list] = [[] for _ in range(jobs)]
    load = [0.0] * jobs
    for unit in sorted(units, key=unit_cost, reverse=True):
        i = int(np.argmin(load))
        shares[i].append(unit)
        load[i] += unit_cost(unit)
    return [s for s in shares if s]


def run_units(cfg: ReproduceConfig, cells: Cells, units: Sequence[tuple[str, str, str]],
              log: Callable[[str], None] = print) -> None:
    """Does the given units (finished cells are skipped)."""
    for env, kind, name in units:
        if kind in ("learn", "residual"):
            config, method = table_run(cfg, kind, name)
            learn(config, cells, env, name, method, None, log)
        elif kind == "plan":
            plan(dataclasses.replace(cfg, planners=(name,)), cells, env, log)
        elif kind == "ablation":
            _, config, method, overrides = ablation_runs(cfg)[name]
            learn(config, cells, env, cfg.ablation_algorithm, method, overrides, log)
        elif kind == "apf":
            apf_cell(cfg, cells, env)
        else:
            raise ConfigError(f"unknown work unit {kind!r}")


def run_workers(cfg: ReproduceConfig, cells: Cells, log: Callable[[str], None]) -> None:
    """Runs the missing units in ``cfg.jobs`` worker processes (each: ``python -m
    mjx_picker.reproduce``) and waits for all; a failed worker fails the run after the
    others finish (finished cells are kept, so a rerun picks up)."""
    import os
    import subprocess
    import sys

    for env in cfg.envs:  # written once, before the workers read them
        cells.queries(env, cfg.queries)
    shares = split_units(work_units(cfg), cfg.jobs)
    env_vars = dict(os.environ)
    env_vars.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")  # the workers share one device
    env_vars.setdefault("PYTHONUNBUFFERED", "1")
    procs = []
    for i, share in enumerate(shares):
        log(f"worker {i}: " + ", ".join(f"{e}/{n or k}" + (" (residual)" if k == "residual" else "")
                                          for e, k, n in share))
        spec = json.dumps({"config": cfg.to_json(), "cells": str(cells.dir), "units": share})
        procs.append(subprocess.Popen([sys.executable, "-m", "mjx_picker.reproduce", spec], env=env_vars))
    codes = [p.wait() for p in procs]
    bad = [i for i, c in enumerate(codes) if c != 0]
    if bad:
        raise RuntimeError(f"reproduction workers {bad} failed (exit codes {[codes[i] for i in bad]}); "
                           "finished cells are kept: rerun the same command to pick up")


def worker_main(spec_text: str) -> int:
    """A worker process: the units of its share (see ``run_workers``)."""
    spec = json.loads(spec_text)
    cfg = ReproduceConfig.from_json(spec["config"])
    run_units(cfg, Cells.of(Path(spec["cells"]), cfg), [tuple(u) for u in spec["units"]],
              lambda m: print(m, flush=True))
    return 0
