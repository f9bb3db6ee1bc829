"""Benchmark: does exploring around the APF prior find the way to the target? Fixed policies, no learning.

A learner that explores with noise around what it does now can only learn a way in that
its noise sometimes finds. This measures, for fixed exploring policies, how often an
episode reaches the target on the same queries the learners are scored on (on a hard tier
the certified ones): the APF prior with Gaussian noise of ``--scales`` (standard
deviations in action units, the action box being [-1, 1] per joint, i.e. one unit is
``max_joint_step``), clipped to the box, drawn afresh every step (``noise``) or once per
episode and kept (``steady push``: a detour to one side, which white noise averages out),
and actions drawn uniformly from the box (``uniform``). Each query is run ``--draws`` times with independent noise; an episode
ends at its first success or collision or at the env's step limit, scored by
``evaluate.evaluate`` like every planner. Per policy: the success over all episodes, the
share of queries that at least one of the draws solves (what exploration could learn from),
and the collision share.

Writes ``benchmarks/results/exploration_<device>.json`` and its table (``.md``).

    python benchmarks/exploration.py                                  # citrus_dense and citrus_a
    python benchmarks/exploration.py --envs citrus_a --queries 16 --draws 2 --scales 0,0.5
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys
import time
from pathlib import Path

import mjx_picker  # first: sets the CPU XLA flag before jax starts
import jax
import jax.numpy as jnp
import numpy as np

from mjx_picker import evaluate as ev
from mjx_picker.bench import device_info, device_slug, versions, write_result

sys.path.insert(0, str(Path(__file__).resolve().parent))
from learning import CERTIFIED, evaluation_queries  # noqa: E402  (the learners' own queries)

RESULTS = Path(__file__).resolve().parent / "results"


@functools.lru_cache(maxsize=None)
def _apply(num_joints: int):
    """An exploring policy: params ``(scale, uniform, persistent)``; the carry is one key and
    one offset per episode. ``uniform`` > 0 draws the action uniformly from the box;
    otherwise the action is the prior (the observation's last ``num_joints`` entries) plus
    ``scale`` x a standard normal, clipped: drawn afresh every step, or with ``persistent``
    > 0 once per episode (at its first step) and kept, a steady push to one side. One
    function per arm size, so every policy shares one compiled rollout."""
    def apply(params, carry, obs, first):
        scale, uniform, persistent = params
        keys, offset = carry
        keys = jax.vmap(jax.random.split)(keys)
        keys, draw = keys[:, 0], keys[:, 1]
        noise = jax.vmap(lambda k: jax.random.normal(k, (num_joints,)))(draw)
        box = jax.vmap(lambda k: jax.random.uniform(k, (num_joints,), minval=-1.0, maxval=1.0))(draw)
        offset = jnp.where(first[:, None], noise, offset)
        push = jnp.where(persistent > 0, offset, noise)
        prior = obs[..., -num_joints:]
        action = jnp.where(uniform > 0, box, jnp.clip(prior + scale * push, -1.0, 1.0))
        return action, (keys, offset)
    return apply


@functools.lru_cache(maxsize=None)
def _carry(seed: int, num_joints: int):
    return lambda num: (jax.random.split(jax.random.PRNGKey(seed), num), jnp.zeros((num, num_joints)))


def exploring_planner(env_name: str, scale: float, uniform: bool = False, persistent: bool = False,
                      seed: int = 0) -> ev.PolicyPlanner:
    """The APF prior plus Gaussian noise of ``scale``, fresh every step or (``persistent``)
    one draw per episode, or with ``uniform`` uniform actions, as a planner: each episode its
    own noise, from ``seed``."""
    prior = ev.apf_planner(env_name)
    name = "uniform" if uniform else f"prior + {'steady push' if persistent else 'noise'} {scale:g}"
    return dataclasses.replace(prior, name=name, apply=_apply(prior.action_size),
                               params=tuple(jnp.float32(x) for x in (scale, uniform, persistent)),
                               initial_carry=_carry(seed, prior.action_size))


def repeated(queries: ev.Queries, draws: int) -> ev.Queries:
    """Every query ``draws`` times in a row (query i's draws at i * draws ... i * draws + draws - 1)."""
    return dataclasses.replace(queries, scenes=jax.tree.map(lambda x: np.repeat(np.asarray(x), draws, 0),
                                                            queries.scenes))


def measure(env: str, queries: ev.Queries, planner: ev.PolicyPlanner, draws: int) -> dict:
    t0 = time.perf_counter()
    result = ev.evaluate(planner, env, repeated(queries, draws), timed=False)
    success = np.asarray(result.per_query["success"], bool).reshape(len(queries), draws)
    collision = np.asarray(result.per_query["collision"], bool).reshape(len(queries), draws)
    scale, uniform, persistent = (float(x) for x in planner.params)
    return {"env": env, "policy": planner.name, "scale": None if uniform > 0 else scale, "persistent": persistent > 0,
            "queries": len(queries), "draws": draws, "episode_success": float(success.mean()),
            "queries_solved_by_a_draw": float(success.any(1).mean()),
            "episode_collision": float(collision.mean()), "seconds": time.perf_counter() - t0}


def table(records: list[dict]) -> str:
    rows = ["| env | policy | queries x draws | episodes reaching the target | queries some draw solves "
            "| episodes ending in a collision |", "|---|---|---|---|---|---|"]
    for r in records:
        rows.append(f"| {r['env']} | {r['policy']} | {r['queries']} x {r['draws']} | {100 * r['episode_success']:.1f} % "
                    f"| {100 * r['queries_solved_by_a_draw']:.1f} % | {100 * r['episode_collision']:.1f} % |")
    return "\n".join(rows) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default="citrus_dense,citrus_a")
    parser.add_argument("--queries", type=int, default=200, help="candidates per env (certified ones on a hard tier)")
    parser.add_argument("--draws", type=int, default=8, help="noise draws per query")
    parser.add_argument("--scales", default="0,0.1,0.3,1", help="noise standard deviations, in action units")
    parser.add_argument("--no-uniform", action="store_true", help="leave out the uniform policy")
    parser.add_argument("--certified", type=Path, default=CERTIFIED)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    if args.draws < 1:
        raise SystemExit(f"--draws must be >= 1, got {args.draws}")
    scales = [float(s) for s in args.scales.split(",") if s]
    if any(s < 0 for s in scales):
        raise SystemExit(f"--scales must be >= 0, got {args.scales}")
    info = device_info()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"exploration_{device_slug(info)}.json"
    records: list[dict] = []
    out = {"benchmark": "exploration", "device": info, "versions": versions(), "candidates": args.queries,
           "draws": args.draws, "records": records}
    for env in args.envs.split(","):
        queries, _ = evaluation_queries(env, args.queries, args.certified, 10.0, print)
        planners = ([exploring_planner(env, s) for s in scales]
                    + [exploring_planner(env, s, persistent=True) for s in scales if s > 0]
                    + ([] if args.no_uniform else [exploring_planner(env, 0.0, uniform=True)]))
        for planner in planners:
            records.append(measure(env, queries, planner, args.draws))
            r = records[-1]
            print(f"[{env}] {r['policy']:>18s}: episodes {r['episode_success']:.3f}, queries by a draw "
                  f"{r['queries_solved_by_a_draw']:.3f}, collisions {r['episode_collision']:.3f} ({r['seconds']:.1f} s)",
                  flush=True)
            write_result(path, out, table(records))
    print(table(records), end="")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
