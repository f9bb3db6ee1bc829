"""Benchmark: training throughput of every learner, and LSTM-SAC's time to 95 % success.

Part 1 (throughput): for each algorithm, trains at its preset on ``--env`` (DQN on
the ``_discrete`` variant) for ``--chunks`` evaluation chunks and reports env steps/s
and gradient updates/s, the median over chunks after the first (which compiles).
Each chunk ends with an evaluation (16 episodes), included in the timing; the initial
policy's evaluation (``eval_at_start``) is switched off, so only chunks are timed.
``first_chunk_seconds`` runs from the ``train`` call to the end of the first chunk
(build, scene pools and compiles included; trees before ``eval_at_start`` counted from
the end of the build).
``per_ddpg`` (DDPG with prioritised replay) runs at DDPG's settings, and the table
ends with its cost per update relative to DDPG's.

Part 2 (time to success, ``--time-to-success``): trains LSTM-SAC (or
``--tts-algorithm``) at its preset until the evaluation success rate reaches
``--target`` or ``--max-seconds`` pass, and reports the wall time (from the call,
so scene sampling and compilation count) and the steps used; its curve starts with the
initial policy's evaluation at step 0.

Results: ``benchmarks/results/train_throughput_<device>.json``.

    python benchmarks/train_throughput.py --num-envs 64 --chunks 3            # CPU, small
    python benchmarks/train_throughput.py --time-to-success --max-seconds 120 # GPU
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import mjx_picker  # first: sets the CPU XLA flag before jax starts
import numpy as np

from mjx_picker.bench import device_info, device_slug, versions
from mjx_picker.config_utils import apply_overrides
from mjx_picker.train import ALGORITHMS, PRESET_ALIASES, preset, train

RESULTS = Path(__file__).resolve().parent / "results"


def _config(algorithm: str, env: str, overrides: dict, mode: str = "paper"):
    env_name = f"{env}_discrete" if algorithm == "dqn" else env
    return apply_overrides(preset(algorithm, env_name, mode), overrides)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="citrus_a")
    parser.add_argument("--mode", default="paper", choices=("paper", "residual"),
                        help="the presets' mode (results before the modes existed ran residual)")
    parser.add_argument("--algorithms", default=",".join(ALGORITHMS + tuple(PRESET_ALIASES)))
    parser.add_argument("--num-envs", type=int, default=None, help="default: the preset's")
    parser.add_argument("--batch-size", type=int, default=None, help="default: the preset's")
    parser.add_argument("--chunks", type=int, default=4, help="evaluation chunks per algorithm")
    parser.add_argument("--chunk-steps", type=int, default=None,
                        help="env steps per chunk (default 200 x num_envs, so the evaluation is a small part)")
    parser.add_argument("--time-to-success", action="store_true")
    parser.add_argument("--tts-algorithm", default="lstm_sac")
    parser.add_argument("--target", type=float, default=0.95)
    parser.add_argument("--max-seconds", type=float, default=120.0)
    parser.add_argument("--tts-overrides", default="{}", help="a Python dict of TrainConfig overrides")
    parser.add_argument("--skip-throughput", action="store_true")
    parser.add_argument("--suffix", default="")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    mjx_picker.compile_cache_from_environment()  # as the CLI: MJX_PICKER_COMPILE_CACHE=0 turns it off
    info = device_info()
    log = lambda msg: print(msg, flush=True)
    log(f"device: {info['device_kind']} ({info['platform']}), versions: {versions()}")
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"train_throughput_{device_slug(info)}{args.suffix}.json"
    result = {"benchmark": "train_throughput", "device": info, "versions": versions(), "env": args.env,
              "throughput": [], "time_to_success": None}

    def write():
        result["timestamp"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        path.write_text(json.dumps(result, indent=2))

    common = {}
    if args.num_envs:
        common["num_envs"] = args.num_envs
    if args.batch_size:
        common["batch_size"] = args.batch_size

    if not args.skip_throughput:
        log(f"{'algorithm':<10} {'num_envs':>8} {'batch':>6} {'upd/iter':>8} {'env steps/s':>12} {'updates/s':>10}")
        for algorithm in [a for a in args.algorithms.split(",") if a]:
            base = _config(algorithm, args.env, common, args.mode)
            chunk = args.chunk_steps or 200 * base.num_envs
            cfg = apply_overrides(base, {"eval_interval": chunk, "total_steps": chunk * args.chunks,
                                         "learning_starts": min(base.learning_starts, chunk // 2),
                                         "eval_episodes": 16, "eval_at_start": False})  # chunks alone
            rows = train(cfg, progress_fn=lambda row: None).metrics
            steady = rows[1:] or rows
            sps = float(np.median([r["steps_per_second"] for r in steady]))
            ups = float(np.median([r["updates_per_second"] for r in steady]))
            entry = {"algorithm": algorithm, "env": cfg.env, "num_envs": cfg.num_envs, "batch_size": cfg.batch_size,
                     "sequence_length": cfg.learner.sequence_length, "lstm_size": cfg.learner.lstm_size,
                     "hidden": list(cfg.learner.hidden), "updates_per_iteration": cfg.updates_per_iteration,
                     "env_steps_per_second": sps, "updates_per_second": ups,
                     "first_chunk_seconds": rows[0]["wall_time"], "chunk_steps": cfg.steps_per_eval}
            result["throughput"].append(entry)
            write()
            log(f"{algorithm:<10} {cfg.num_envs:>8} {cfg.batch_size:>6} {cfg.updates_per_iteration:>8} "
                f"{sps:>12.4g} {ups:>10.4g}")

    by_name = {e["algorithm"]: e for e in result["throughput"]}
    if "ddpg" in by_name and "per_ddpg" in by_name:
        ratio = by_name["ddpg"]["updates_per_second"] / by_name["per_ddpg"]["updates_per_second"]
        result["per_ddpg_update_cost_vs_ddpg"] = ratio
        write()
        log(f"per_ddpg costs {ratio:.2f}x ddpg per gradient update (sampling and priority writes included)")

    if args.time_to_success:
        overrides = dict(common, **eval(args.tts_overrides))  # noqa: S307 - a benchmark flag
        cfg = _config(args.tts_algorithm, args.env, overrides, args.mode)
        t0 = time.perf_counter()
        curve = []

        def progress(row):
            row = dict(row, since_call=time.perf_counter() - t0)
            curve.append(row)
            log(f"  {row['env_steps']:>11d} steps  {row['since_call']:7.1f}s  success {row['eval_success']:.3f}  "
                f"collision {row['eval_collision']:.3f}  return {row['eval_return']:8.3f}  "
                f"{row.get('steps_per_second', float('nan')):.3g} steps/s  "
                f"{row.get('updates_per_second', float('nan')):.3g} upd/s")  # none at step 0
            return row["eval_success"] >= args.target or row["since_call"] > args.max_seconds

        train(cfg, progress_fn=progress)
        reached = [r for r in curve if r["eval_success"] >= args.target]
        result["time_to_success"] = {
            "algorithm": args.tts_algorithm, "target": args.target, "config": cfg.to_dict(),
            "reached": bool(reached), "seconds": reached[0]["since_call"] if reached else None,
            "env_steps": reached[0]["env_steps"] if reached else None,
            "best_success": max(r["eval_success"] for r in curve), "curve": curve}
        write()
        if reached:
            log(f"{args.tts_algorithm}: {args.target:.0%} success after {reached[0]['since_call']:.1f} s "
                f"({reached[0]['env_steps']} env steps)")
        else:
            log(f"{args.tts_algorithm}: {args.target:.0%} success NOT reached in {args.max_seconds:.0f} s "
                f"(best {result['time_to_success']['best_success']:.3f})")
    log(f"wrote {path}")


if __name__ == "__main__":
    main()
