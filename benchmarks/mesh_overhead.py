"""Benchmark: what a device mesh costs on one device (``TrainConfig.devices``).

Trains the same preset with ``devices=None`` (no mesh) and ``devices=1`` (a 1-device
``("data",)`` mesh, the ``shard_map`` path), alternating, in one process, and reports
env steps/s and gradient updates/s (the median over the chunks after the first, which
compiles) and the mesh's cost as the ratio of the two. With more than one device it adds
``devices="all"``.

Results: ``benchmarks/results/mesh_overhead_<device>.json``.

    python benchmarks/mesh_overhead.py                          # GPU: SAC on citrus_a at its preset
    python benchmarks/mesh_overhead.py --tiny                   # CPU smoke run
    python benchmarks/mesh_overhead.py --set num_envs=256 --set batch_size=1024 --chunk-steps 16384   # CPU-sized
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import mjx_picker  # first: sets the CPU XLA flag before jax starts
import jax
import numpy as np

from mjx_picker.bench import device_info, device_slug, versions
from mjx_picker.config_utils import parse_assignments
from mjx_picker.training import preset, train

RESULTS = Path(__file__).resolve().parent / "results"
TINY = dict(num_envs=16, batch_size=64, learning_starts=0, buffer_size=4096, scene_pool=32,
            eval_episodes=16, update_to_data=2.0)


def measure(config, chunks: int) -> dict:
    rows = []
    t0 = time.perf_counter()
    train(dataclasses.replace(config, total_steps=chunks * config.steps_per_eval, eval_at_start=False),  # chunks alone
          progress_fn=rows.append)
    steady = rows[1:] or rows
    return {"devices": config.devices, "wall_seconds": time.perf_counter() - t0,
            "steps_per_second": float(np.median([r["steps_per_second"] for r in steady])),
            "updates_per_second": float(np.median([r["updates_per_second"] for r in steady])),
            "chunks": len(rows)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algorithm", default="sac")
    parser.add_argument("--env", default="citrus_a")
    parser.add_argument("--chunk-steps", type=int, default=131_072, help="env steps per timed chunk")
    parser.add_argument("--chunks", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=2, help="alternating rounds of every setting")
    parser.add_argument("--tiny", action="store_true")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="TrainConfig override (e.g. a CPU-sized run)")
    parser.add_argument("--suffix", default="", help="appended to the result file's name")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    mjx_picker.compile_cache_from_environment()
    config = preset(args.algorithm, args.env, "paper" if not args.env.startswith("probe_") else None,
                    **{**(TINY if args.tiny else {}), **parse_assignments(args.set)},
                    eval_interval=256 if args.tiny else args.chunk_steps)
    settings = [None, 1] + (["all"] if len(jax.devices()) > 1 else [])
    info = device_info()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"mesh_overhead_{device_slug(info)}{'_tiny' if args.tiny else ''}{args.suffix}.json"
    out = {"benchmark": "mesh_overhead", "device": info, "versions": versions(), "tiny": args.tiny,
           "config": config.to_dict(), "runs": []}
    for _ in range(args.repeats):
        for devices in settings:
            run = measure(dataclasses.replace(config, devices=devices), args.chunks)
            out["runs"].append(run)
            print(f"devices={devices!s:>4}: {run['steps_per_second']:.4g} env steps/s, "
                  f"{run['updates_per_second']:.4g} updates/s", flush=True)
            path.write_text(json.dumps(out, indent=1))
    best = {str(d): max(r["steps_per_second"] for r in out["runs"] if r["devices"] == d) for d in settings}
    out["mesh_cost"] = best["None"] / best["1"] - 1.0  # > 0: the 1-device mesh is slower
    path.write_text(json.dumps(out, indent=1))
    print(f"1-device mesh vs no mesh: {100 * out['mesh_cost']:+.1f} % time per env step (best of "
          f"{args.repeats}); wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
