"""Shared command line of ``benchmarks/reproduce_paper_{a,b}.py`` and ``mjx-picker reproduce``."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

DEFAULT_OUT = Path("benchmarks") / "results"


def add_arguments(parser: argparse.ArgumentParser, paper: str) -> None:
    from mjx_picker import reproduce as rp

    a = paper == "a"
    parser.add_argument("--quick", action="store_true",
                        help="CPU smoke run: minutes, 1 seed, short training (marked as such in every output)")
    parser.add_argument("--envs", default=None,
                        help=f"comma-separated (default {'citrus_a,citrus_b,citrus_c' if a else 'grid_ur10'})")
    parser.add_argument("--algorithms", default=None,
                        help=f"comma-separated (default {','.join(rp.PAPER_A_ALGORITHMS if a else rp.PAPER_B_ALGORITHMS)})")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per (env, algorithm), vmapped (default 5)")
    parser.add_argument("--steps", type=int, default=None, help="env steps per run (default: the preset's)")
    parser.add_argument("--num-envs", type=int, default=None)
    parser.add_argument("--eval-interval", type=int, default=None)
    parser.add_argument("--queries", type=int, default=None, help="planning queries per env (default 200)")
    parser.add_argument("--jobs", type=int, default=None,
                        help="worker processes sharing the device, each taking a share of the cells "
                             "(compilation dominates on a GPU; 3-4 overlap it). Default 1")
    if a:
        parser.add_argument("--planners", default=None, help="comma-separated: rrt_connect,rrt ('' to skip)")
        parser.add_argument("--time-limit", type=float, default=None, help="OMPL's budget per query (s)")
        parser.add_argument("--residual-algorithms", default=None,
                            help="comma-separated learners also trained in residual mode beside a paper-mode "
                                 "table, as rows of their own (default lstm_sac,sac; '' for none)")
        parser.add_argument("--no-ablation", action="store_true", help="skip the APF ablation")
        parser.add_argument("--ablation-algorithm", default=None)
    parser.add_argument("--certify-s", type=float, default=None,
                        help="hard tiers: RRT-Connect's budget per candidate query of the certified set (default 10)")
    parser.add_argument("--certified", type=Path, default=None,
                        help="folder of certified sets to reuse where one holds the same candidates and budget "
                             f"(default {DEFAULT_OUT / 'certified'} where it exists)")
    parser.add_argument("--set", action="append", metavar="FIELD=VALUE", default=[],
                        help="TrainConfig override for every run, e.g. --set learner.critic_lr=1e-3")
    parser.add_argument("--mode", choices=("paper", "residual"), default=None,
                        help="the learners' mode (default paper: the papers' method; residual: our extension, "
                             "with no --residual-algorithms rows beside)")
    parser.add_argument("--analysis-only", action="store_true",
                        help="rebuild the tables from the finished cells of --out: nothing is trained or planned; "
                             "a missing cell, or one made with other settings, is an error naming it")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="results folder")


def config_from_args(args, paper: str):
    from mjx_picker import reproduce as rp
    from mjx_picker.config_utils import parse_assignments

    spec = rp.PAPERS[paper]
    base = {**spec.defaults, **(spec.quick if args.quick else {})}
    split = lambda s: tuple(x for x in s.split(",") if x)  # noqa: E731
    if args.envs is not None:
        base["envs"] = split(args.envs)
    if args.algorithms is not None:
        base["algorithms"] = split(args.algorithms)
    for flag, field in (("mode", "mode"), ("seeds", "seeds"), ("steps", "total_steps"), ("num_envs", "num_envs"),
                        ("eval_interval", "eval_interval"), ("queries", "queries"), ("jobs", "jobs")):
        if getattr(args, flag) is not None:
            base[field] = getattr(args, flag)
    if paper == "a":
        if args.planners is not None:
            base["planners"] = split(args.planners)
        if args.residual_algorithms is not None:
            base["residual_algorithms"] = split(args.residual_algorithms)
        elif base.get("mode") == "residual":  # a residual table has no residual rows beside it
            base["residual_algorithms"] = ()
        if args.time_limit is not None:
            base["planner_time_limit_s"] = args.time_limit
        if args.no_ablation:
            base["ablation"] = False
        if args.ablation_algorithm:
            base["ablation_algorithm"] = args.ablation_algorithm
    if args.certify_s is not None:
        base["certify_time_limit_s"] = args.certify_s
    certified = args.certified if args.certified is not None else DEFAULT_OUT / "certified"
    if args.certified is not None or certified.is_dir():
        base["certified_dir"] = str(certified)
    if args.analysis_only:
        base["analysis_only"] = True
    base["train_overrides"] = {**base.get("train_overrides", {}), **parse_assignments(args.set)}
    return rp.ReproduceConfig(**base)


def run(args, paper: str) -> int:
    from mjx_picker import reproduce as rp

    cfg = config_from_args(args, paper)
    if cfg.jobs > 1:
        import os
        # Workers share the device: no process may grab most of its memory up front
        # (read when JAX first touches the device, which has not happened yet here).
        os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    args.out.mkdir(parents=True, exist_ok=True)
    log = lambda m: print(m, flush=True)  # noqa: E731
    if cfg.quick:
        log("SMOKE RUN (--quick): tiny training on a CPU; numbers show the pipeline works, not the methods' quality")
    log(f"settings: {dataclasses.asdict(cfg)}")
    rp.run_paper(rp.PAPERS[paper], cfg, args.out, log)
    return 0


def script_main(paper: str, doc: str, argv=None) -> int:
    """``main`` of ``benchmarks/reproduce_paper_<paper>.py`` (with the compilation cache, as the CLI)."""
    from mjx_picker import compile_cache_from_environment

    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser, paper)
    args = parser.parse_args(argv)
    compile_cache_from_environment()
    return run(args, paper)
