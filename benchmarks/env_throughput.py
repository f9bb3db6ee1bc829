"""Benchmark: environment steps per second under jit + vmap with random actions.

Runs ``mjx_picker.bench.env_throughput`` for each environment over batch sizes
2^min .. 2^max (see that module for the method) and writes
``benchmarks/results/env_throughput_<device>.json`` with the device, versions and
settings. ``--profile`` adds, for the first environment at the largest batch that
fit, the rate of MJX kinematics alone and of kinematics plus clearance, beside the
full step: where the time goes.

    python benchmarks/env_throughput.py                          # CPU defaults
    python benchmarks/env_throughput.py --max-log2 20 --profile  # on a GPU
    python benchmarks/env_throughput.py --envs citrus_a,citrus_a@obs_rays=16,citrus_dense  # peers, one run
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import mjx_picker  # first: sets the CPU XLA flag before jax starts
from mjx_picker.bench import device_info, device_slug, env_throughput, profile, versions

RESULTS = Path(__file__).resolve().parent / "results"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default="citrus_a,citrus_c,grid_ur10,citrus_a_discrete")
    parser.add_argument("--min-log2", type=int, default=10)
    parser.add_argument("--max-log2", type=int, default=None,
                        help="largest batch as a power of two (default: 14 on CPU, 20 on GPU)")
    parser.add_argument("--steps", type=int, default=None, help="steps per timed call (default 20 CPU, 100 GPU)")
    parser.add_argument("--log2-step", type=int, default=1, help="stride between batch exponents")
    parser.add_argument("--suffix", default="", help="appended to the result file's name")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    mjx_picker.compile_cache_from_environment()  # as the CLI: MJX_PICKER_COMPILE_CACHE=0 turns it off
    info = device_info()
    on_cpu = info["platform"] == "cpu"
    max_log2 = args.max_log2 if args.max_log2 is not None else (14 if on_cpu else 20)
    steps = args.steps if args.steps is not None else (20 if on_cpu else 100)
    log = lambda msg: print(msg, flush=True)
    log(f"device: {info['device_kind']} ({info['platform']}), versions: {versions()}")
    rows = []
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"env_throughput_{device_slug(info)}{args.suffix}.json"
    settings = {"steps_per_call": steps, "repeats": args.repeats, "seed": args.seed,
                "actions": "uniform random", "wrappers": "VmapWrapper+AutoResetWrapper"}

    def write(prof=None):
        result = {"benchmark": "env_throughput", "device": info, "versions": versions(), "settings": settings,
                  "rows": rows, "profile": prof, "timestamp": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        path.write_text(json.dumps(result, indent=2))
        return result

    for name in [e for e in args.envs.split(",") if e]:
        rows += env_throughput(name, range(args.min_log2, max_log2 + 1, args.log2_step), steps, args.repeats,
                               args.seed, log)
        write()  # after each environment, so an interrupted run keeps what it measured
    prof = None
    if args.profile and rows:
        first = rows[0]["env"]
        n = max(r["num_envs"] for r in rows if r["env"] == first)
        step_rate = max(r["steps_per_second"] for r in rows if r["env"] == first and r["num_envs"] == n)
        prof = {"env": first, "num_envs": n, "full_step": step_rate,
                **profile(first, n, steps, args.repeats, args.seed, log)}
    result = write(prof)
    log("")
    log(f"{'env':>20s} {'num_envs':>10s} {'steps/s':>12s}")
    for r in rows:
        log(f"{r['env']:>20s} {r['num_envs']:>10d} {r['steps_per_second']:>12.4g}")
    if prof:
        log(f"profile at {prof['num_envs']} envs of {prof['env']}: kinematics {prof['kinematics']:.4g}/s, "
            f"+clearance {prof['kinematics+clearance']:.4g}/s, full step {prof['full_step']:.4g}/s")
    log(f"wrote {path}")
    return result


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
