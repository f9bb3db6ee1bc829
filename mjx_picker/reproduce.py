"""One-command reproduction of both papers' comparisons (``benchmarks/reproduce_paper_*.py``).

Paper A (citrus picking): LSTM-SAC, LSTM-DDPG, SAC and DDPG trained on citrus A, B, C
over several seeds (one ``train_many`` per (env, algorithm): the seeds are vmapped),
then evaluated with RRT and RRT-Connect (OMPL) on the *same* saved queries; the table
sits beside the paper's Table 2. Also: convergence (env steps until evaluation success
first reaches 90 % of its plateau, LSTM vs MLP) and the APF ablation.

Paper B (UR10 live working): PER-DDPG vs DDPG vs DQN on ``grid_ur10``: steps to
converge, success, offset cost (final end-effector distance to the target), path length.

Every finished (env, method, seed) cell is written to ``<out>/<name>_cells/`` as JSON at
once; a rerun skips finished cells, so an interrupted run picks up where it stopped.
The query sets are saved there too (``queries_<env>.npz``) and reused.

The plateau is the mean evaluation success over the last quarter of the run (at least
one evaluation); convergence is the first evaluation at or above 90 % of it [reconstruction].
"""

from __future__ import annotations

import csv
import dataclasses
import json
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_picker import evaluate as ev
from mjx_picker import planners
from mjx_picker._validate import ConfigError, check_int_range, check_range
from mjx_picker.train import preset, train, train_many

DISPLAY = {"lstm_sac": "LSTM-SAC", "lstm_ddpg": "LSTM-DDPG", "sac": "SAC", "ddpg": "DDPG", "dqn": "DQN",
           "per_ddpg": "PER-DDPG"}
PAPER_A_ENVS = {"citrus_a": "A", "citrus_b": "B", "citrus_c": "C"}
PAPER_A_ALGORITHMS = ("lstm_sac", "lstm_ddpg", "sac", "ddpg")
PAPER_B_ALGORITHMS = ("per_ddpg", "ddpg", "dqn")
LSTM_PAIRS = (("lstm_sac", "sac"), ("lstm_ddpg", "ddpg"))
# APF ablation variants: name -> env overrides of the training run (None: the preset,
# i.e. the table's own run, shared with it).
ABLATION = {
    "apf off": {"observe_prior": False, "reward": {"apf": "off"}},
    "apf reward": {"observe_prior": False, "reward": {"apf": "reward"}},
    "apf reward, prior observed": {"observe_prior": True, "reward": {"apf": "reward"}},
    "apf reward, prior observed and added to the action (preset)": None,
}
PAPER_DATA = Path(__file__).resolve().parent / "data"


def paper_a_table() -> dict[tuple[str, str], dict[str, float]]:
    """Paper A's Table 2 as ``{(env letter, method): {t, l, success}}``."""
    out = {}
    with open(PAPER_DATA / "paper_a_table2.csv") as f:
        for row in csv.DictReader(f):
            out[(row["env"], row["algorithm"])] = {"planning_time_s": float(row["planning_time_s"]),
                                                   "path_length_m": float(row["path_length_m"]),
                                                   "success_rate": float(row["success_rate_pct"]) / 100}
    return out


