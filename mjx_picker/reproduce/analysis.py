"""Pure functions from finished cells to the numbers of the tables: rows, convergence, claims.

Seeds are the unit of evidence (``mjx_picker.stats``). A row's value is the mean over its
seeds with a Student-t interval from the seed-level values (``*_seed_ci``), the per-seed
values beside it (``seed_*``); the interval on the queries of all seeds pooled is kept
only as ``*_pooled_ci`` (a Wilson interval for rates, a percentile bootstrap for means),
labelled as such. A row of a planner or of the APF prior is one run: it has no seed
interval, and its per-query interval is the pooled one.

Convergence [reconstruction]: per seed, the env steps at which evaluation success first
reaches each of ``CONVERGENCE_THRESHOLDS`` (80 % and 90 %); a seed that never does is
censored and counted ("2/3 seeds reach 90 %"). The area under the success curve,
normalised by the step range (the mean success over the run), is a second measure.

Claims: every claim of a paper becomes ``{claim, env, verdict, value, ci, ...}``. Where the
cells hold per-query outcomes of both methods on the same queries (success, path length,
final offset), the comparison is a paired bootstrap over seeds, then queries within seed;
convergence, known only per seed, is compared by a seed-level difference interval on the
*restricted mean* steps to ``VERDICT_THRESHOLD`` (a censored seed counts as the run's
last evaluation). ``stats.verdict`` maps each interval to reproduced / not reproduced /
reversed (the claim's direction only, not its size); a bootstrap verdict stands only where
the Student-t interval of the per-seed paired differences agrees (``combined_verdict``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from mjx_picker import evaluate as ev
from mjx_picker import stats
from mjx_picker.reproduce.spec import LSTM_PAIRS, METHOD_NAMES

CONFIDENCE = 0.95
CONVERGENCE_THRESHOLDS = (0.8, 0.9)
VERDICT_THRESHOLD = 0.8
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0
_UNIT = (0.0, 1.0)
_POSITIVE = (0.0, math.inf)


def pct(threshold: float) -> str:
    return f"{round(100 * threshold)}pct"


def cell_mode(cell: Mapping) -> str | None:
    """How a learner acted: ``config["mode"]`` if the cell records it (``"paper"`` or
    ``"residual"``); for a cell that does not, ``"residual"`` when its config adds the APF
    prior to the action (``reward.apf = "reward+prior"``), else None. None for planners
    and the APF prior alone (no training config)."""
    config = cell.get("config")
    if not config:
        return None
    overrides = config.get("env_overrides") or {}
    for source in (config, overrides):
        if source.get("mode") is not None:
            return source["mode"]
    return "residual" if (overrides.get("reward") or {}).get("apf") == "reward+prior" else None


# Row values averaged over seeds, with the bounds their intervals are clipped to.
_SEED_KEYS = {"success_rate": _UNIT, "collision_rate": _UNIT, "path_length_m": _POSITIVE,
              "final_offset_m": _POSITIVE, "planning_time_s": _POSITIVE}


def seed_values_key(key: str) -> str:
    """Where a row keeps the per-seed values of ``key``: ``success_rate`` ->
    ``seed_success_rates``, ``path_length_m`` -> ``seed_path_lengths_m``."""
    name, _, unit = key.rpartition("_")
    return f"seed_{key}s" if key.endswith("rate") else f"seed_{name}s_{unit}"


def _interval(values, bounds) -> tuple[float, list[float]]:
    s = stats.seed_interval(values, CONFIDENCE, bounds)
    return s.mean, [s.low, s.high]


def summarize_cells(cells: Sequence[dict]) -> dict:
    """One (env, method): means over seeds with seed-level intervals, pooled intervals beside.

    Args:
      cells: one cell per seed (or the one cell of a planner / the APF prior).
    """
    per_seed = []
    for c in cells:
        q = c["per_query"]
        success = np.asarray(q["success"], bool)
        paths = np.asarray(q["path_length_m"], np.float64)[success]
        per_seed.append({"success_rate": float(success.mean()),
                         "collision_rate": float(np.mean(q["collision"])),
                         "path_length_m": float(paths.mean()) if paths.size else math.nan,
                         "final_offset_m": float(np.mean(q["final_offset_m"])),
                         "planning_time_s": float(np.mean(q["planning_time_s"]))})
    keys = cells[0]["per_query"].keys()
    pooled = ev.summarize({k: np.concatenate([np.asarray(c["per_query"][k]) for c in cells]) for k in keys})
    n_success = int(sum(np.sum(c["per_query"]["success"]) for c in cells))
    n_collision = int(sum(np.sum(c["per_query"]["collision"]) for c in cells))
    n_trials = int(sum(len(c["per_query"]["success"]) for c in cells))
    out: dict = {"seeds": [c["seed"] for c in cells if c["seed"] is not None], "runs": len(cells),
                 "queries": len(cells[0]["per_query"]["success"]), "mode": cell_mode(cells[0])}
    for key, bounds in _SEED_KEYS.items():
        values = [s[key] for s in per_seed]
        out[key], out[f"{key}_seed_ci"] = _interval(values, bounds)
        out[seed_values_key(key)] = values
    out["success_rate_pooled_ci"] = list(stats.wilson(n_success, n_trials, CONFIDENCE))
    out["collision_rate_pooled_ci"] = list(stats.wilson(n_collision, n_trials, CONFIDENCE))
    for key in ("path_length_m", "final_offset_m", "planning_time_s"):
        out[f"{key}_pooled_ci"] = list(pooled[f"{key}_ci"])
    out["latency_s"] = float(np.median([c["summary"]["latency_s"] for c in cells]))
    out["device"] = ", ".join(sorted({c.get("device", "?") for c in cells}))
    return out


# ----- convergence --------------------------------------------------------------------
def curve_convergence(curve: Sequence[Mapping]) -> dict:
    """One seed's learning curve: steps to each threshold (None: censored) and its AUC."""
    steps = [r["env_steps"] for r in curve]
    success = [r["eval_success"] for r in curve]
    out = {f"steps_to_{pct(t)}_success": stats.first_crossing(steps, success, t) for t in CONVERGENCE_THRESHOLDS}
    out["auc"] = stats.area_under_curve(steps, success)
    return out


