"""The speed figures of one GPU call, beside their targets, as one table.

Reads the result files that ``open_measurements.sh`` writes for its speed stages
(``STAGES=env_2e20,per_cost,per_parts,latency,vs_brax,env_hard_tiers``) from one folder, and writes
``speed_summary_<device>.{json,md}`` there: for each figure the value measured, the target,
and whether it was met (``-`` for a figure measured for its cost, with no target). Files
that a stage did not write are left out of the table, not guessed.

    python benchmarks/speed_summary.py benchmarks/results/speed_h200
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mjx_picker.bench import device_slug, write_result

# The speed targets: env steps/s at 2^20 envs (each env), PER-DDPG's time per update over
# DDPG's, single-query latency with the early exit, ours over brax's SAC in env steps/s.
ENV_TARGET = 3e8
PER_TARGET = 1.2
LATENCY_TARGET_S = 2e-3
BRAX_TARGET = 3.0
# The hard tiers' env steps/s within this factor of their tree's, at 2^16 envs (each tier
# beside the tree it is built on).
HARD_TIER_SLOWDOWN = 2.0
HARD_TIER_BASES = {"citrus_dense": "citrus_a", "grid_ur10_dense": "grid_ur10"}


def _one(folder: Path, pattern: str) -> dict | None:
    files = sorted(folder.glob(pattern))
    if len(files) > 1:
        raise SystemExit(f"{folder}: more than one {pattern}: {[f.name for f in files]}")
    return json.loads(files[0].read_text()) if files else None


def rows(folder: Path) -> tuple[list[dict], dict | None]:
    """One row per figure found in ``folder``: ``figure``, ``value`` (text), ``target`` (text),
    ``met`` (bool), ``file``; and the device of the files (they must agree)."""
    out, devices = [], set()
    env = _one(folder, "env_throughput_*_2e20.json")
    if env:
        devices.add(json.dumps(env["device"], sort_keys=True))
        for r in env["rows"]:
            out.append({"figure": f"env steps/s, {r['env']}, 2^{r['num_envs'].bit_length() - 1} envs",
                        "value": f"{r['steps_per_second']:.3g}", "target": f">= {ENV_TARGET:.0e}",
                        "met": r["steps_per_second"] >= ENV_TARGET, "file": "env_throughput (2e20)"})
        prof = env.get("profile")
        if prof:  # where the step's time goes (evaluations/s of its parts alone; no target)
            out.append({"figure": (f"profile, {prof['env']}, 2^{prof['num_envs'].bit_length() - 1} envs: kinematics "
                                   f"alone {prof['kinematics']:.3g}/s, with the clearance "
                                   f"{prof['kinematics+clearance']:.3g}/s, the full step {prof['full_step']:.3g}/s; "
                                   "share of the step's time in kinematics and clearance"),
                        "value": f"{prof['full_step'] / prof['kinematics+clearance']:.2f}", "target": "-",
                        "met": None, "file": "env_throughput (2e20, profile)"})
    per = _one(folder, "train_throughput_*_per_ddpg_grid_ur10.json")
    if per:
        devices.add(json.dumps(per["device"], sort_keys=True))
        by = {t["algorithm"]: t for t in per["throughput"]}
        ratio = per["per_ddpg_update_cost_vs_ddpg"]
        out.append({"figure": (f"PER-DDPG / DDPG time per update, grid_ur10, {by['ddpg']['num_envs']} envs, "
                               f"batch {by['ddpg']['batch_size']} ({by['per_ddpg']['updates_per_second']:.0f} "
                               f"vs {by['ddpg']['updates_per_second']:.0f} updates/s)"),
                    "value": f"{ratio:.2f}x", "target": f"<= {PER_TARGET}x", "met": ratio <= PER_TARGET,
                    "file": "train_throughput (per_ddpg_grid_ur10)"})
    parts = _one(folder, "sumtree_*_per_parts.json")
    if parts:
        devices.add(json.dumps(parts["device"], sort_keys=True))
        for r in parts["rows"]:
            out.append({"figure": (f"SumTree round (sample, then write priorities) at 2^{r['capacity'].bit_length() - 1} "
                                   f"leaves, batch {r['batch']}: sample {r['ours_sample_us_per_round']:.0f} us + write "
                                   f"{r['ours_update_us_per_round']:.0f} us alone; flashbax's round takes "
                                   f"{r['ours_over_flashbax']:.1f}x ours"),
                        "value": f"{r['ours_us_per_round']:.0f} us", "target": "-", "met": None,
                        "file": "sumtree (per_parts)"})
    hard = _one(folder, "env_throughput_*_hard_tiers.json")
    if hard:
        devices.add(json.dumps(hard["device"], sort_keys=True))
        rate = {r["env"]: r for r in hard["rows"]}
        for name, r in rate.items():
            tier, _, option = name.partition("@")
            # A tier beside the tree it is built on (the target); an observation option beside
            # its tier without it (its cost, no target).
            base = tier if option else HARD_TIER_BASES.get(tier)
            if base not in rate:
                continue
            b = rate[base]
            ratio = r["steps_per_second"] / b["steps_per_second"]
            out.append({"figure": (f"env steps/s, {name} over {base}, 2^{r['num_envs'].bit_length() - 1} envs "
                                   f"({r['steps_per_second']:.3g} vs {b['steps_per_second']:.3g})"),
                        "value": f"{ratio:.2f}x", "target": "-" if option else f">= {1 / HARD_TIER_SLOWDOWN:.1f}x",
                        "met": None if option else ratio >= 1 / HARD_TIER_SLOWDOWN,
                        "file": "env_throughput (hard_tiers)"})
    lat = _one(folder, "planning_latency_*.json")
    if lat:
        devices.add(json.dumps(lat["device"], sort_keys=True))
        early, full = lat["rows"]["early"], lat["rows"]["full"]
        s = lat["settings"]
        out.append({"figure": (f"single-query latency, median of {s['queries']} {s['env']} queries, early exit "
                               f"({full['latency_s'] * 1e3:.2f} ms for the full {s['step_limit']}-step scan)"),
                    "value": f"{early['latency_s'] * 1e3:.2f} ms", "target": f"<= {LATENCY_TARGET_S * 1e3:.0f} ms",
                    "met": early["latency_s"] <= LATENCY_TARGET_S, "file": "planning_latency"})
    brax = _one(folder, "vs_brax_*.json")
    if brax:
        devices.add(json.dumps(brax["device"], sort_keys=True))
        by = {r["impl"]: r for r in brax["rows"]}
        ratio = by["ours"]["steady_steps_per_second"] / by["brax"]["steady_training_only_steps_per_second"]
        out.append({"figure": ("ours / brax SAC env steps/s (our steady rate, evaluations included, over "
                               "brax's training-only rate; whole run, compile included: "
                               f"{by['brax']['wall_time'] / by['ours']['wall_time']:.1f}x)"),
                    "value": f"{ratio:.2f}x", "target": f">= {BRAX_TARGET:.0f}x", "met": ratio >= BRAX_TARGET,
                    "file": "vs_brax"})
    if len(devices) > 1:
        raise SystemExit(f"{folder}: the files come from different devices: {sorted(devices)}")
    return out, json.loads(devices.pop()) if devices else None


def _met(met: bool | None) -> str:
    return "-" if met is None else "yes" if met else "no"


def table(records: list[dict], device: dict | None) -> str:
    card = device["device_kind"] if device else "-"
    lines = [f"| figure ({card}, one call) | measured | target | met |", "|---|---|---|---|"]
    lines += [f"| {r['figure']} | {r['value']} | {r['target']} | {_met(r['met'])} |" for r in records]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path)
    args = parser.parse_args(argv)
    records, device = rows(args.folder)
    if not records:
        raise SystemExit(f"{args.folder}: no speed result files")
    path = args.folder / f"speed_summary_{device_slug(device) if device else 'unknown'}.json"
    write_result(path, {"benchmark": "speed_summary", "device": device, "rows": records}, table(records, device))
    print(table(records, device), end="")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