@dataclasses.dataclass(frozen=True)
class ReproduceConfig:
    """One reproduction run.

    Attributes:
      envs: environments (paper A: citrus_a/b/c; paper B: grid_ur10).
      algorithms: learners to train (``per_ddpg`` = DDPG + prioritised replay).
      seeds: seeds per (env, algorithm), vmapped in one run.
      total_steps: env steps per run (None: the preset's).
      num_envs: parallel envs per run (None: the preset's).
      eval_interval: env steps between evaluations (None: the preset's).
      queries: planning queries per env (same set for every method).
      planners: OMPL baselines ("rrt", "rrt_connect"); empty to skip.
      planner_time_limit_s: OMPL's budget per query.
      ablation: run the APF ablation on the first env.
      ablation_algorithm: the learner of the ablation.
      train_overrides: further TrainConfig overrides for every run.
      quick: a smoke run (marked so in every output).
      jobs: worker processes sharing the device; each takes a share of the (env, method)
        cells. Compilation is single-threaded and dominates a run on a GPU, so a few
        workers overlap it (1: everything in this process).
    """

    envs: tuple[str, ...] = tuple(PAPER_A_ENVS)
    algorithms: tuple[str, ...] = PAPER_A_ALGORITHMS
    seeds: int = 3
    total_steps: int | None = None
    num_envs: int | None = None
    eval_interval: int | None = None
    queries: int = 200
    planners: tuple[str, ...] = ("rrt_connect", "rrt")
    planner_time_limit_s: float = 10.0
    ablation: bool = True
    ablation_algorithm: str = "sac"
    train_overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    quick: bool = False
    jobs: int = 1

    def __post_init__(self):
        check_int_range("seeds", self.seeds, 1, 64)
        check_int_range("jobs", self.jobs, 1, 64)
        check_int_range("queries", self.queries, 1, 100_000)
        check_range("planner_time_limit_s", self.planner_time_limit_s, 0.0, 3600.0, low_inclusive=False)
        if not self.envs:
            raise ConfigError("envs must list at least one environment")
        for p in self.planners:
            if p not in planners.ALGORITHMS:
                raise ConfigError(f"planners: unknown planner {p!r}; allowed: {list(planners.ALGORITHMS)}")
        for a in self.algorithms + (self.ablation_algorithm,):
            if a not in DISPLAY:
                raise ConfigError(f"algorithms: unknown algorithm {a!r}; allowed: {sorted(DISPLAY)}")


class Cells:
    """Finished (env, method, seed) cells as JSON files in one folder."""

    def __init__(self, directory: Path):
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)

    def _path(self, env: str, method: str, seed: int | None) -> Path:
        slug = method.lower().replace(" ", "_").replace("(", "").replace(")", "").replace("+", "plus")
        return self.dir / f"{env}__{slug}__{'seed' + str(seed) if seed is not None else 'all'}.json"

    def get(self, env: str, method: str, seed: int | None = None) -> dict | None:
        p = self._path(env, method, seed)
        return json.loads(p.read_text()) if p.exists() else None

    def put(self, env: str, method: str, seed: int | None, cell: dict) -> None:
        p = self._path(env, method, seed)
        tmp = p.with_suffix(".tmp")
        tmp.write_text(json.dumps(cell))
        tmp.replace(p)

    def queries(self, env: str, num: int) -> ev.Queries:
        p = self.dir / f"queries_{env}.npz"
        if p.exists():
            q = ev.load_queries(str(p))
            if len(q) == num:
                return q
        q = ev.make_queries(env, num, seed=0)
        ev.save_queries(q, str(p))
        return q


def _device() -> str:
    from mjx_picker.bench import device_info
    return device_info()["device_kind"]


def _cell(result: ev.EvalResult, seed, curve=None, extra=None) -> dict:
    return {"env": result.env, "method": result.method, "seed": seed, "device": _device(), "summary": result.summary,
            "per_query": {k: np.asarray(v).tolist() for k, v in result.per_query.items()},
            "curve": curve, **(extra or {})}


def _train_config(cfg: ReproduceConfig, algorithm: str, env: str, env_overrides: Mapping | None = None):
    overrides = dict(cfg.train_overrides)
    for name in ("total_steps", "num_envs", "eval_interval"):
        if getattr(cfg, name) is not None:
            overrides[name] = getattr(cfg, name)
    if env_overrides is not None:
        overrides["env_overrides"] = env_overrides
    train_env = f"{env}_discrete" if algorithm == "dqn" else env
    config = preset(algorithm, train_env, **overrides)
    if env_overrides is not None:  # exactly these (the preset merges by default)
        config = dataclasses.replace(config, env_overrides=dict(env_overrides))
    return config