def convergence(methods: Mapping[str, Sequence[dict]]) -> dict:
    """Per method with learning curves: per-seed steps to 80 % and 90 % success (None =
    never reached), how many seeds reach each, the restricted mean steps (a censored seed
    counted at the run's last evaluation) and the AUC, each with its seed interval."""
    out = {}
    for method, cs in methods.items():
        if not cs[0].get("curve"):
            continue
        seeds = [curve_convergence(c["curve"]) for c in cs]
        entry: dict = {"runs": len(seeds)}
        for t in CONVERGENCE_THRESHOLDS:
            key = f"steps_to_{pct(t)}_success"
            steps = [s[key] for s in seeds]
            reached = sum(x is not None for x in steps)
            entry[key] = steps
            entry[f"seeds_reaching_{pct(t)}"] = reached
            entry[f"reach_{pct(t)}"] = f"{reached}/{len(seeds)} seeds reach {round(100 * t)} %"
            entry[f"restricted_mean_{key}"], entry[f"restricted_mean_{key}_seed_ci"] = \
                _interval(restricted_steps(cs, t), _POSITIVE)
        entry["auc_per_seed"] = [s["auc"] for s in seeds]
        entry["auc"], entry["auc_seed_ci"] = _interval(entry["auc_per_seed"], _UNIT)
        out[method] = entry
    return out


def restricted_steps(cells: Sequence[dict], threshold: float = VERDICT_THRESHOLD) -> list[float]:
    """Per seed, steps to ``threshold`` success, a censored seed at its last evaluation."""
    out = []
    for c in cells:
        steps, success = [r["env_steps"] for r in c["curve"]], [r["eval_success"] for r in c["curve"]]
        hit = stats.first_crossing(steps, success, threshold)
        out.append(float(hit if hit is not None else steps[-1]))
    return out


