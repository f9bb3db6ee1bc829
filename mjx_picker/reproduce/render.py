"""Turning a reproduction's numbers into files: JSON, CSV, Markdown and PNG curves."""

from __future__ import annotations

import csv
import dataclasses
import json
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from mjx_picker import stats
from mjx_picker.reproduce.analysis import CONVERGENCE_THRESHOLDS, VERDICT_THRESHOLD, pct
from mjx_picker.reproduce.spec import ReproduceConfig

SMOKE = ("**Smoke run (`--quick`)**: tiny training on a CPU; the numbers show that the pipeline works, "
         "not what the methods can do.\n\n")


def minutes(seconds: float) -> str:
    return f"{seconds / 60:.1f} min"


def _finite(x) -> bool:
    return x is not None and np.isfinite(x)


def fmt_ci(value, ci, scale=1.0, digits=3):
    """``value [low, high]``; ``value`` alone when the interval is undefined (one run)."""
    if not _finite(value):
        return "-"
    if ci is None or not all(_finite(x) for x in ci):
        return f"{value * scale:.{digits}f}"
    return f"{value * scale:.{digits}f} [{ci[0] * scale:.{digits}f}, {ci[1] * scale:.{digits}f}]"


def fmt_seeds(values, scale=1.0, digits=1) -> str:
    """The per-seed values, ``80.5 / 56.5 / 98.0``."""
    return " / ".join("-" if not _finite(v) else f"{v * scale:.{digits}f}" for v in values)


def fmt_steps(steps) -> str:
    """Per-seed env steps to a threshold, ``never`` for a censored seed."""
    return " / ".join("never" if s is None else f"{s / 1000:.0f}k" for s in steps)


def _seed_value(row, key, scale=1.0, digits=3) -> str:
    """A row's mean over seeds [seed interval]; a one-run row is marked so."""
    text = fmt_ci(row[key], row[f"{key}_seed_ci"], scale, digits)
    return text if row["seeds"] else f"{text} (one run)"


def plot_curves(groups: Mapping[str, Mapping[str, Sequence[dict]]], path: Path, title: str) -> str | None:
    """Evaluation success against env steps, mean and 95 % t-interval over seeds, one panel per group."""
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
            line, = ax.plot(x, y.mean(0), label=method)
            if len(cs) > 1:
                band = np.array([stats.seed_interval(y[:, i], bounds=(0.0, 1.0)).ci for i in range(length)])
                ax.fill_between(x, band[:, 0], band[:, 1], alpha=0.2, color=line.get_color())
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