def _learn(cfg: ReproduceConfig, cells: Cells, queries: ev.Queries, algorithm: str, method: str,
           env_overrides: Mapping | None, log: Callable[[str], None]) -> list[dict]:
    """Trains and evaluates the missing seeds of one (env, method); returns all its cells."""
    env = queries.env
    seeds = list(range(cfg.seeds))
    missing = [s for s in seeds if cells.get(env, method, s) is None]
    if missing:
        config = _train_config(cfg, algorithm, env, env_overrides)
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
            cells.put(env, method, seed, _cell(res, seed, curve, {"config": config.to_dict(),
                                                                   "train_seconds": train_s,
                                                                   "seeds_trained_together": missing}))
            log(f"  [{env} / {method}] seed {seed}: success {res.summary['success_rate']:.3f} on "
                f"{len(queries)} queries, path {res.summary['path_length_m']:.3f} m, "
                f"{res.summary['planning_time_s'] * 1e3:.3f} ms/query")
    return [cells.get(env, method, s) for s in seeds]


def _plan(cfg: ReproduceConfig, cells: Cells, queries: ev.Queries, log) -> dict[str, list[dict]]:
    out = {}
    for algorithm in cfg.planners:
        name = planners.DISPLAY[algorithm]
        names = (name, f"{name} (simplified)")
        if any(cells.get(queries.env, n) is None for n in names):
            log(f"[{queries.env} / {name}] planning {len(queries)} queries (limit {cfg.planner_time_limit_s} s each)")
            results = planners.evaluate_planner(
                queries, planners.PlannerConfig(algorithm=algorithm, time_limit_s=cfg.planner_time_limit_s),
                progress=lambda i, n: log(f"  [{queries.env} / {name}] {i}/{n}") if i % 25 == 0 or i == n else None)
            for r in results:
                cells.put(queries.env, r.method, None, _cell(r, None))
        for n in names:
            out[n] = [cells.get(queries.env, n)]
    return out


def pooled(cells: Sequence[dict]) -> dict:
    """Aggregate of one (env, method) over its seeds: per-query values pooled, CIs on the pool."""
    keys = cells[0]["per_query"].keys()
    per_query = {k: np.concatenate([np.asarray(c["per_query"][k]) for c in cells]) for k in keys}
    summary = ev.summarize(per_query)
    summary["seeds"] = len(cells) if cells[0]["seed"] is not None else 0
    summary["queries"] = len(cells[0]["per_query"]["success"])
    summary["seed_success_rates"] = [c["summary"]["success_rate"] for c in cells]
    summary["latency_s"] = float(np.median([c["summary"]["latency_s"] for c in cells]))
    summary["device"] = ", ".join(sorted({c.get("device", "?") for c in cells}))
    return summary