# ----- rows ---------------------------------------------------------------------------
def _paper_method(method: str) -> str:
    return method.replace("RRT-Connect", "RRT-connect").replace(" (simplified)", "")


def planning_rows(groups: Mapping[str, Mapping[str, Sequence[dict]]], env_labels: Mapping[str, str],
                  reference: Mapping[tuple[str, str], Mapping[str, float]]) -> list[dict]:
    """Paper A's table rows: every (env, method) over its seeds, beside the paper's values."""
    rows = []
    for env, methods in groups.items():
        letter = env_labels.get(env, env)
        for method, cs in methods.items():
            ref = reference.get((letter, _paper_method(method)), {})
            rows.append({"env": letter, "method": method, **summarize_cells(cs),
                         "paper_planning_time_s": ref.get("planning_time_s"),
                         "paper_path_length_m": ref.get("path_length_m"),
                         "paper_success_rate": ref.get("success_rate")})
    return rows


def convergence_rows(groups: Mapping[str, Mapping[str, Sequence[dict]]]) -> list[dict]:
    """Paper B's table rows: convergence, success, offset cost and path length per method."""
    rows = []
    for env, methods in groups.items():
        conv = convergence(methods)
        for method, cs in methods.items():
            s = summarize_cells(cs)
            s["offset_cost_m"] = s.pop("final_offset_m")
            for suffix in ("_seed_ci", "_pooled_ci"):
                s[f"offset_cost_m{suffix}"] = s.pop(f"final_offset_m{suffix}")
            s["seed_offset_costs_m"] = s.pop(seed_values_key("final_offset_m"))
            rows.append({"env": env, "method": method, **conv.get(method, {}), **s})
    return rows


# ----- claims -------------------------------------------------------------------------
def _by_seed(cells: Sequence[dict]) -> dict:
    return {c["seed"]: c for c in cells}


def _matrix(cells: Sequence[dict], key: str, seeds: Sequence) -> np.ndarray:
    by = _by_seed(cells)
    return np.array([np.asarray(by[s]["per_query"][key], np.float64) for s in seeds])


def _paired(a: Sequence[dict], b: Sequence[dict], key: str, both_solved: bool = False):
    """(seeds, queries) arrays of ``key`` for ``a`` and ``b`` on their common seeds (a ``b``
    without seeds, a planner, is paired with every seed of ``a``); with ``both_solved``,
    NaN where either method failed the query."""
    if b[0]["seed"] is None:
        seeds = [c["seed"] for c in a]
        xa, xb = _matrix(a, key, seeds), _matrix(b, key, [None])
        sa, sb = _matrix(a, "success", seeds), _matrix(b, "success", [None])
        xb, sb = np.broadcast_to(xb, xa.shape), np.broadcast_to(sb, sa.shape)
    else:
        seeds = [c["seed"] for c in a if c["seed"] in _by_seed(b)]
        xa, xb = _matrix(a, key, seeds), _matrix(b, key, seeds)
        sa, sb = _matrix(a, "success", seeds), _matrix(b, "success", seeds)
    if both_solved:
        both = (sa > 0) & (sb > 0)
        xa, xb = np.where(both, xa, np.nan), np.where(both, xb, np.nan)
    return xa, xb


def _stack(pairs: Sequence[tuple[np.ndarray, np.ndarray]]):
    """Several envs' paired arrays side by side (seed row i of every env together)."""
    rows = min(p[0].shape[0] for p in pairs)
    return (np.concatenate([p[0][:rows] for p in pairs], axis=1),
            np.concatenate([p[1][:rows] for p in pairs], axis=1))


def _finite(x: float) -> float | None:
    return float(x) if x is not None and np.isfinite(x) else None


def _kilo(steps: float) -> str:
    return f"{steps / 1000:,.0f}k steps"


