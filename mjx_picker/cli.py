"""Command line: ``mjx-picker train | envs | bench``.

``mjx-picker train`` trains a learner at its preset (``mjx_picker.train.preset``) and
writes the metrics history as JSON; ``--quick`` is the small embedded default (SAC
on citrus_a, sized for a laptop CPU: a few minutes, too short to learn the task).
``mjx-picker bench`` measures environment steps per second (see
``mjx_picker.bench``); its ``--quick`` runs in a couple of minutes on a CPU.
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


QUICK_TRAIN = dict(num_envs=64, total_steps=30_000, eval_interval=10_000, learning_starts=2_000,
                   buffer_size=100_000, scene_pool=256, eval_episodes=64)


def _cmd_train(args) -> int:
    import ast

    from mjx_picker.config_utils import apply_overrides
    from mjx_picker.train import preset, save_history, train

    config = preset(args.algorithm, args.env, **(QUICK_TRAIN if args.quick else {}))
    overrides = {}
    for item in args.set or []:
        key, _, value = item.partition("=")
        try:
            overrides[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            overrides[key] = value
    for name in ("num_envs", "total_steps", "seed", "checkpoint_dir"):
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    config = apply_overrides(config, overrides)
    print(f"training {config.algorithm} on {config.env}: {config.num_envs} envs, {config.total_steps} steps, "
          f"{config.num_evals} evaluations", flush=True)
    result = train(config, resume=args.resume)
    last = result.metrics[-1]
    print(f"final: eval success {last['eval_success']:.3f}, collision {last['eval_collision']:.3f}, "
          f"return {last['eval_return']:.3f}, {last['wall_time']:.1f} s", flush=True)
    if args.out:
        save_history(result, args.out)
        print(f"wrote {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mjx-picker", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p_train = sub.add_parser("train", help="train a learner at its preset")
    p_train.add_argument("--algorithm", default="sac", help="sac | lstm_sac | ddpg | lstm_ddpg | dqn | per_ddpg")
    p_train.add_argument("--env", default=None, help="default: citrus_a (grid_ur10 for per_ddpg)")
    p_train.add_argument("--quick", action="store_true", help="small embedded default for a CPU")
    p_train.add_argument("--num-envs", dest="num_envs", type=int)
    p_train.add_argument("--steps", dest="total_steps", type=int)
    p_train.add_argument("--seed", type=int)
    p_train.add_argument("--checkpoint-dir", dest="checkpoint_dir")
    p_train.add_argument("--resume", action="store_true", help="continue from --checkpoint-dir")
    p_train.add_argument("--set", action="append", metavar="FIELD=VALUE",
                         help="override a config field, e.g. --set learner.critic_lr=1e-3 (repeatable)")
    p_train.add_argument("--out", help="write the config and metrics history here (JSON)")
    p_train.set_defaults(func=_cmd_train)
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