def convergence_step(curve: Sequence[dict], fraction: float = 0.9) -> tuple[int | None, float]:
    """(env steps when success first reaches ``fraction`` of the plateau, plateau)."""
    success = np.array([r["eval_success"] for r in curve])
    steps = np.array([r["env_steps"] for r in curve])
    tail = max(1, len(success) // 4)
    plateau = float(success[-tail:].mean())
    if plateau <= 0:
        return None, plateau
    hit = np.nonzero(success >= fraction * plateau)[0]
    return (int(steps[hit[0]]) if hit.size else None), plateau


def _convergence(cells: Mapping[str, Sequence[dict]]) -> dict:
    out = {}
    for method, cs in cells.items():
        if cs[0].get("curve"):
            steps = [convergence_step(c["curve"])[0] for c in cs]
            ok = [s for s in steps if s is not None]
            out[method] = {"steps_to_90pct_plateau": steps, "mean": float(np.mean(ok)) if ok else None}
    return out


def _faster(conv: Mapping[str, dict], lstm: str, mlp: str) -> float | None:
    a, b = conv.get(DISPLAY[lstm], {}).get("mean"), conv.get(DISPLAY[mlp], {}).get("mean")
    return None if a is None or not b else 100.0 * (b - a) / b


def _paired_shorter(a: Sequence[dict], b: dict) -> float | None:
    """1 - mean L_a / mean L_b over the (seed, query) pairs both solved, in percent.

    ``a`` holds one cell per seed of one method, ``b`` the baseline's cell on the same queries.
    """
    la, lb = [], []
    sb = np.asarray(b["per_query"]["success"], bool)
    for cell in a:
        both = np.asarray(cell["per_query"]["success"], bool) & sb
        la.append(np.asarray(cell["per_query"]["path_length_m"])[both])
        lb.append(np.asarray(b["per_query"]["path_length_m"])[both])
    la, lb = np.concatenate(la), np.concatenate(lb)
    if not la.size:
        return None
    return float(100.0 * (1.0 - la.mean() / lb.mean()))


def _minutes(seconds: float) -> str:
    return f"{seconds / 60:.1f} min"


def _fmt_ci(value, ci, scale=1.0, digits=3):
    if value is None or not np.isfinite(value):
        return "-"
    return f"{value * scale:.{digits}f} [{ci[0] * scale:.{digits}f}, {ci[1] * scale:.{digits}f}]"


def _plot_curves(groups: Mapping[str, Mapping[str, Sequence[dict]]], path: Path, title: str) -> str | None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, axes = plt.subplots(1, len(groups), figsize=(5 * len(groups), 3.8), squeeze=False)
    for ax, (label, methods) in zip(axes[0], groups.items()):
        for method, cs in methods.items():
            if not cs or not cs[0].get("curve"):
                continue
            length = min(len(c["curve"]) for c in cs)
            x = np.array([r["env_steps"] for r in cs[0]["curve"][:length]])
            y = np.array([[r["eval_success"] for r in c["curve"][:length]] for c in cs])
            mean = y.mean(0)
            line, = ax.plot(x, mean, label=method)
            if len(cs) > 1:
                half = ev.Z95 * y.std(0, ddof=1) / np.sqrt(len(cs))
                ax.fill_between(x, np.clip(mean - half, 0, 1), np.clip(mean + half, 0, 1), alpha=0.2,
                                color=line.get_color())
        ax.set_title(label)
        ax.set_xlabel("env steps")
        ax.set_ylabel("evaluation success")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)