def _difference(x: np.ndarray, y: np.ndarray, relative: bool) -> float:
    sx, sy = stats.nanmean(x), stats.nanmean(y)
    if relative:
        return sx / sy - 1.0 if sy else math.nan
    return sx - sy


def combined_verdict(bootstrap: str, seed_level: str) -> str:
    """The bootstrap's verdict where the seed-level one agrees, else "not reproduced".

    With a handful of seeds a percentile bootstrap over seeds is too narrow (it sees only
    the few distinct seed multisets and shrinks their variance by (n-1)/n), so a
    bootstrap verdict stands only if the Student-t interval of the per-seed paired
    differences says the same; with one seed no claim is decided.
    """
    return bootstrap if bootstrap == seed_level else "not reproduced"


def bootstrap_claim(claim: str, env: str, a: np.ndarray, b: np.ndarray, direction: int, unit: str,
                    paper: str | None, *, relative: bool = False, scale: float = 100.0) -> dict:
    """A claim decided by ``stats.paired_bootstrap`` of ``a`` against ``b`` (``(seeds, queries)``),
    checked by the seed-level t interval of the per-seed differences (``combined_verdict``)."""
    r = stats.paired_bootstrap(a, b, resamples=BOOTSTRAP_RESAMPLES, seed=BOOTSTRAP_SEED,
                               confidence=CONFIDENCE, relative=relative)
    per_seed = [_difference(x, y, relative) for x, y in zip(a, b)]
    s = stats.seed_interval(per_seed, CONFIDENCE)
    boot, seed_level = stats.verdict(r.low, r.high, direction), stats.verdict(s.low, s.high, direction)
    return {"claim": claim, "env": env, "verdict": combined_verdict(boot, seed_level),
            "value": _finite(scale * r.difference), "ci": [_finite(scale * r.low), _finite(scale * r.high)],
            "unit": unit, "direction": direction, "paper": paper,
            "test": f"paired bootstrap: seeds, then queries within seed ({r.resamples} resamples)",
            "reversed_fraction": _finite(r.reversed), "bootstrap_verdict": boot,
            "seed_differences": [_finite(scale * x) for x in per_seed],
            "seed_ci": [_finite(scale * s.low), _finite(scale * s.high)], "seed_verdict": seed_level,
            "seeds": int(a.shape[0])}


def seed_claim(claim: str, env: str, a: Sequence[float], b: Sequence[float], direction: int, unit: str,
               paper: str | None, note: str = "") -> dict:
    """A claim decided by ``stats.seed_difference`` of seed-level values ``a`` against ``b``."""
    d = stats.seed_difference(a, b, CONFIDENCE)
    return {"claim": claim, "env": env, "verdict": stats.verdict(d.low, d.high, direction),
            "value": _finite(d.mean), "ci": [_finite(d.low), _finite(d.high)], "unit": unit,
            "direction": direction, "paper": paper,
            "test": "seed-level difference (Welch standard error, df = min seeds - 1)", "seeds": d.n,
            "note": note}


def _convergence_claim(claim: str, env: str, fast: Sequence[Sequence[dict]], slow: Sequence[Sequence[dict]],
                       paper: str | None) -> dict:
    """``fast`` claimed to reach VERDICT_THRESHOLD sooner than ``slow``; one cell list per env
    (several envs: each seed's restricted steps averaged over them)."""
    a = np.mean([restricted_steps(cs) for cs in fast], axis=0)
    b = np.mean([restricted_steps(cs) for cs in slow], axis=0)
    key = f"steps_to_{pct(VERDICT_THRESHOLD)}_success"
    reach = lambda groups: sum(curve_convergence(c["curve"])[key] is not None  # noqa: E731
                               for cs in groups for c in cs)
    total = lambda groups: sum(len(cs) for cs in groups)  # noqa: E731
    faster = 100.0 * (b.mean() - a.mean()) / b.mean() if b.mean() else math.nan
    note = (f"{_kilo(a.mean())} vs {_kilo(b.mean())}; runs reaching {round(100 * VERDICT_THRESHOLD)} %: "
            f"{reach(fast)}/{total(fast)} vs {reach(slow)}/{total(slow)}")
    out = seed_claim(claim, env, a, b, -1, f"env steps to {round(100 * VERDICT_THRESHOLD)} % success, restricted "
                     "mean (first minus second)", paper, note)
    out["seed_values"] = {"first": a.tolist(), "second": b.tolist()}
    out["fewer_steps_pct"] = _finite(faster)
    return out


