"""Command line: ``mjx-picker envs | bench``.

``mjx-picker bench`` measures environment steps per second (see
``mjx_picker.bench``); ``--quick`` is the small embedded default that runs in a
couple of minutes on a laptop CPU.
"""

from __future__ import annotations

import argparse
import sys

import mjx_picker  # noqa: F401  (first: sets the CPU XLA flag before jax starts)


def _cmd_envs(args) -> int:
    from mjx_picker.envs import list_envs, make_env

    print(f"{'name':>22s} {'robot':>11s} {'actions':>10s} {'obs':>4s} {'act':>4s} {'steps':>6s}")
    for name in list_envs():
        env = make_env(name)
        cfg = env.config
        print(f"{name:>22s} {cfg.robot:>11s} {cfg.action_mode:>10s} {env.observation_size:>4d} "
              f"{env.action_size:>4d} {cfg.max_steps:>6d}")
    return 0


def _cmd_bench(args) -> int:
    from mjx_picker.bench import device_info, env_throughput

    info = device_info()
    if args.quick:
        envs, log2s, steps, repeats = ["citrus_a"], [6, 8, 10], 10, 2
    else:
        log2s = range(args.min_log2, args.max_log2 + 1)
        envs, steps, repeats = args.envs.split(","), args.steps, args.repeats
    print(f"device: {info['device_kind']}; timing {', '.join(envs)} at 2^{min(log2s)}..2^{max(log2s)} envs "
          f"(the first call of each size compiles)", flush=True)
    rows = []
    for name in envs:
        rows += env_throughput(name, log2s, num_steps=steps, repeats=repeats,
                               log=lambda m: print(m, flush=True))
    print(f"\n{'env':>20s} {'num_envs':>10s} {'env steps/s':>12s}")
    for r in rows:
        print(f"{r['env']:>20s} {r['num_envs']:>10d} {r['steps_per_second']:>12.4g}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mjx-picker", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p_envs = sub.add_parser("envs", help="list the registered environments")
    p_envs.set_defaults(func=_cmd_envs)
    p_bench = sub.add_parser("bench", help="environment steps per second under jit + vmap")
    p_bench.add_argument("--quick", action="store_true", help="small embedded default (citrus_a, 2^6..2^10)")
    p_bench.add_argument("--envs", default="citrus_a")
    p_bench.add_argument("--min-log2", type=int, default=10)
    p_bench.add_argument("--max-log2", type=int, default=14)
    p_bench.add_argument("--steps", type=int, default=20)
    p_bench.add_argument("--repeats", type=int, default=3)
    p_bench.set_defaults(func=_cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
