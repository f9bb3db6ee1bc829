"""Benchmark: can a policy of this observation imitate the planner's paths on unseen scenes?

A diagnostic of the hard tier, no reinforcement learning: behaviour cloning on the committed
demonstrations (the shortcut RRT-Connect paths of training scenes, seed 1), scored by
``evaluate.evaluate`` on the learners' own held-out certified queries (seed 0) and on the
training scenes themselves. The envs follow every demonstration once
(``demonstrations.transitions``: the observation of each step and the action that moves to
the next waypoint); an MLP (``--hidden``, ReLU, ``tanh`` output, the observations
standardised by the data's own mean and deviation) is fitted to those actions by mean squared
error with Adam, ``--seeds`` times (its initialisation and batches). Every cloned policy is
the deterministic planner of its MLP, like a learner's.

What it separates: if the clones solve the training scenes but not the held-out ones, the
demonstrations are too few for what the observation has to tell apart; if they solve neither,
the observation does not say where the opening is, or the paths are not a function of it
(the planner's paths are one of many, chosen at random); if they solve the held-out queries,
the observation and the architecture carry the way in, and what the RL learners lack is
finding it. Each ``--obs`` variant (``default``, or ``rays=K`` for ``obs_rays=K``) is
cloned from its own observations of the same paths; with ``--dart NOISE:DRAWS`` each is
cloned a second time from the paths plus DRAWS followings of them under Gaussian action
noise, every step labelled with the follower's own (noise-free) action, so the clone also
sees how to steer back to a path it has left (DART, Laskey et al. 2017). ``--tolerance``
first follows the paths under each noise scale: the share that still reaches the target says
how little room the shortcut paths leave an imitator's errors.

Writes ``benchmarks/results/imitation_<device>.json`` and its table (``.md``), each record as
it is done.

    python benchmarks/imitation.py                              # citrus_dense, default and 16 rays
    python benchmarks/imitation.py --steps 200 --seeds 1 --obs default --queries 8 --demos 16
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

import mjx_picker  # first: sets the CPU XLA flag before jax starts
import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjx_picker import evaluate as ev
from mjx_picker import planners, stats
from mjx_picker.agents.networks import MLP
from mjx_picker.bench import device_info, device_slug, versions, write_result
from mjx_picker.envs import make_env
from mjx_picker.training import demonstrations

sys.path.insert(0, str(Path(__file__).resolve().parent))
from learning import CERTIFIED, evaluation_queries  # noqa: E402  (the learners' own queries)

RESULTS = Path(__file__).resolve().parent / "results"
DEMOS = {"citrus_dense": CERTIFIED / "citrus_dense_demos_seed1_512.npz",
         "grid_ur10_dense": CERTIFIED / "grid_ur10_dense_demos_seed1_512.npz"}


def obs_overrides(variant: str) -> dict:
    """The env overrides of an observation variant: ``default`` (none) or ``rays=K``."""
    if variant == "default":
        return {}
    name, _, value = variant.partition("=")
    if name != "rays" or not value.isdigit() or int(value) < 1:
        raise SystemExit(f"--obs: a variant is 'default' or 'rays=K' with K >= 1, got {variant!r}")
    return {"obs_rays": int(value)}


@functools.lru_cache(maxsize=None)
def _network(hidden: tuple[int, ...], action_size: int) -> MLP:
    return MLP(layer_sizes=(*hidden, action_size))


@functools.lru_cache(maxsize=None)
def _apply(hidden: tuple[int, ...], action_size: int):
    """The clone as a planner's ``apply``: params ``(mlp, mean, std)``, no carry."""
    net = _network(hidden, action_size)

    def apply(params, carry, obs, first):
        del first
        mlp, mean, std = params
        return jnp.tanh(net.apply(mlp, (obs - mean) / std)), carry
    return apply


def _no_carry(num: int):
    del num
    return ()