def _table_value(reference, env_letters, method, key):
    vals = [reference.get((e, method), {}).get(key) for e in env_letters]
    return None if any(v is None for v in vals) else float(np.mean(vals))


def _success_paper(reference, letters, a, b):
    va, vb = _table_value(reference, letters, a, "success_rate"), _table_value(reference, letters, b, "success_rate")
    return None if va is None or vb is None else f"{100 * (va - vb):+.2f} points (Table 2)"


def _path_paper(reference, letters, a, b):
    va, vb = _table_value(reference, letters, a, "path_length_m"), _table_value(reference, letters, b, "path_length_m")
    return None if va is None or vb is None else f"{100 * (va / vb - 1):+.2f} % (Table 2)"


def paper_a_claims(groups: Mapping[str, Mapping[str, Sequence[dict]]], env_labels: Mapping[str, str],
                   reference: Mapping, claims: Mapping, ablation: Mapping[str, Sequence[dict]] | None = None,
                   ablation_env: str | None = None) -> list[dict]:
    """Every claim of paper A with its verdict, per env and over all envs (the abstract's
    figures are means over A, B, C; Table 2 gives the per-env ones).

    Claims: LSTM converges faster (LSTM-SAC vs SAC, LSTM-DDPG vs DDPG) and succeeds more
    often; SAC succeeds more often and plans shorter paths than DDPG; LSTM-SAC plans
    shorter paths than RRT-Connect (raw and simplified) and succeeds more often; with
    ``ablation`` (variant -> cells), every APF variant raises success over "apf off".
    """
    out: list[dict] = []
    envs = list(groups)
    scopes = [([e], env_labels.get(e, e)) for e in envs]
    if len(envs) > 1:
        scopes.append((envs, ", ".join(env_labels.get(e, e) for e in envs)))
    for scope, label in scopes:
        letters = [env_labels.get(e, e) for e in scope]

        def have(*methods):
            return all(m in groups[e] for e in scope for m in methods)

        def paired(a, b, key, both_solved=False):
            return _stack([_paired(groups[e][a], groups[e][b], key, both_solved) for e in scope])

        for lstm, mlp in ((METHOD_NAMES[a], METHOD_NAMES[b]) for a, b in LSTM_PAIRS):
            if not have(lstm, mlp):
                continue
            pair = f"{lstm} vs {mlp}"
            speed = claims["lstm_faster_pct"].get(pair)
            out.append(_convergence_claim(
                f"{lstm} converges faster than {mlp}", label, [groups[e][lstm] for e in scope],
                [groups[e][mlp] for e in scope],
                f"{speed:.2f} % fewer steps (abstract, all envs)" if speed is not None else None))
            gain = claims.get("lstm_success_gain_points", {}).get(pair)
            paper = (f"{gain:+.2f} points (abstract)" if gain is not None and len(scope) > 1
                     else _success_paper(reference, letters, lstm, mlp))
            out.append(bootstrap_claim(f"{lstm} succeeds more often than {mlp}", label,
                                       *paired(lstm, mlp, "success"), +1, "success points (first minus second)",
                                       paper))
        if have("SAC", "DDPG"):
            out.append(bootstrap_claim("SAC succeeds more often than DDPG", label, *paired("SAC", "DDPG", "success"),
                                       +1, "success points (first minus second)",
                                       _success_paper(reference, letters, "SAC", "DDPG")))
            out.append(bootstrap_claim("SAC plans shorter paths than DDPG", label,
                                       *paired("SAC", "DDPG", "path_length_m", True), -1,
                                       "% path length (first / second - 1, queries both solve)",
                                       _path_paper(reference, letters, "SAC", "DDPG"), relative=True))
        vs = claims["lstm_sac_vs_rrt_connect"]
        for base in ("RRT-Connect (simplified)", "RRT-Connect"):  # simplified: the main classical row
            if not have("LSTM-SAC", base):
                continue
            paper = (f"{-vs['path_shorter_pct']:+.2f} % (abstract, mean over A, B, C)" if len(scope) > 1
                     else _path_paper(reference, letters, "LSTM-SAC", "RRT-connect"))
            out.append(bootstrap_claim(f"LSTM-SAC plans shorter paths than {base}", label,
                                       *paired("LSTM-SAC", base, "path_length_m", True), -1,
                                       "% path length (first / second - 1, queries both solve)", paper,
                                       relative=True))
            if base == "RRT-Connect (simplified)":  # simplification leaves success as it is
                paper = (f"{vs['success_gain_points']:+.2f} points (abstract, mean over A, B, C)" if len(scope) > 1
                         else _success_paper(reference, letters, "LSTM-SAC", "RRT-connect"))
                out.append(bootstrap_claim(f"LSTM-SAC succeeds more often than {base}", label,
                                           *paired("LSTM-SAC", base, "success"), +1,
                                           "success points (first minus second)", paper))
    if ablation:
        label = env_labels.get(ablation_env, ablation_env)
        off = next((m for m in ablation if m.endswith("apf off")), None)
        for method, cs in ablation.items():
            if off is None or method == off or cs[0]["seed"] is None:
                continue
            out.append(bootstrap_claim(f"APF raises success: {method} vs {off}", label,
                                       *_paired(cs, ablation[off], "success"), +1,
                                       "success points (first minus second)", "raises success (abstract)"))
    return out


