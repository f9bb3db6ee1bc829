"""Command line: ``mjx-picker train | evaluate | reproduce | render | bench | envs``.

``mjx-picker train`` trains a learner at its preset (``mjx_picker.train.preset``) and
writes the metrics history as JSON; ``--quick`` is the small embedded default (SAC
on citrus_a, sized for a laptop CPU: about a minute). ``evaluate`` runs a trained
policy (from ``--checkpoint-dir``, or the APF prior alone with ``--apf``) and the OMPL
baselines on one fixed query set and prints the comparison. ``reproduce paper-a|paper-b``
regenerates a paper's table (``--quick``: a CPU smoke run). ``render`` draws a planned
path as PNG frames and an animation. ``bench`` measures environment steps per second.

Config overrides: ``--set field=value`` (repeatable, dotted for nested fields) or
``--config file.json|yaml`` holding a mapping of the same.

A usage error (a bad flag or config value, an unknown preset or environment, a
missing checkpoint) prints one line, ``mjx-picker: error: ...``, on stderr and exits
with status 2; anything else is a bug and keeps its traceback.

Every command keeps XLA's compiled programs in a per-user folder (JAX's persistent
compilation cache, ``~/.cache/mjx_picker/jax``), so a second run of the same command
skips most of its compilation; ``--no-compile-cache`` (or ``MJX_PICKER_COMPILE_CACHE=0``)
turns that off and ``--compile-cache-dir DIR`` (or ``MJX_PICKER_COMPILE_CACHE_DIR``)
moves it.
"""

from __future__ import annotations

import argparse
import os
import sys

import mjx_picker  # noqa: F401  (first: sets the CPU XLA flag before jax starts)
from mjx_picker._validate import ConfigError

USAGE_ERROR_STATUS = 2