def clone(obs: np.ndarray, actions: np.ndarray, hidden: tuple[int, ...], steps: int, batch_size: int,
          lr: float, seed: int) -> tuple[tuple, np.ndarray]:
    """An MLP fitted to ``actions`` (``(M, n)`` in [-1, 1]) from ``obs`` (``(M, F)``) by mean
    squared error of its ``tanh`` output, ``steps`` Adam steps on batches of ``batch_size``
    drawn with replacement; returns its params ``(mlp, mean, std)`` (the standardisation of
    ``obs`` folded in) and the loss of every step."""
    obs, actions = jnp.asarray(obs, jnp.float32), jnp.asarray(actions, jnp.float32)
    mean, std = obs.mean(0), obs.std(0) + 1e-6
    net = _network(tuple(hidden), actions.shape[1])
    key_init, key_batches = jax.random.split(jax.random.PRNGKey(seed))
    mlp = net.init(key_init, obs[:1])
    opt = optax.adam(lr)

    def loss_fn(p, x, y, mean, std):
        return jnp.mean(jnp.sum((jnp.tanh(net.apply(p, (x - mean) / std)) - y) ** 2, axis=-1))

    @jax.jit
    def fit(p, obs, actions, mean, std):  # the data as arguments, not as constants of the program
        def step(carry, key):
            p, s = carry
            idx = jax.random.randint(key, (batch_size,), 0, obs.shape[0])
            loss, grads = jax.value_and_grad(loss_fn)(p, obs[idx], actions[idx], mean, std)
            updates, s = opt.update(grads, s, p)
            return (optax.apply_updates(p, updates), s), loss
        (p, _), losses = jax.lax.scan(step, (p, opt.init(p)), jax.random.split(key_batches, steps))
        return p, losses

    mlp, losses = fit(mlp, obs, actions, mean, std)
    return (mlp, mean, std), np.asarray(losses)


def cloned_planner(env_name: str, overrides: dict, params: tuple, hidden: tuple[int, ...], env) -> ev.PolicyPlanner:
    return ev.PolicyPlanner(name="behaviour cloning", apply=_apply(tuple(hidden), env.action_size), params=params,
                            initial_carry=_no_carry, observation_size=env.observation_size,
                            action_size=env.action_size, discrete=False, env=env_name, env_overrides=dict(overrides))