def _header(cfg: ReproduceConfig, name: str) -> dict:
    from mjx_picker.bench import device_info, versions
    return {"benchmark": name, "quick_smoke_run": cfg.quick, "device": device_info(), "versions": versions(),
            "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()},
            "timestamp": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def _write(rows: list[dict], columns: list[str], out: dict, md: str, stem: Path, log) -> None:
    stem.with_suffix(".json").write_text(json.dumps(out, indent=1))
    with open(stem.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    stem.with_suffix(".md").write_text(md)
    log(md)
    log(f"wrote {stem}.{{json,csv,md}}")


SMOKE = ("**Smoke run (`--quick`)**: tiny training on a CPU; the numbers show that the pipeline works, "
         "not what the methods can do.\n\n")


# ----- work units and worker processes ------------------------------------------------
# A unit is (env, kind, name): ("citrus_a", "learn", "sac"), ("citrus_a", "plan", "rrt"),
# ("citrus_a", "ablation", "apf off"), ("citrus_a", "apf", ""). Each writes its own cells.
_COST = {"learn": 2.0, "plan": 1.0, "ablation": 2.0, "apf": 0.2}


def work_units(cfg: ReproduceConfig) -> list[tuple[str, str, str]]:
    """Every unit of work of ``cfg`` (paper A's or B's: B has no planners or ablation)."""
    units = [(env, "learn", a) for env in cfg.envs for a in cfg.algorithms]
    units += [(env, "plan", p) for env in cfg.envs for p in cfg.planners]
    if cfg.ablation:
        env = cfg.envs[0]
        units += [(env, "ablation", v) for v, o in ABLATION.items() if o is not None]
        if cfg.ablation_algorithm not in cfg.algorithms:
            units.append((env, "learn", cfg.ablation_algorithm))
        units.append((env, "apf", ""))
    return units


def _unit_cost(unit) -> float:
    env, kind, name = unit
    return _COST[kind] * (2.0 if kind == "learn" and name.startswith("lstm") else 1.0)


def split_units(units: Sequence[tuple[str, str, str]], jobs: int) -> list[list[tuple[str, str, str]]]:
    """Units over ``jobs`` workers, greedily by cost (longest first), so loads balance."""
    shares: list[list] = [[] for _ in range(jobs)]
    load = [0.0] * jobs
    for unit in sorted(units, key=_unit_cost, reverse=True):
        i = int(np.argmin(load))
        shares[i].append(unit)
        load[i] += _unit_cost(unit)
    return [s for s in shares if s]


def run_units(cfg: ReproduceConfig, cells: Cells, units: Sequence[tuple[str, str, str]],
              log: Callable[[str], None] = print) -> None:
    """Does the given units (finished cells are skipped)."""
    for env, kind, name in units:
        queries = cells.queries(env, cfg.queries)
        if kind == "learn":
            _learn(cfg, cells, queries, name, DISPLAY[name], None, log)
        elif kind == "plan":
            _plan(dataclasses.replace(cfg, planners=(name,)), cells, queries, log)
        elif kind == "ablation":
            _learn(cfg, cells, queries, cfg.ablation_algorithm, f"{DISPLAY[cfg.ablation_algorithm]} {name}",
                   ABLATION[name], log)
        elif kind == "apf":
            _apf_cell(cells, queries)
        else:
            raise ConfigError(f"unknown work unit {kind!r}")


def _apf_cell(cells: Cells, queries: ev.Queries) -> dict:
    apf = cells.get(queries.env, "APF prior alone")
    if apf is None:
        apf = _cell(ev.evaluate(ev.apf_planner(queries.env), queries.env, queries), None)
        cells.put(queries.env, "APF prior alone", None, apf)
    return apf


def _config_to_json(cfg: ReproduceConfig) -> str:
    return json.dumps(dataclasses.asdict(cfg))


def _config_from_json(text: str) -> ReproduceConfig:
    d = json.loads(text)
    for k in ("envs", "algorithms", "planners"):
        d[k] = tuple(d[k])
    return ReproduceConfig(**d)


def _run_workers(cfg: ReproduceConfig, cells: Cells, log: Callable[[str], None]) -> None:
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
        log(f"worker {i}: " + ", ".join(f"{e}/{n or k}" for e, k, n in share))
        spec = json.dumps({"config": _config_to_json(cfg), "cells": str(cells.dir), "units": share})
        procs.append(subprocess.Popen([sys.executable, "-m", "mjx_picker.reproduce", spec], env=env_vars))
    codes = [p.wait() for p in procs]
    bad = [i for i, c in enumerate(codes) if c != 0]
    if bad:
        raise RuntimeError(f"reproduction workers {bad} failed (exit codes {[codes[i] for i in bad]}); "
                           "finished cells are kept: rerun the same command to pick up")


def _worker_main(spec_text: str) -> int:
    spec = json.loads(spec_text)
    cfg = _config_from_json(spec["config"])
    run_units(cfg, Cells(Path(spec["cells"])), [tuple(u) for u in spec["units"]],
              lambda m: print(m, flush=True))
    return 0


def run_paper_a(cfg: ReproduceConfig, out_dir: Path, log: Callable[[str], None] = print) -> dict:
    """Paper A's Table 2, convergence comparison and APF ablation (see the module docstring)."""
    name = "paper_a_table2" + ("_quick" if cfg.quick else "")
    cells = Cells(Path(out_dir) / f"{name}_cells")
    if cfg.planners and not planners.available():
        log(planners.MISSING)
        cfg = dataclasses.replace(cfg, planners=())
    t_start = time.perf_counter()
    if cfg.jobs > 1:
        _run_workers(cfg, cells, log)
    paper = paper_a_table()
    groups: dict[str, dict[str, list[dict]]] = {}
    for env in cfg.envs:
        queries = cells.queries(env, cfg.queries)
        methods = {}
        for algorithm in cfg.algorithms:
            methods[DISPLAY[algorithm]] = _learn(cfg, cells, queries, algorithm, DISPLAY[algorithm], None, log)
        methods.update(_plan(cfg, cells, queries, log))
        groups[env] = methods

    rows = []
    for env, methods in groups.items():
        letter = PAPER_A_ENVS.get(env, env)
        for method, cs in methods.items():
            s = pooled(cs)
            ref = paper.get((letter, method.replace("RRT-Connect", "RRT-connect").replace(" (simplified)", "")), {})
            rows.append({"env": letter, "method": method, "planning_time_s": s["planning_time_s"],
                         "planning_time_s_ci": s["planning_time_s_ci"], "latency_s": s["latency_s"],
                         "path_length_m": s["path_length_m"], "path_length_m_ci": s["path_length_m_ci"],
                         "success_rate": s["success_rate"], "success_rate_ci": s["success_rate_ci"],
                         "collision_rate": s["collision_rate"], "final_offset_m": s["final_offset_m"],
                         "device": s["device"], "seeds": s["seeds"], "queries": s["queries"], "seed_success_rates": s["seed_success_rates"],
                         "paper_planning_time_s": ref.get("planning_time_s"),
                         "paper_path_length_m": ref.get("path_length_m"), "paper_success_rate": ref.get("success_rate")})

    conv = {env: _convergence(m) for env, m in groups.items()}
    faster = {env: {f"{DISPLAY[a]} vs {DISPLAY[b]}": _faster(c, a, b) for a, b in LSTM_PAIRS} for env, c in conv.items()}
    headline = {}
    for env, methods in groups.items():
        if "LSTM-SAC" in methods:
            for base in ("RRT-Connect", "RRT-Connect (simplified)"):
                if base in methods:
                    headline.setdefault(f"LSTM-SAC path shorter than {base} (%)", {})[env] = \
                        _paired_shorter(methods["LSTM-SAC"], methods[base][0])
                    ls, rs = pooled(methods["LSTM-SAC"]), pooled(methods[base])
                    headline.setdefault(f"LSTM-SAC success minus {base} (points)", {})[env] = \
                        100 * (ls["success_rate"] - rs["success_rate"])

    ablation = None
    if cfg.ablation:
        env = cfg.envs[0]
        queries = cells.queries(env, cfg.queries)
        abl = {}
        for variant, overrides in ABLATION.items():
            method = f"{DISPLAY[cfg.ablation_algorithm]} {variant}"
            if overrides is None:  # the table's run of this algorithm (trained here if the table did not)
                table = DISPLAY[cfg.ablation_algorithm]
                abl[method] = groups[env].get(table) or _learn(cfg, cells, queries, cfg.ablation_algorithm,
                                                               table, None, log)
                continue
            abl[method] = _learn(cfg, cells, queries, cfg.ablation_algorithm, method, overrides, log)
        abl["APF prior alone (no learning)"] = [_apf_cell(cells, queries)]
        ablation = {m: {k: pooled(cs)[k] for k in ("success_rate", "success_rate_ci", "collision_rate",
                                                   "path_length_m")} for m, cs in abl.items()}
        groups_abl = {f"{env}: APF ablation ({DISPLAY[cfg.ablation_algorithm]})": {m: c for m, c in abl.items()
                                                                                   if c[0].get("curve")}}
        _plot_curves(groups_abl, Path(out_dir) / f"{name}_apf_ablation.png", "APF ablation")

    plot = _plot_curves({f"citrus {PAPER_A_ENVS.get(e, e)}": {m: c for m, c in g.items() if c[0].get("curve")}
                         for e, g in groups.items()}, Path(out_dir) / f"{name}_curves.png",
                        "Learning curves (mean, 95 % CI over seeds)")
    out = {**_header(cfg, "reproduce_paper_a"), "rows": rows, "convergence": conv, "lstm_faster_pct": faster,
           "headline": headline, "apf_ablation": ablation, "curves_png": plot and Path(plot).name,
           "run_seconds": time.perf_counter() - t_start}

    md = [f"# Paper A, Table 2: ours beside the paper's\n\n{SMOKE if cfg.quick else ''}",
          f"Devices: {', '.join(sorted({r['device'] for r in rows}))} (per row in the JSON/CSV); "
          f"{cfg.queries} queries per env (identical for every method); "
          f"RL rows pool {cfg.seeds} seed(s); 95 % CIs in brackets. Planning time of the RL rows is the batched "
          "wall time per query (single-query latency in `latency_s`); OMPL's is per query on the host CPU. "
          f"This invocation: {_minutes(out['run_seconds'])} with {cfg.jobs} worker process(es) (cells finished by "
          "an earlier invocation are not counted).\n",
          "| env | method | t (s) | l (m) | success (%) | paper t | paper l | paper success |",
          "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['env']} | {r['method']} | {r['planning_time_s']:.2e} | "
                  f"{_fmt_ci(r['path_length_m'], r['path_length_m_ci'])} | "
                  f"{_fmt_ci(r['success_rate'], r['success_rate_ci'], 100, 1)} | "
                  f"{r['paper_planning_time_s'] if r['paper_planning_time_s'] is not None else '-'} | "
                  f"{r['paper_path_length_m'] if r['paper_path_length_m'] is not None else '-'} | "
                  f"{format(r['paper_success_rate'] * 100, '.0f') if r['paper_success_rate'] is not None else '-'} |")
    md.append("\n## Convergence (env steps to 90 % of the success plateau; LSTM vs MLP)\n")
    md.append("| env | comparison | LSTM faster by (%) | paper |\n|---|---|---|---|")
    paper_faster = {"LSTM-SAC vs SAC": 53.73, "LSTM-DDPG vs DDPG": 57.25}
    for env, f in faster.items():
        for k, v in f.items():
            md.append(f"| {PAPER_A_ENVS.get(env, env)} | {k} | {'-' if v is None else f'{v:.1f}'} | {paper_faster[k]} |")
    if headline:
        md.append("\n## LSTM-SAC vs RRT-Connect (paper: path 16.20 % shorter, success +9.67 points)\n")
        for k, v in headline.items():
            md.append(f"- {k}: " + ", ".join(f"{PAPER_A_ENVS.get(e, e)} {'-' if x is None else f'{x:.1f}'}"
                                             for e, x in v.items()))
    if ablation:
        md.append(f"\n## APF ablation on {cfg.envs[0]}\n\n| variant | success (%) | collision (%) | l (m) |\n|---|---|---|---|")
        for m, a in ablation.items():
            md.append(f"| {m} | {_fmt_ci(a['success_rate'], a['success_rate_ci'], 100, 1)} | "
                      f"{100 * a['collision_rate']:.1f} | {a['path_length_m']:.3f} |")
    columns = ["env", "method", "planning_time_s", "latency_s", "path_length_m", "success_rate", "collision_rate",
               "final_offset_m", "device", "seeds", "queries", "paper_planning_time_s", "paper_path_length_m",
               "paper_success_rate"]
    _write(rows, columns, out, "\n".join(md) + "\n", Path(out_dir) / name, log)
    return out


def run_paper_b(cfg: ReproduceConfig, out_dir: Path, log: Callable[[str], None] = print) -> dict:
    """PER-DDPG vs DDPG vs DQN on grid_ur10 (see the module docstring)."""
    name = "paper_b_comparison" + ("_quick" if cfg.quick else "")
    cells = Cells(Path(out_dir) / f"{name}_cells")
    t_start = time.perf_counter()
    if cfg.jobs > 1:
        _run_workers(cfg, cells, log)
    groups = {}
    for env in cfg.envs:
        queries = cells.queries(env, cfg.queries)
        groups[env] = {DISPLAY[a]: _learn(cfg, cells, queries, a, DISPLAY[a], None, log) for a in cfg.algorithms}
    rows = []
    conv = {env: _convergence(m) for env, m in groups.items()}
    for env, methods in groups.items():
        for method, cs in methods.items():
            s = pooled(cs)
            c = conv[env].get(method, {})
            rows.append({"env": env, "method": method, "steps_to_converge": c.get("mean"),
                         "steps_to_converge_per_seed": c.get("steps_to_90pct_plateau"),
                         "success_rate": s["success_rate"], "success_rate_ci": s["success_rate_ci"],
                         "offset_cost_m": s["final_offset_m"], "offset_cost_m_ci": s["final_offset_m_ci"],
                         "path_length_m": s["path_length_m"], "path_length_m_ci": s["path_length_m_ci"],
                         "planning_time_s": s["planning_time_s"], "device": s["device"], "seeds": s["seeds"],
                         "queries": s["queries"]})
    plot = _plot_curves({env: m for env, m in groups.items()}, Path(out_dir) / f"{name}_curves.png",
                        "Paper B: learning curves (mean, 95 % CI over seeds)")
    out = {**_header(cfg, "reproduce_paper_b"), "rows": rows, "curves_png": plot and Path(plot).name,
           "run_seconds": time.perf_counter() - t_start}
    md = [f"# Paper B: PER-DDPG vs DDPG vs DQN\n\n{SMOKE if cfg.quick else ''}",
          f"Devices: {', '.join(sorted({r['device'] for r in rows}))}; {cfg.queries} queries (identical for every method); "
          f"{cfg.seeds} seed(s); 95 % CIs in brackets; convergence = env steps to 90 % of the success plateau. "
          f"This invocation: {_minutes(out['run_seconds'])} with {cfg.jobs} worker process(es).\n",
          "| env | method | steps to converge | success (%) | offset cost (m) | l (m) |", "|---|---|---|---|---|---|"]
    for r in rows:
        steps = "-" if r["steps_to_converge"] is None else f"{r['steps_to_converge']:.0f}"
        md.append(f"| {r['env']} | {r['method']} | {steps} | {_fmt_ci(r['success_rate'], r['success_rate_ci'], 100, 1)} | "
                  f"{_fmt_ci(r['offset_cost_m'], r['offset_cost_m_ci'], 1, 4)} | "
                  f"{_fmt_ci(r['path_length_m'], r['path_length_m_ci'])} |")
    columns = ["env", "method", "steps_to_converge", "success_rate", "offset_cost_m", "path_length_m",
               "planning_time_s", "device", "seeds", "queries"]
    _write(rows, columns, out, "\n".join(md) + "\n", Path(out_dir) / name, log)
    return out


# Sizes of --quick: CPU, minutes.
QUICK_A = dict(seeds=1, total_steps=20_000, num_envs=64, eval_interval=5_000, queries=16,
               planner_time_limit_s=1.0, quick=True,
               train_overrides={"learning_starts": 2_000, "scene_pool": 256, "eval_episodes": 32,
                                "buffer_size": 50_000})
QUICK_B = dict(QUICK_A, envs=("grid_ur10",), algorithms=PAPER_B_ALGORITHMS, planners=(), ablation=False)


if __name__ == "__main__":  # a worker of ``ReproduceConfig.jobs`` (see ``_run_workers``)
    import sys

    sys.exit(_worker_main(sys.argv[1]))