class UsageError(Exception):
    """The command line asks for something that cannot be done (reported in one line, status 2)."""


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors as ``UsageError`` (one line) instead of usage text and exit."""

    def error(self, message: str):
        raise UsageError(f"{message} (see {self.prog} --help)")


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


def _load_config_file(path: str) -> dict:
    import json

    try:
        with open(path) as f:
            text = f.read()
    except OSError as err:
        raise UsageError(f"--config {path}: {err.strerror or err}") from None
    if path.endswith((".yaml", ".yml")):
        try:
            import yaml
        except ImportError:
            raise UsageError("a YAML --config needs PyYAML (pip install pyyaml); JSON needs nothing") from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise UsageError(f"--config {path}: not valid YAML ({' '.join(str(err).split())})") from None
    else:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise UsageError(f"--config {path}: not valid JSON ({err})") from None
    if not isinstance(data, dict):
        raise UsageError(f"--config {path}: expected a mapping of config fields, got {type(data).__name__}")
    return data


def _train_config(args):
    from mjx_picker.config_utils import apply_overrides, parse_assignments
    from mjx_picker.training import CPU_RUN, preset

    config = preset(args.algorithm, args.env, args.mode, **(CPU_RUN if args.quick else {}))
    overrides = _load_config_file(args.config) if args.config else {}
    overrides.update(parse_assignments(args.set))
    for name in ("num_envs", "total_steps", "seed", "checkpoint_dir", "devices"):
        if getattr(args, name, None) is not None:
            overrides[name] = getattr(args, name)
    return apply_overrides(config, overrides)


def _table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """A plain-text table: columns are (header, key, format)."""
    cells = [[h for h, _, _ in columns]] + [[format(r[k], f) if r.get(k) is not None else "-"
                                             for _, k, f in columns] for r in rows]
    widths = [max(len(c[i]) for c in cells) for i in range(len(columns))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in cells]
    return "\n".join([lines[0], "  ".join("-" * w for w in widths)] + lines[1:])


def train_header(config) -> str:
    """The first line of ``mjx-picker train``: what will run, with the steps it actually takes.

    A run is a whole number of evaluation chunks, so ``total_steps`` is rounded up to a
    multiple of ``steps_per_eval``; the line says so when that changes the number.
    """
    evals = f"{config.num_evals} evaluation{'s' if config.num_evals != 1 else ''}"
    if config.eval_at_start:
        evals += " after the initial policy's"
    line = (f"training {config.algorithm} on {config.env} ({config.mode or 'no'} mode): {config.num_envs} envs, "
            f"{config.trained_steps:,} env steps, {evals}")
    if config.trained_steps != config.total_steps:
        step = f"{config.rollout_length} step{'s' if config.rollout_length != 1 else ''}"
        line += (f" (total_steps {config.total_steps:,} rounded up to whole evaluation chunks of "
                 f"{config.steps_per_eval:,} steps = {config.iterations_per_eval} iterations x {config.num_envs} "
                 f"envs x {step}, from eval_interval {config.eval_interval:,}; lower eval_interval for a closer "
                 f"count)")
    return line


def _join_hosts(args) -> None:
    """``--coordinator/--num-processes/--process-id``: join a multi-host run before any jax work."""
    given = [n for n in ("coordinator", "num_processes", "process_id") if getattr(args, n) is not None]
    if not given:
        return
    if len(given) < 3:
        missing = sorted({"coordinator", "num_processes", "process_id"} - set(given))
        raise UsageError("--coordinator, --num-processes and --process-id go together; missing "
                         + ", ".join("--" + m.replace("_", "-") for m in missing))
    if args.num_processes < 1 or not 0 <= args.process_id < args.num_processes:
        raise UsageError(f"--process-id must be in [0, --num-processes={args.num_processes}), got {args.process_id}")
    from mjx_picker import parallel
    parallel.initialize_distributed(args.coordinator, args.num_processes, args.process_id)


def _cmd_train(args) -> int:
    from mjx_picker.training import save_history, train

    _join_hosts(args)
    config = _train_config(args)
    if args.resume and not config.checkpoint_dir:
        raise UsageError("--resume needs --checkpoint-dir DIR (the directory of the run to continue)")
    print(train_header(config), flush=True)
    result = train(config, resume=args.resume, overwrite=args.overwrite)
    print()
    print(_table(result.metrics, [("env steps", "env_steps", "d"), ("wall s", "wall_time", ".1f"),
                                  ("success", "eval_success", ".3f"), ("collision", "eval_collision", ".3f"),
                                  ("return", "eval_return", ".2f"), ("steps/s", "steps_per_second", ".3g")]))
    last = result.metrics[-1]
    print(f"final: eval success {last['eval_success']:.3f}, collision {last['eval_collision']:.3f}, "
          f"return {last['eval_return']:.3f}, {last['wall_time']:.1f} s", flush=True)
    if args.out:
        save_history(result, args.out)
        print(f"wrote {args.out}")
    return 0


def _planner(args):
    """The policy to evaluate or render: the APF prior, or the trained run saved in a checkpoint directory."""
    from mjx_picker import evaluate as ev
    from mjx_picker.training import CheckpointError, load_many

    if args.apf:
        return ev.apf_planner(args.env or "citrus_a")
    if not args.checkpoint_dir:
        raise UsageError("give --checkpoint-dir of a finished run (made by `mjx-picker train --checkpoint-dir DIR`), "
                         "or --apf for the APF prior alone")
    if not os.path.isdir(args.checkpoint_dir):
        raise UsageError(f"--checkpoint-dir {args.checkpoint_dir}: no such directory (a run's directory is made "
                         f"by `mjx-picker train --checkpoint-dir DIR`)")
    try:
        results = load_many(args.checkpoint_dir)  # never trains: a missing or empty directory is an error
    except CheckpointError as err:
        raise UsageError(str(err)) from None
    result = results[0]
    print(f"loaded the {result.config.algorithm} run on {result.config.env} from {args.checkpoint_dir}"
          + (f" (seed {result.config.seed} of {len(results)})" if len(results) > 1 else ""), flush=True)
    return ev.planner_from_result(result)


def _cmd_evaluate(args) -> int:
    import json

    from mjx_picker import evaluate as ev
    from mjx_picker import planners

    planner = _planner(args)  # first: a missing checkpoint fails before the queries compile
    env_name = (args.env or "citrus_a").removesuffix("_discrete")
    queries = ev.load_queries(args.queries_file) if args.queries_file else ev.make_queries(env_name, args.queries,
                                                                                          seed=args.query_seed)
    results = [ev.evaluate(planner, queries.env, queries)]
    names = [p for p in args.planners.split(",") if p]
    if names and not planners.available():
        print(planners.MISSING)
        names = []
    for name in names:
        results += planners.evaluate_planner(queries, planners.PlannerConfig(algorithm=name,
                                                                           time_limit_s=args.time_limit))
    rows = [{"method": r.method, **r.summary} for r in results]
    print()
    print(f"{queries.env}: {len(queries)} queries (seed {queries.seed})")
    print(_table(rows, [("method", "method", "s"), ("success", "success_rate", ".3f"),
                        ("collision", "collision_rate", ".3f"), ("path m", "path_length_m", ".3f"),
                        ("offset m", "final_offset_m", ".4f"), ("s/query", "planning_time_s", ".2e"),
                        ("latency s", "latency_s", ".2e")]))
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"env": queries.env, "queries": len(queries), "results": [r.to_dict(True) for r in results]},
                      f, indent=1, default=float)
        print(f"wrote {args.out}")
    return 0


def _cmd_render(args) -> int:
    import jax
    import numpy as np

    from mjx_picker import evaluate as ev
    from mjx_picker import planners, render

    policy = None if args.planner else _planner(args)  # first: a missing checkpoint fails before compiling
    env_name = (args.env or "citrus_a").removesuffix("_discrete")
    queries = ev.make_queries(env_name, args.query + 1, seed=args.query_seed)
    one = ev.Queries(env=queries.env, seed=queries.seed, scenes=jax.tree.map(lambda x: x[args.query:args.query + 1],
                                                                              queries.scenes))
    if args.planner:
        raw, simplified = planners.evaluate_planner(one, planners.PlannerConfig(algorithm=args.planner,
                                                                              time_limit_s=args.time_limit))
        result = simplified
        path = ev.densify(simplified.paths[0], 0.05) if len(simplified.paths[0]) else np.asarray(
            one.scenes.start_q)
    else:
        result = ev.evaluate(policy, one.env, one, keep_paths=True, latency_queries=1)
        path = result.paths[0]
    env = ev.query_env(one)
    scene = jax.tree.map(lambda x: x[0], one.scenes)
    out = render.render_path(env.robot, scene, path, args.out, backend=args.backend, max_frames=args.max_frames)
    s = result.summary
    print(f"{result.method} on {one.env} query {args.query}: success {s['success_rate']:.0f}, "
          f"path {s['path_length_m']:.3f} m; {len(out['frames'])} frames ({out['backend']}) in {args.out}, "
          f"animation {out['animation']}")
    return 0


def _cmd_reproduce(args) -> int:
    from mjx_picker.reproduce import cli as reproduce_cli

    return reproduce_cli.run(args, args.paper.removeprefix("paper-"))


def _add_train_args(p, default_algorithm="sac"):
    p.add_argument("--algorithm", default=default_algorithm, help="sac | lstm_sac | ddpg | lstm_ddpg | dqn | per_ddpg")
    p.add_argument("--env", default=None, help="default: citrus_a (grid_ur10 for per_ddpg)")
    p.add_argument("--quick", action="store_true", help="small embedded default for a CPU (training.CPU_RUN)")
    p.add_argument("--mode", choices=("paper", "residual"), default=None,
                   help="paper: APF in the reward only (the papers' method, the default); residual: the "
                        "learner's action is added to the APF prior (ours)")
    p.add_argument("--num-envs", dest="num_envs", type=int)
    p.add_argument("--steps", dest="total_steps", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--checkpoint-dir", dest="checkpoint_dir")
    p.add_argument("--devices", help="data parallelism: N devices or 'all' (default: one device, no mesh)")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override a config field, e.g. --set learner.critic_lr=1e-3, --set prioritized=false, "
                        "--set learner.hidden=[64,64] (repeatable)")
    p.add_argument("--config", help="a JSON or YAML file with a mapping of config overrides")


def _add_policy_args(p):
    _add_train_args(p)
    p.add_argument("--apf", action="store_true", help="the APF prior alone (no learning) as the policy")
    p.add_argument("--query-seed", type=int, default=0)
    p.add_argument("--time-limit", type=float, default=10.0, help="OMPL's budget per query (s)")


def _cache_parent() -> argparse.ArgumentParser:
    """The compilation-cache options every command takes."""
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("compilation cache")
    g.add_argument("--no-compile-cache", dest="no_compile_cache", action="store_true",
                   help="compile everything afresh and keep nothing (also MJX_PICKER_COMPILE_CACHE=0)")
    g.add_argument("--compile-cache-dir", dest="compile_cache_dir", metavar="DIR",
                   help="where compiled programs are kept (also MJX_PICKER_COMPILE_CACHE_DIR; default "
                        "$XDG_CACHE_HOME/mjx_picker/jax or ~/.cache/mjx_picker/jax)")
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mjx-picker", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    cache = [_cache_parent()]  # every command takes these
    p_train = sub.add_parser("train", parents=cache, help="train a learner at its preset")
    _add_train_args(p_train)
    again = p_train.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true", help="continue the run in --checkpoint-dir (same config)")
    again.add_argument("--overwrite", action="store_true",
                       help="start over in a --checkpoint-dir that holds a run (its checkpoints are deleted "
                            "once the new run has written its first)")
    p_train.add_argument("--out", help="write the config and metrics history here (JSON)")
    hosts = p_train.add_argument_group(
        "several hosts", "one process per host, each given the same --coordinator and --num-processes and its own "
        "--process-id (jax.distributed.initialize); use with --devices all")
    hosts.add_argument("--coordinator", metavar="HOST:PORT", help="address of process 0")
    hosts.add_argument("--num-processes", dest="num_processes", type=int)
    hosts.add_argument("--process-id", dest="process_id", type=int)
    p_train.set_defaults(func=_cmd_train)
    p_eval = sub.add_parser("evaluate", parents=cache, help="a policy and the OMPL baselines on one fixed query set")
    _add_policy_args(p_eval)
    p_eval.add_argument("--queries", type=int, default=100, help="number of queries")
    p_eval.add_argument("--queries-file", help="a query set saved by evaluate.save_queries (.npz)")
    p_eval.add_argument("--planners", default="rrt_connect,rrt", help="OMPL baselines, comma-separated ('' for none)")
    p_eval.add_argument("--out", help="write per-query results here (JSON)")
    p_eval.set_defaults(func=_cmd_evaluate)
    p_rep = sub.add_parser("reproduce", parents=cache, help="regenerate a paper's comparison table")
    p_rep.add_argument("paper", choices=("paper-a", "paper-b"))
    from mjx_picker.reproduce import cli as reproduce_cli
    reproduce_cli.add_arguments(p_rep, "a")
    p_rep.set_defaults(func=_cmd_reproduce)
    p_render = sub.add_parser("render", parents=cache, help="draw a planned path (PNG frames + animation)")
    _add_policy_args(p_render)
    p_render.add_argument("--query", type=int, default=0, help="which query of the seeded set")
    p_render.add_argument("--planner", choices=("rrt", "rrt_connect"), help="render an OMPL path instead")
    p_render.add_argument("--backend", default="auto", choices=("auto", "mujoco", "matplotlib"))
    p_render.add_argument("--max-frames", type=int, default=40)
    p_render.add_argument("--out", default="render", help="output folder")
    p_render.set_defaults(func=_cmd_render)
    p_envs = sub.add_parser("envs", parents=cache, help="list the registered environments")
    p_envs.set_defaults(func=_cmd_envs)
    p_bench = sub.add_parser("bench", parents=cache, help="environment steps per second under jit + vmap")
    p_bench.add_argument("--quick", action="store_true", help="small embedded default (citrus_a, 2^6..2^10)")
    p_bench.add_argument("--envs", default="citrus_a")
    p_bench.add_argument("--min-log2", type=int, default=10)
    p_bench.add_argument("--max-log2", type=int, default=14)
    p_bench.add_argument("--steps", type=int, default=20)
    p_bench.add_argument("--repeats", type=int, default=3)
    p_bench.set_defaults(func=_cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Runs one command; returns its exit status (2, with one line on stderr, for a usage error)."""
    from mjx_picker import _compile_cache

    try:
        args = build_parser().parse_args(argv)
        _compile_cache.from_environment(enabled=False if args.no_compile_cache else None,
                                        path=args.compile_cache_dir)
        return args.func(args)
    except (UsageError, ConfigError) as err:
        message = " ".join(str(err).split())
        print(f"mjx-picker: error: {message}", file=sys.stderr, flush=True)
        return USAGE_ERROR_STATUS


if __name__ == "__main__":
    sys.exit(main())
