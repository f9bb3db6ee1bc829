"""One-command reproduction of both papers' comparisons (``benchmarks/reproduce_paper_*.py``).

Paper A (citrus picking): LSTM-SAC, LSTM-DDPG, SAC and DDPG trained on citrus A, B, C
over several seeds (one ``train_many`` per (env, algorithm): the seeds are vmapped),
then evaluated with RRT and RRT-Connect (OMPL) on the *same* saved queries; the table
sits beside the paper's Table 2. Also: convergence (env steps until evaluation success
first reaches 80 % and 90 %, per seed, and the area under the success curve), the APF
ablation, and a verdict on every claim of the paper.

Paper B (UR10 live working): PER-DDPG vs DDPG vs DQN on ``grid_ur10``: convergence,
success, offset cost (final end-effector distance to the target), path length, claims.

Seeds are the unit of evidence: every value is a mean over seeds with a seed-level
interval (``mjx_picker.stats``); see ``analysis``.

The package is data in, tables out:

``spec``      what each paper runs and what it reported (``PaperSpec``, ``ReproduceConfig``)
``cells``     finished (env, method, seed) cells on disk, and the saved query sets
``runner``    producing cells (training, OMPL, the APF prior), work units and workers
``analysis``  pure functions from cells to rows, convergence and claims
``render``    JSON / CSV / Markdown / PNG

``run_paper(spec, cfg, out_dir)`` runs any paper's spec; with ``cfg.analysis_only`` it
only rebuilds the tables from the finished cells.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from mjx_picker import planners
from mjx_picker.envs import is_hard_tier
from mjx_picker.reproduce import analysis, render
from mjx_picker.reproduce.analysis import convergence, summarize_cells
from mjx_picker.reproduce.cells import Cells
from mjx_picker.reproduce.runner import (ablation_runs, apf_cell, learn, plan, run_units, split_units, table_run,
                                         unit_cost, work_units)
from mjx_picker.reproduce.spec import (ABLATION, APF_PRIOR_ROW, LSTM_PAIRS, METHOD_NAMES, PAPER_A,
                                       PAPER_A_ALGORITHMS, PAPER_A_ENVS, PAPER_B, PAPER_B_ALGORITHMS, PAPERS,
                                       QUICK_A, QUICK_B, PaperSpec, ReproduceConfig, paper_a_table, paper_claims,
                                       residual_method)

__all__ = ["ABLATION", "APF_PRIOR_ROW", "Cells", "LSTM_PAIRS", "METHOD_NAMES", "PAPERS", "PAPER_A",
           "PAPER_A_ALGORITHMS", "PAPER_A_ENVS", "PAPER_B", "PAPER_B_ALGORITHMS", "PaperSpec", "QUICK_A", "QUICK_B", "ReproduceConfig",
           "convergence", "paper_a_table", "paper_claims", "run_paper", "summarize_cells",
           "run_paper_a", "run_paper_b", "run_units", "split_units", "unit_cost", "work_units"]


def _ablation(cfg: ReproduceConfig, cells: Cells, groups, log) -> dict[str, list[dict]]:
    """Cells of every APF ablation variant on the first env (a variant that is one of the
    table's runs is that run: ``runner.ablation_runs``)."""
    env = cfg.envs[0]
    name = METHOD_NAMES[cfg.ablation_algorithm]
    out = {}
    for variant, (_, config, method, overrides) in ablation_runs(cfg).items():
        # A table's run is reused (or trained here if the table did not train it).
        shared = groups[env].get(method) if overrides is None else None
        out[f"{name} {variant}"] = shared or learn(config, cells, env, cfg.ablation_algorithm, method, overrides, log)
    out[APF_PRIOR_ROW] = groups[env][APF_PRIOR_ROW]  # the table's own row of the prior
    return out


_ABLATION_KEYS = ("mode", "seeds", "success_rate", "success_rate_seed_ci", "seed_success_rates",
                  "success_rate_pooled_ci", "collision_rate", "collision_rate_seed_ci", "path_length_m",
                  "path_length_m_seed_ci")


_PROVENANCE = ("benchmark", "device", "versions", "settings", "timestamp", "run_seconds")


def _cells_made_by(cfg: ReproduceConfig, path: Path) -> dict:
    """With ``analysis_only``: the header of the run that made the cells, from the result
    file being replaced (its own ``cells_made_by`` if it was itself rebuilt), so that the
    rebuilt file still says where and with what the cells were made."""
    if not cfg.analysis_only or not path.exists():
        return {}
    try:
        prior = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    made_by = prior.get("cells_made_by") or {k: prior[k] for k in _PROVENANCE if k in prior}
    return {"cells_made_by": made_by} if made_by else {}


def run_paper(spec: PaperSpec, cfg: ReproduceConfig, out_dir: Path, log: Callable[[str], None] = print) -> dict:
    """Runs (or resumes) ``spec``'s cells under ``cfg`` and writes its tables; returns the JSON content.

    Finished cells made with other settings, or a saved query set of another size, are
    refused with a message naming what differs. With ``cfg.analysis_only`` nothing is
    trained or planned: the tables are rebuilt from the finished cells.
    """
    from mjx_picker.reproduce.runner import run_workers

    name = spec.stem + ("_quick" if cfg.quick else "")
    out_dir = Path(out_dir)
    cells = Cells.of(out_dir / f"{name}_cells", cfg)
    made_by = _cells_made_by(cfg, out_dir / f"{name}.json")
    for env in cfg.envs:  # before anything is made: a folder of another config is refused
        cells.check_queries(env, cfg.queries, must_exist=cfg.analysis_only)
    for env in cfg.envs:  # a hard tier's certified set, made (or copied) once, before any method runs
        if is_hard_tier(env) and not cfg.analysis_only:
            cells.certified(env, cfg.queries, log)
    if cfg.planners and not cfg.analysis_only and not planners.available():
        log(planners.MISSING)
        import dataclasses
        cfg = dataclasses.replace(cfg, planners=())
    t_start = time.perf_counter()
    if cfg.jobs > 1 and not cfg.analysis_only:
        run_workers(cfg, cells, log)
    groups: dict[str, dict[str, list[dict]]] = {}
    for env in cfg.envs:
        methods = {}
        for kind, algorithms in (("learn", cfg.algorithms), ("residual", cfg.residual_algorithms)):
            for a in algorithms:
                config, method = table_run(cfg, kind, a)
                methods[method] = learn(config, cells, env, a, method, None, log)
        methods.update(plan(cfg, cells, env, log))
        methods[APF_PRIOR_ROW] = [apf_cell(cfg, cells, env)]
        groups[env] = methods
    query_sets = {env: cells.query_summary(env, cfg.queries) for env in cfg.envs}
    with_curves = lambda methods: {m: c for m, c in methods.items() if c[0].get("curve")}  # noqa: E731
    conv = {env: analysis.convergence(m) for env, m in groups.items()}

    if spec.key == "b":
        rows = analysis.convergence_rows(groups)
        claims = analysis.paper_b_claims(groups) + analysis.prior_claims(groups, {}, APF_PRIOR_ROW)
        plot = render.plot_curves(dict(groups), out_dir / f"{name}_curves.png",
                                  "Paper B: learning curves (mean, 95 % t-interval over seeds)")
        out = {**render.header(cfg, "reproduce_paper_b"), **made_by, "query_sets": query_sets, "rows": rows,
               "convergence": conv, "claims": claims, "curves_png": plot and Path(plot).name,
               "run_seconds": time.perf_counter() - t_start}
        md = render.paper_b_markdown(cfg, spec.title, rows, claims, out["run_seconds"], made_by.get("cells_made_by"),
                                     query_sets)
        render.write(rows, render.PAPER_B_COLUMNS, out, md, out_dir / name, log)
        return out

    rows = analysis.planning_rows(groups, spec.env_labels, paper_a_table())
    abl, ablation = None, None
    if cfg.ablation:
        abl = _ablation(cfg, cells, groups, log)
        ablation = {m: {k: summarize_cells(cs)[k] for k in _ABLATION_KEYS} for m, cs in abl.items()}
        label = f"{cfg.envs[0]}: APF ablation ({METHOD_NAMES[cfg.ablation_algorithm]})"
        render.plot_curves({label: with_curves(abl)}, out_dir / f"{name}_apf_ablation.png", "APF ablation")
    claims = analysis.paper_a_claims(groups, spec.env_labels, paper_a_table(), paper_claims("paper_a"), abl,
                                     cfg.envs[0])
    claims += analysis.prior_claims(groups, spec.env_labels, APF_PRIOR_ROW)
    plot = render.plot_curves({f"citrus {spec.env_labels.get(e, e)}": with_curves(g) for e, g in groups.items()},
                              out_dir / f"{name}_curves.png", "Learning curves (mean, 95 % t-interval over seeds)")
    out = {**render.header(cfg, "reproduce_paper_a"), **made_by, "query_sets": query_sets, "rows": rows,
           "convergence": conv,
           "claims": claims, "apf_ablation": ablation, "curves_png": plot and Path(plot).name,
           "run_seconds": time.perf_counter() - t_start}
    md = render.paper_a_markdown(cfg, spec.title, rows, conv, claims, ablation, spec.env_labels, out["run_seconds"],
                                 made_by.get("cells_made_by"), query_sets)
    render.write(rows, render.PAPER_A_COLUMNS, out, md, out_dir / name, log)
    return out


def run_paper_a(cfg: ReproduceConfig, out_dir: Path, log: Callable[[str], None] = print) -> dict:
    """Paper A's Table 2, convergence comparison and APF ablation."""
    return run_paper(PAPER_A, cfg, out_dir, log)


def run_paper_b(cfg: ReproduceConfig, out_dir: Path, log: Callable[[str], None] = print) -> dict:
    """PER-DDPG vs DDPG vs DQN on grid_ur10."""
    return run_paper(PAPER_B, cfg, out_dir, log)