def paper_b_claims(groups: Mapping[str, Mapping[str, Sequence[dict]]], method: str = "PER-DDPG",
                   baselines: Sequence[str] = ("DDPG", "DQN")) -> list[dict]:
    """Paper B's claims for ``method`` against each baseline: converges faster, plans
    shorter paths, has a lower offset cost (final end-effector distance to the target)."""
    out = []
    for env, methods in groups.items():
        if method not in methods:
            continue
        for base in baselines:
            if base not in methods:
                continue
            a, b = methods[method], methods[base]
            out.append(_convergence_claim(f"{method} converges faster than {base}", env, [a], [b],
                                          "faster (abstract, no figure)"))
            out.append(bootstrap_claim(f"{method} plans shorter paths than {base}", env,
                                       *_paired(a, b, "path_length_m", True), -1,
                                       "% path length (first / second - 1, queries both solve)",
                                       "better paths (abstract, no figure)", relative=True))
            out.append(bootstrap_claim(f"{method} has a lower offset cost than {base}", env,
                                       *_paired(a, b, "final_offset_m"), -1,
                                       "mm final offset (first minus second)",
                                       "lower offset cost (abstract, no figure)", scale=1000.0))
    return out


def prior_claims(groups: Mapping[str, Mapping[str, Sequence[dict]]], env_labels: Mapping[str, str],
                 prior: str) -> list[dict]:
    """Per env, every learner against the APF prior followed alone on the same queries: a
    success the prior reaches with no learning is not a learning result (our rule, not a
    paper's claim)."""
    out = []
    for env, methods in groups.items():
        if prior not in methods:
            continue
        for method, cs in methods.items():
            if cs[0]["seed"] is None:  # planners and the prior itself: one run, nothing learned
                continue
            out.append(bootstrap_claim(f"{method} succeeds more often than the APF prior alone",
                                       env_labels.get(env, env), *_paired(cs, methods[prior], "success"), +1,
                                       "success points (first minus second)", None))
    return out