def table(records: list[dict]) -> str:
    rows = ["| env | observation | data | demonstrations (steps) | seeds | final loss | training scenes solved % "
            "(per seed) | held-out queries solved %: mean [seed CI] (per seed) | held-out collisions % |",
            "|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        per = lambda xs: " / ".join(f"{100 * x:.1f}" for x in xs)  # noqa: E731
        ci = (f"[{100 * r['held_out_seed_ci'][0]:.1f}, {100 * r['held_out_seed_ci'][1]:.1f}]"
              if r["held_out_seed_ci"] else "[-]")
        rows.append(f"| {r['env']} | {r['obs']} | {r['data']} | {r['demonstrations']} ({r['transitions']}) "
                    f"| {len(r['seeds'])} "
                    f"| {np.mean(r['final_loss_per_seed']):.4f} | {100 * np.mean(r['train_success_per_seed']):.1f} "
                    f"({per(r['train_success_per_seed'])}) | {100 * r['held_out_success']:.1f} "
                    f"{ci} ({per(r['held_out_success_per_seed'])}) "
                    f"| {100 * np.mean(r['held_out_collision_per_seed']):.1f} |")
    return "\n".join(rows) + "\n"


def tolerance_table(rows_: list[dict]) -> str:
    rows = ["| following noise (action units) | demonstrations | followed to the target % |", "|---|---|---|"]
    rows += [f"| {r['noise']:g} | {r['demonstrations']} | {100 * r['success']:.1f} |" for r in rows_]
    return "\n".join(rows) + "\n"


def tables(out: dict) -> str:
    return table(out["records"]) + ("\n" + tolerance_table(out["tolerance"]) if out["tolerance"] else "")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="citrus_dense", choices=sorted(DEMOS))
    parser.add_argument("--obs", default="default,rays=16", help="observation variants, comma-separated")
    parser.add_argument("--file", type=Path, default=None,
                        help="the demonstrations (default: the committed set of --env, "
                             "benchmarks/results/certified/<env>_demos_seed1_512.npz)")
    parser.add_argument("--suffix", default="", help="appended to the result's file name")
    parser.add_argument("--queries", type=int, default=200, help="held-out candidates (the certified ones are kept)")
    parser.add_argument("--demos", type=int, default=None, help="use the first N demonstrations (default: all)")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--hidden", default="256,256")
    parser.add_argument("--steps", type=int, default=20_000, help="Adam steps")
    parser.add_argument("--batch-size", type=int, default=1024)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--train-scenes", type=int, default=200, help="training scenes scored")
    parser.add_argument("--tolerance", default="0,0.05,0.1,0.2,0.5",
                        help="noise scales (action units) the demonstrations are followed under, to see how "
                             "much they tolerate; empty: none")
    parser.add_argument("--dart", default="0.2:4", metavar="NOISE:DRAWS",
                        help="also clone each observation from the clean paths plus DRAWS followings under "
                             "NOISE, labelled with the follower's own action (DART); empty: not")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    for name in ("seeds", "steps", "batch_size", "train_scenes"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.demos is not None and args.demos < 1:
        raise SystemExit(f"--demos must be >= 1, got {args.demos}")
    hidden = tuple(int(h) for h in args.hidden.split(",") if h)
    tolerance = [float(x) for x in args.tolerance.split(",") if x]
    dart = None
    if args.dart:
        noise, _, draws = args.dart.partition(":")
        dart = (float(noise), int(draws or 1))
        if dart[0] <= 0 or dart[1] < 1:
            raise SystemExit(f"--dart: NOISE > 0 and DRAWS >= 1, got {args.dart!r}")
    if any(x < 0 for x in tolerance):
        raise SystemExit(f"--tolerance: scales must be >= 0, got {args.tolerance!r}")
    variants = [v for v in args.obs.split(",") if v]
    overrides_of = {v: obs_overrides(v) for v in variants}
    info = device_info()
    args.out.mkdir(parents=True, exist_ok=True)
    demos_file = args.file or DEMOS[args.env]
    demo_set = planners.load_certified(str(demos_file))  # the file's scenes, paths and clearance
    clearance = demo_set.clearance
    path = args.out / f"imitation_{device_slug(info)}{args.suffix}.json"
    records: list[dict] = []
    out = {"benchmark": "imitation", "device": info, "versions": versions(), "env": args.env,
           "demonstrations_file": demos_file.name, "demonstrations_clearance_m": clearance,
           "settings": {"hidden": list(hidden), "steps": args.steps, "batch_size": args.batch_size, "lr": args.lr,
                        "demos": args.demos, "queries": args.queries, "train_scenes": args.train_scenes,
                        "dart": list(dart) if dart else None},
           "tolerance": [], "records": records}
    held_out, _ = evaluation_queries(args.env, args.queries, CERTIFIED, 10.0, print)
    # the scenes cloned from, scored as queries
    train_q = ev.subset(demo_set.queries, list(range(min(args.train_scenes, len(demo_set.queries)))))
    loaded = {}  # per observation variant: its env, the demonstrations in it, their clean following
    jobs = [(v, None) for v in variants] + ([(v, dart) for v in variants] if dart else [])
    for variant, noisy in jobs:
        overrides = overrides_of[variant]
        t0 = time.perf_counter()
        first = variant not in loaded
        if first:
            env = make_env(args.env, **overrides)
            demos, _ = demonstrations.load(str(demos_file), env, args.env)
            if args.demos is not None:
                demos = jax.tree.map(lambda x: x[:args.demos], demos)
            loaded[variant] = (env, demos, demonstrations.transitions(env, demos))
        env, demos, clean = loaded[variant]
        if first and variant == variants[0]:
            for scale in tolerance:  # how much noise the paths tolerate (the observation plays no part)
                followed = demonstrations.transitions(env, demos, scale, jax.random.PRNGKey(7))
                out["tolerance"].append({"noise": scale, "demonstrations": len(demos),
                                         "success": float(np.asarray(followed.success).mean())})
                print(f"[{args.env}] followed under noise {scale:g}: success {out['tolerance'][-1]['success']:.3f}",
                      flush=True)
                write_result(path, out, tables(out))
        runs = [clean]
        if noisy is not None:
            runs += [demonstrations.transitions(env, demos, noisy[0], jax.random.PRNGKey(100 + d))
                     for d in range(noisy[1])]
        obs = np.concatenate([np.asarray(r.obs)[np.asarray(r.valid)] for r in runs])
        actions = np.concatenate([np.asarray(r.actions)[np.asarray(r.valid)] for r in runs])
        followed = float(np.asarray(runs[0].success).mean())
        data_name = f"paths (clearance {clearance:g} m)" + ("" if noisy is None else
                                                            f" + {noisy[1]} x noise {noisy[0]:g} (DART)")
        print(f"[{args.env} / {variant} / {data_name}] {len(demos)} demonstrations, {len(obs)} steps, followed to "
              f"the target {followed:.3f} ({time.perf_counter() - t0:.1f} s)", flush=True)
        rec = {"env": args.env, "obs": variant, "data": data_name, "env_overrides": overrides,
               "demonstrations": len(demos), "transitions": int(len(obs)), "followed_success": followed, "seeds": [],
               "final_loss_per_seed": [],
               "train_success_per_seed": [], "held_out_success_per_seed": [], "held_out_collision_per_seed": [],
               "held_out_path_m_per_seed": [], "fit_seconds_per_seed": []}
        records.append(rec)
        for seed in range(args.seeds):
            t0 = time.perf_counter()
            params, losses = clone(obs, actions, hidden, args.steps, args.batch_size, args.lr, seed)
            fit_s = time.perf_counter() - t0
            planner = cloned_planner(args.env, overrides, params, hidden, env)
            on_train = ev.evaluate(planner, args.env, train_q, timed=False)
            on_held = ev.evaluate(planner, args.env, held_out, timed=False)
            tail = losses[-max(1, len(losses) // 100):]
            rec["seeds"].append(seed)
            rec["final_loss_per_seed"].append(float(tail.mean()))
            rec["train_success_per_seed"].append(float(np.mean(on_train.per_query["success"])))
            rec["held_out_success_per_seed"].append(float(np.mean(on_held.per_query["success"])))
            rec["held_out_collision_per_seed"].append(float(np.mean(on_held.per_query["collision"])))
            solved = np.asarray(on_held.per_query["success"], bool)
            lengths = np.asarray(on_held.per_query["path_length_m"], np.float64)
            rec["held_out_path_m_per_seed"].append(float(lengths[solved].mean()) if solved.any() else None)
            rec["fit_seconds_per_seed"].append(fit_s)
            ci = stats.seed_interval(rec["held_out_success_per_seed"], bounds=(0.0, 1.0))
            rec["held_out_success"] = ci.mean
            rec["held_out_seed_ci"] = [ci.low, ci.high] if ci.n > 1 else None  # one seed: no interval
            rec["loss_curve"] = [float(x) for x in losses[:: max(1, len(losses) // 50)]]
            print(f"  seed {seed}: loss {rec['final_loss_per_seed'][-1]:.4f}, training scenes "
                  f"{rec['train_success_per_seed'][-1]:.3f}, held-out {rec['held_out_success_per_seed'][-1]:.3f} "
                  f"(collisions {rec['held_out_collision_per_seed'][-1]:.3f}; fit {fit_s:.1f} s)", flush=True)
            write_result(path, out, tables(out))
    print(tables(out), end="")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