def header(cfg: ReproduceConfig, name: str) -> dict:
    """Device, versions, settings and time of a result file."""
    from mjx_picker.bench import device_info, versions
    return {"benchmark": name, "quick_smoke_run": cfg.quick, "device": device_info(), "versions": versions(),
            "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()},
            "timestamp": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def json_safe(x):
    """NaN and infinities as null (strict JSON), tuples as lists, recursively."""
    if isinstance(x, Mapping):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def csv_row(row: Mapping) -> dict:
    """A row for the CSV: intervals as ``_low`` / ``_high`` columns, lists joined by ``;``."""
    out = {}
    for k, v in json_safe(row).items():
        if k.endswith("_ci") and isinstance(v, list):
            out[f"{k}_low"], out[f"{k}_high"] = v
        elif isinstance(v, list):
            out[k] = ";".join("" if x is None else str(x) for x in v)
        else:
            out[k] = v
    return out


def write(rows: list[dict], columns: list[str], out: dict, md: str, stem: Path, log) -> None:
    """``<stem>.json`` (everything), ``<stem>.csv`` (the rows) and ``<stem>.md`` (the tables)."""
    stem.with_suffix(".json").write_text(json.dumps(json_safe(out), indent=1, allow_nan=False))
    with open(stem.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(csv_row(r) for r in rows)
    stem.with_suffix(".md").write_text(md)
    log(md)
    log(f"wrote {stem}.{{json,csv,md}}")


SEED_RULE = ("Seeds are the unit of evidence: a learner's value is the mean over its seeds with a 95 % "
             "Student-t interval from the seed-level values in brackets (none with one seed), its per-seed "
             "values beside it. The *pooled* Wilson interval treats the queries of all seeds as independent "
             "trials and is shown for reference only; a planner or the APF prior is one run, so its "
             "per-query interval is the only one.")
VERDICT_RULE = ("Verdicts (`mjx_picker.stats.verdict`) test the direction of a claim, not its size: "
                "**reproduced** when the whole 95 % interval lies on the claimed side of zero, **reversed** when "
                "it lies wholly on the other side, **not reproduced** when it contains zero or is undefined. "
                "Success, path length and offset comparisons are paired bootstraps on the same queries "
                "(seeds resampled, then queries within seed), and stand only where the Student-t interval of the "
                "per-seed paired differences (seed-level t) agrees: a bootstrap over three seeds alone is too "
                "narrow. Convergence is a seed-level difference of the restricted mean steps to {threshold} % "
                "success (a seed that never gets there counts at the run's last evaluation).")


def _claim_value(c: Mapping) -> str:
    if "steps" in c["unit"]:
        k = lambda x: "-" if x is None else f"{x / 1000:+,.0f}k"  # noqa: E731
        return f"{k(c['value'])} [{k(c['ci'][0])}, {k(c['ci'][1])}]; {c['note']}"
    text = fmt_ci(c["value"], c["ci"], 1.0, 1)
    if "seed_ci" in c:
        low, high = c["seed_ci"]
        text += "; seed-level t " + (f"[{low:.1f}, {high:.1f}]" if _finite(low) and _finite(high) else "n/a")
    return text


def claims_markdown(claims: Sequence[Mapping]) -> list[str]:
    md = ["\n## Claims and verdicts\n", VERDICT_RULE.format(threshold=round(100 * VERDICT_THRESHOLD)) + "\n",
          "| env | claim | verdict | ours [95 % interval] | unit | paper |", "|---|---|---|---|---|---|"]
    for c in claims:
        md.append(f"| {c['env']} | {c['claim']} | **{c['verdict']}** | {_claim_value(c)} | {c['unit']} | "
                  f"{c['paper'] or '-'} |")
    return md


def convergence_markdown(conv: Mapping[str, Mapping], env_labels: Mapping[str, str]) -> list[str]:
    heads = " | ".join(f"steps to {round(100 * t)} % (per seed) | seeds reaching {round(100 * t)} %"
                       for t in CONVERGENCE_THRESHOLDS)
    md = ["\n## Convergence: env steps to fixed success thresholds, and area under the success curve\n",
          "Per seed, the first evaluation at or above each threshold (`never`: the seed is censored, counted "
          "as such); AUC = the success curve's area divided by its step range (its mean success over the "
          "run), mean over seeds [95 % t-interval].\n",
          f"| env | method | {heads} | AUC |", "|---|---|" + "---|---|" * len(CONVERGENCE_THRESHOLDS) + "---|"]
    for env, methods in conv.items():
        for method, c in methods.items():
            cols = " | ".join(f"{fmt_steps(c[f'steps_to_{pct(t)}_success'])} | "
                              f"{c[f'seeds_reaching_{pct(t)}']}/{c['runs']}" for t in CONVERGENCE_THRESHOLDS)
            md.append(f"| {env_labels.get(env, env)} | {method} | {cols} | {fmt_ci(c['auc'], c['auc_seed_ci'])} |")
    return md


def timing(cfg: ReproduceConfig, run_seconds: float, made_by: Mapping | None = None) -> str:
    """What this invocation did and how long it took (or, rebuilt, what made the cells)."""
    if not cfg.analysis_only:
        return (f"This invocation: {minutes(run_seconds)} with {cfg.jobs} worker process(es) (cells finished by "
                "an earlier invocation are not counted).")
    text = "Tables rebuilt from the finished cells (nothing trained or planned by this invocation)"
    if made_by and "run_seconds" in made_by:
        device = made_by.get("device", {}).get("device_kind", "?")
        jobs = made_by.get("settings", {}).get("jobs", "?")
        text += (f"; the run that made them ({made_by.get('timestamp', '?')}, {device}): "
                 f"{minutes(made_by['run_seconds'])} with {jobs} worker process(es)")
    return text + "."


def queries_text(cfg: ReproduceConfig, query_sets: Mapping[str, Mapping] | None = None) -> str:
    """How many queries each env's methods share; on a hard tier, how many of the candidates
    are certified solvable (``Cells.query_summary``)."""
    hard = {e: q for e, q in (query_sets or {}).items() if q.get("certified")}
    text = f"{cfg.queries} queries per env (identical for every method)"
    if hard:
        text += ("; on a hard tier only the certified ones, for which RRT-Connect found a path within its "
                 "budget that the env's collision model finds free: "
                 + ", ".join(f"{e} {q['kept']} of {q['candidates']} ({q['time_limit_s']:g} s)"
                             for e, q in hard.items()))
    return text


def paper_a_markdown(cfg: ReproduceConfig, title: str, rows: list[dict], conv: Mapping, claims: Sequence[Mapping],
                     ablation: Mapping | None, env_labels: Mapping[str, str], run_seconds: float,
                     made_by: Mapping | None = None, query_sets: Mapping | None = None) -> str:
    md = [f"# {title}\n\n{SMOKE if cfg.quick else ''}",
          f"Devices: {', '.join(sorted({r['device'] for r in rows}))} (per row in the JSON/CSV); "
          f"{queries_text(cfg, query_sets)}; {cfg.seeds} seed(s) per learner. "
          f"{SEED_RULE} Path length is over each seed's successful queries. Three planning times, each on "
          "the row's device: t = per query, for a policy (RL rows, the APF prior) the wall time of one "
          "batched call over all queries divided by their number, for OMPL its host time per query (mean; "
          "`(simplified)` adds the simplification); latency = one query alone (policy: the median wall time "
          "of a call on a single query, `evaluate`'s `latency_s`; OMPL: the median per query). "
          f"{timing(cfg, run_seconds, made_by)}\n",
          "| env | method | mode | t (s) | latency (s) | device | l (m) | success (%) | per-seed success (%) "
          "| pooled Wilson success (%) | paper t | paper l | paper success |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['env']} | {r['method']} | {r['mode'] or '-'} | {r['planning_time_s']:.2e} | "
                  f"{r['latency_s']:.2e} | {r['device']} | "
                  f"{_seed_value(r, 'path_length_m')} | {_seed_value(r, 'success_rate', 100, 1)} | "
                  f"{fmt_seeds(r['seed_success_rates'], 100) if r['seeds'] else '-'} | "
                  f"{fmt_ci(r['success_rate'], r['success_rate_pooled_ci'], 100, 1)} | "
                  f"{r['paper_planning_time_s'] if r['paper_planning_time_s'] is not None else '-'} | "
                  f"{r['paper_path_length_m'] if r['paper_path_length_m'] is not None else '-'} | "
                  f"{format(r['paper_success_rate'] * 100, '.0f') if r['paper_success_rate'] is not None else '-'} |")
    md += convergence_markdown(conv, env_labels)
    if ablation:
        md.append(f"\n## APF ablation on {cfg.envs[0]}\n\n| variant | mode | success (%) | per-seed success (%) | "
                  "pooled Wilson success (%) | collision (%) | l (m) |\n|---|---|---|---|---|---|---|")
        for m, a in ablation.items():
            md.append(f"| {m} | {a['mode'] or '-'} | {_seed_value(a, 'success_rate', 100, 1)} | "
                      f"{fmt_seeds(a['seed_success_rates'], 100) if a['seeds'] else '-'} | "
                      f"{fmt_ci(a['success_rate'], a['success_rate_pooled_ci'], 100, 1)} | "
                      f"{100 * a['collision_rate']:.1f} | {a['path_length_m']:.3f} |")
    md += claims_markdown(claims)
    return "\n".join(md) + "\n"


def paper_b_markdown(cfg: ReproduceConfig, title: str, rows: list[dict], claims: Sequence[Mapping],
                     run_seconds: float, made_by: Mapping | None = None, query_sets: Mapping | None = None) -> str:
    md = [f"# {title}\n\n{SMOKE if cfg.quick else ''}",
          f"Devices: {', '.join(sorted({r['device'] for r in rows}))}; {queries_text(cfg, query_sets)}; "
          f"{cfg.seeds} seed(s). {SEED_RULE} Steps to a success threshold: per seed, the first "
          f"evaluation at or above it (`never`: censored); AUC: mean success over the run. "
          f"{timing(cfg, run_seconds, made_by)}\n",
          "| env | method | mode | "
          + " | ".join(f"steps to {round(100 * t)} % (per seed; seeds reaching)" for t in CONVERGENCE_THRESHOLDS)
          + " | AUC | success (%) | per-seed success (%) | pooled Wilson success (%) | offset cost (m) | l (m) |",
          "|---|---|---|" + "---|" * len(CONVERGENCE_THRESHOLDS) + "---|---|---|---|---|---|"]
    for r in rows:
        steps = " | ".join(f"{fmt_steps(r[f'steps_to_{pct(t)}_success'])} ({r[f'seeds_reaching_{pct(t)}']}/{r['runs']})"
                           if f"steps_to_{pct(t)}_success" in r else "-" for t in CONVERGENCE_THRESHOLDS)
        md.append(f"| {r['env']} | {r['method']} | {r['mode'] or '-'} | {steps} | "
                  f"{fmt_ci(r.get('auc'), r.get('auc_seed_ci'))} | {_seed_value(r, 'success_rate', 100, 1)} | "
                  f"{fmt_seeds(r['seed_success_rates'], 100) if r['seeds'] else '-'} | "
                  f"{fmt_ci(r['success_rate'], r['success_rate_pooled_ci'], 100, 1)} | "
                  f"{_seed_value(r, 'offset_cost_m', 1, 4)} | {_seed_value(r, 'path_length_m')} |")
    md += claims_markdown(claims)
    return "\n".join(md) + "\n"


_SEED_COLUMNS = ["success_rate", "success_rate_seed_ci_low", "success_rate_seed_ci_high", "seed_success_rates",
                 "success_rate_pooled_ci_low", "success_rate_pooled_ci_high"]
PAPER_A_COLUMNS = ["env", "method", "mode", "seeds", "queries", "planning_time_s", "latency_s", "path_length_m",
                   "path_length_m_seed_ci_low", "path_length_m_seed_ci_high", *_SEED_COLUMNS, "collision_rate",
                   "final_offset_m", "device", "paper_planning_time_s", "paper_path_length_m", "paper_success_rate"]
PAPER_B_COLUMNS = ["env", "method", "mode", "seeds", "queries", "steps_to_80pct_success", "steps_to_90pct_success",
                   "seeds_reaching_80pct", "seeds_reaching_90pct", "auc", "auc_seed_ci_low", "auc_seed_ci_high",
                   *_SEED_COLUMNS, "offset_cost_m", "offset_cost_m_seed_ci_low", "offset_cost_m_seed_ci_high",
                   "path_length_m", "path_length_m_seed_ci_low", "path_length_m_seed_ci_high", "planning_time_s",
                   "device"]
