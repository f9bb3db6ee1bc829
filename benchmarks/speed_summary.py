"""The speed figures of one GPU call, beside their targets, as one table.

Reads the result files that ``open_measurements.sh`` writes for its speed stages
(``STAGES=env_2e20,per_cost,latency,vs_brax``) from one folder, and writes
``speed_summary_<device>.{json,md}`` there: for each figure the value measured, the target,
and whether it was met. Files that a stage did not write are left out of the table, not
guessed.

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


def table(records: list[dict], device: dict | None) -> str:
    card = device["device_kind"] if device else "-"
    lines = [f"| figure ({card}, one call) | measured | target | met |", "|---|---|---|---|"]
    lines += [f"| {r['figure']} | {r['value']} | {r['target']} | {'yes' if r['met'] else 'no'} |" for r in records]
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
