"""Benchmark: brax's SAC against mjx_picker's SAC on the same environment, in one run.

Trains ``brax.training.agents.sac.train`` and ``mjx_picker.train.train`` (with
``preset("sac", env)``) one after the other in the same process, with matched
settings, and reports for each the wall time of the whole call (compile, scene
sampling and evaluations included), env steps/s and gradient updates/s over the whole
run and in the steady state (from the end of the first evaluation period to the end
of the run, so compilation is left out but the later evaluations are in), and the
final deterministic evaluation return. The compilation cache stays off (the whole-call time
includes compilation on purpose). Writes
``benchmarks/results/vs_brax_<device>.json`` with the device, versions and settings.

How the settings are matched (both run on one device):

- ``num_envs``, ``batch_size``, hidden layer sizes (policy and twin critics), the
  discount, the Polyak rate ``tau``, the learning rate (brax has one for policy and
  critic; ours gets it as ``actor_lr`` and ``critic_lr``; the temperature's rate is
  brax's fixed 3e-4 for both), the initial temperature (1) and the target entropy
  (brax's ``-0.5 * action_size``: ours gets ``target_entropy_scale=0.5``).
- Gradient updates per iteration (one step of all ``num_envs`` environments):
  brax's ``grad_updates_per_step``; ours is ``update_to_data = updates * batch_size /
  num_envs`` with ``rollout_length=1``, which gives the same count.
- Environment steps: the run is ``evals`` evaluation periods of ``P`` iterations each
  (the requested steps rounded up), and the transitions collected before the first
  update (brax's ``min_replay_size``, our ``learning_starts``) are rounded up to a
  whole number of iterations that ``evals`` divides. Brax spends those iterations
  prefilling its buffer and then splits the rest into ``evals`` epochs, so both run
  exactly the same number of environment steps. (Brax's first update follows the
  prefill; ours comes in the iteration that reaches ``learning_starts``: ours makes
  one more iteration of updates. The counts reported are each trainer's own.)
- Replay capacity: brax's ``max_replay_size`` and our ``buffer_size`` (default: the
  whole run, brax's default, so neither buffer wraps; brax's buffer shifts all its
  contents on every insert once full).
- Evaluation: ``eval_episodes`` deterministic episodes (brax's ``num_eval_envs``
  with ``deterministic_eval=True``) after every period; brax also evaluates once
  before training. Episodes are ``env.max_episode_steps`` long for both (brax's
  ``episode_length``). Ours replays the same held-out scenes each time; brax's
  evaluator continues from its previous evaluation's final states, so the returns are
  a sanity check, not a comparison. The steady-state rates include the evaluations
  (ours runs inside the timed call); brax's own ``training/sps``, which leaves them
  out, is reported beside. With small runs the evaluations dominate.
- Scenes: brax's auto-reset returns every environment to its first state, so it
  trains on ``num_envs`` fixed scenes; ours restarts episodes from a pool of
  ``scene_pool`` pre-sampled scenes, set to ``num_envs`` here.

Differences that remain are the trainers' own: brax takes three gradient passes per
update (temperature, critics, actor) and we take one; brax jits the training loop
under ``pmap`` and runs its evaluation as a separate call, ours runs a whole
evaluation period (updates and evaluation) as one jitted call.

    python benchmarks/vs_brax.py                                   # CPU defaults
    python benchmarks/vs_brax.py --num-envs 16 --steps 2000 --batch-size 32   # a quick check
    python benchmarks/vs_brax.py --num-envs 2048 --steps 2000000   # on a GPU (the GPU defaults)
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import math
import sys
import time
import warnings
from pathlib import Path

import mjx_picker  # noqa: F401  (first: sets the CPU XLA flag before jax starts)

# isort: split
import jax
import jax.numpy as jnp
import numpy as np

from mjx_picker.bench import device_info, device_slug, versions

RESULTS = Path(__file__).resolve().parent / "results"
BRAX_ALPHA_LR = 3e-4  # brax's SAC fixes the temperature's Adam learning rate


def _device_put_replicated(x, devices):
    """``jax.device_put_replicated`` (removed in jax 0.10), which brax's SAC calls.

    Stacks every leaf ``len(devices)`` times along a new leading axis sharded over
    ``devices``: one ``(1, ...)`` shard per device, as brax's ``pmap``-ed training
    state and its ``_unpmap`` (``addressable_shards[0].data.squeeze(0)``) expect.
    """
    sharding = jax.sharding.NamedSharding(jax.sharding.Mesh(np.array(devices), ("d",)),
                                          jax.sharding.PartitionSpec("d"))
    return jax.tree.map(lambda a: jax.device_put(jnp.stack([jnp.asarray(a)] * len(devices)), sharding), x)


with warnings.catch_warnings():  # jax before 0.10 warns on access (deprecated there)
    warnings.simplefilter("ignore", DeprecationWarning)
    if not hasattr(jax, "device_put_replicated"):
        jax.device_put_replicated = _device_put_replicated

from brax.envs.base import Wrapper
from brax.training.agents.sac import networks as sac_networks
from brax.training.agents.sac import train as brax_sac

from mjx_picker.envs import make_env
from mjx_picker.train import preset
from mjx_picker.train import train as our_train


class KeepMetricKeys(Wrapper):
    """Carries metric keys the env's ``step`` does not set (brax's ``EvalWrapper`` adds ``reward``).

    Brax's evaluation scans ``step`` with ``state.metrics`` as part of the carry, so
    the keys must not change; our env's ``step`` returns its own reward terms only.
    No computation is added.
    """

    def step(self, state, action):
        nstate = self.env.step(state, action)
        return nstate.replace(metrics={**state.metrics, **nstate.metrics})


def plan(num_envs: int, steps: int, evals: int, learning_starts: int) -> dict:
    """Iteration counts both trainers run: ``evals`` periods of ``P`` iterations, ``K`` of prefill."""
    per_eval = math.ceil(math.ceil(steps / num_envs) / evals)
    prefill = math.ceil(learning_starts / (evals * num_envs)) * evals
    iterations = evals * per_eval
    return {"iterations": iterations, "iterations_per_eval": per_eval, "prefill_iterations": prefill,
            "total_steps": iterations * num_envs, "learning_starts": prefill * num_envs,
            "brax_epoch_iterations": (iterations - prefill) // evals}


def _steady(times: list[float], steps: list[int], updates: list[float]) -> dict:
    """Rates between the first and the last mark (cumulative ``steps``/``updates`` at ``times``)."""
    if len(times) < 2 or times[-1] <= times[0]:
        return {"steady_seconds": None, "steady_steps_per_second": None, "steady_updates_per_second": None}
    dt = times[-1] - times[0]
    return {"steady_seconds": dt, "steady_steps_per_second": (steps[-1] - steps[0]) / dt,
            "steady_updates_per_second": (updates[-1] - updates[0]) / dt}


def run_brax(s: dict, p: dict, log) -> dict:
    """brax's SAC with the matched settings; times every evaluation callback."""
    marks = []  # (seconds since start, env steps, metrics) per callback
    t0 = time.perf_counter()
    env = KeepMetricKeys(make_env(s["env"]))

    def progress(num_steps, metrics):
        t = time.perf_counter() - t0
        metrics = {k: float(np.mean(v)) for k, v in metrics.items()}
        marks.append((t, int(num_steps), metrics))
        log(f"  brax  steps {int(num_steps):>10d}  t {t:8.1f}s  eval return "
            f"{metrics.get('eval/episode_reward', float('nan')):9.3f}"
            + (f"  training sps {metrics['training/sps']:.4g}" if "training/sps" in metrics else ""))

    network_factory = functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=s["hidden"])
    brax_sac.train(
        environment=env, num_timesteps=p["total_steps"], episode_length=env.max_episode_steps, action_repeat=1,
        num_envs=s["num_envs"], num_eval_envs=s["eval_episodes"], learning_rate=s["lr"],
        discounting=s["gamma"], seed=s["seed"], batch_size=s["batch_size"], num_evals=s["evals"] + 1,
        normalize_observations=False, max_devices_per_host=1, reward_scaling=1.0, tau=s["tau"],
        min_replay_size=p["learning_starts"], max_replay_size=s["buffer_size"],
        grad_updates_per_step=s["updates_per_iteration"], deterministic_eval=True,
        network_factory=network_factory, progress_fn=progress)
    wall = time.perf_counter() - t0
    # Callbacks: one before training (step 0), then one after each epoch.
    after = [m for m in marks if m[1] > 0]
    epoch_updates = p["brax_epoch_iterations"] * s["updates_per_iteration"]
    updates = [epoch_updates * (i + 1) for i in range(len(after))]
    env_steps = after[-1][1]
    total_updates = updates[-1]
    # brax's own 'training/sps' times each epoch without its evaluation; over epochs 2.. :
    epoch_steps = p["brax_epoch_iterations"] * s["num_envs"]
    epoch_seconds = [epoch_steps / m[2]["training/sps"] for m in after[1:] if m[2].get("training/sps")]
    training_sps = len(epoch_seconds) * epoch_steps / sum(epoch_seconds) if epoch_seconds else None
    return {"impl": "brax", "wall_time": wall, "env_steps": env_steps, "updates": total_updates,
            "steps_per_second": env_steps / wall, "updates_per_second": total_updates / wall,
            "first_period_seconds": after[0][0],
            **_steady([m[0] for m in after], [m[1] for m in after], updates),
            "steady_training_only_steps_per_second": training_sps,
            "final_eval_return": after[-1][2].get("eval/episode_reward"),
            "evals": [{"env_steps": m[1], "wall_time": m[0], "eval_return": m[2].get("eval/episode_reward"),
                       "training_sps": m[2].get("training/sps")} for m in marks]}


def run_ours(s: dict, p: dict, log) -> dict:
    """mjx_picker's SAC with the matched settings; times every evaluation callback."""
    n, batch, upi = s["num_envs"], s["batch_size"], s["updates_per_iteration"]
    # residual: the env as the committed comparison ran it (the prior computed every step).
    config = preset(
        "sac", s["env"], "residual", num_envs=n, batch_size=batch, update_to_data=upi * batch / n, rollout_length=1,
        total_steps=p["total_steps"], eval_interval=p["iterations_per_eval"] * n, buffer_size=s["buffer_size"],
        learning_starts=p["learning_starts"], eval_episodes=s["eval_episodes"], scene_pool=n, seed=s["seed"],
        learner={"hidden": tuple(s["hidden"]), "actor_lr": s["lr"], "critic_lr": s["lr"],
                 "alpha_lr": BRAX_ALPHA_LR, "gamma": s["gamma"], "tau": s["tau"], "init_alpha": 1.0,
                 "target_entropy_scale": 0.5, "grad_clip": 0.0})
    assert config.updates_per_iteration == upi, (config.updates_per_iteration, upi)
    assert config.num_evals * config.steps_per_eval == p["total_steps"]
    marks = []  # (seconds since start, row) per callback
    t0 = time.perf_counter()

    def progress(row):
        t = time.perf_counter() - t0
        if "steps_per_second" not in row:  # the initial policy's evaluation, as brax's first callback
            log(f"  ours  steps {row['env_steps']:>10d}  t {t:8.1f}s  eval return {row['eval_return']:9.3f}  (initial)")
            return
        marks.append((t, row))
        log(f"  ours  steps {row['env_steps']:>10d}  t {t:8.1f}s  eval return {row['eval_return']:9.3f}  "
            f"chunk sps {row['steps_per_second']:.4g}")

    our_train(config, progress)
    wall = time.perf_counter() - t0
    # Updates in each chunk: its update rate times its duration.
    chunk_updates = [r["updates_per_second"] * config.steps_per_eval / r["steps_per_second"] for _, r in marks]
    updates = list(np.cumsum(chunk_updates))
    env_steps = marks[-1][1]["env_steps"]
    return {"impl": "ours", "wall_time": wall, "env_steps": env_steps, "updates": float(updates[-1]),
            "steps_per_second": env_steps / wall, "updates_per_second": float(updates[-1]) / wall,
            "first_period_seconds": marks[0][0],
            **_steady([m[0] for m in marks], [m[1]["env_steps"] for m in marks], updates),
            "final_eval_return": marks[-1][1]["eval_return"],
            "final_eval_success": marks[-1][1]["eval_success"],
            "evals": [{"env_steps": r["env_steps"], "wall_time": t, "eval_return": r["eval_return"],
                       "eval_success": r["eval_success"], "chunk_steps_per_second": r["steps_per_second"]}
                      for t, r in marks]}


def _fmt(x, spec=".4g"):
    return "-" if x is None else format(x, spec)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="citrus_a")
    parser.add_argument("--num-envs", type=int, default=None, help="default: 256 on CPU, 2048 on GPU")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--steps", type=int, default=None,
                        help="environment steps (rounded up to whole evaluation periods); "
                             "default: 20000 on CPU, 2000000 on GPU")
    parser.add_argument("--updates-per-iteration", type=int, default=1,
                        help="gradient updates per step of all environments (brax's grad_updates_per_step)")
    parser.add_argument("--hidden", default="256,256", help="hidden layer sizes of the policy and critics")
    parser.add_argument("--lr", type=float, default=3e-4, help="policy and critic learning rate")
    parser.add_argument("--gamma", type=float, default=0.99)
    parser.add_argument("--tau", type=float, default=0.005)
    parser.add_argument("--learning-starts", type=int, default=None,
                        help="transitions before the first update (rounded up, see above); "
                             "default: min(10000, steps // 10)")
    parser.add_argument("--buffer-size", type=int, default=None, help="replay capacity (default: the whole run)")
    parser.add_argument("--evals", type=int, default=4, help="evaluation periods (brax: num_evals = evals + 1)")
    parser.add_argument("--eval-episodes", type=int, default=128)
    parser.add_argument("--impls", default="brax,ours", help="which trainers to run, in this order")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--suffix", default="", help="appended to the result file's name")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    info = device_info()
    on_cpu = info["platform"] == "cpu"
    num_envs = args.num_envs or (256 if on_cpu else 2048)
    steps = args.steps or (20_000 if on_cpu else 2_000_000)
    learning_starts = args.learning_starts if args.learning_starts is not None else min(10_000, steps // 10)
    impls = [i for i in args.impls.split(",") if i]
    if any(i not in ("brax", "ours") for i in impls) or not impls:
        parser.error(f"--impls takes brax and/or ours, got {args.impls!r}")
    if args.evals < 1:
        parser.error("--evals must be >= 1")
    p = plan(num_envs, steps, args.evals, learning_starts)
    if p["prefill_iterations"] >= p["iterations_per_eval"]:
        parser.error(f"learning starts ({p['learning_starts']} steps once rounded) must come within the first "
                     f"evaluation period ({p['iterations_per_eval'] * num_envs} steps): lower --learning-starts "
                     f"or --evals, or raise --steps")
    buffer_size = args.buffer_size or p["total_steps"]
    s = {"env": args.env, "num_envs": num_envs, "batch_size": args.batch_size, "requested_steps": steps,
         "updates_per_iteration": args.updates_per_iteration,
         "our_update_to_data": args.updates_per_iteration * args.batch_size / num_envs,
         "hidden": [int(h) for h in args.hidden.split(",") if h], "lr": args.lr, "alpha_lr": BRAX_ALPHA_LR,
         "gamma": args.gamma, "tau": args.tau, "init_alpha": 1.0, "target_entropy": "-0.5 * action_size",
         "requested_learning_starts": learning_starts, "buffer_size": buffer_size, "evals": args.evals,
         "eval_episodes": args.eval_episodes, "scene_pool": num_envs, "seed": args.seed, "order": impls,
         "normalize_observations": False, "reward_scaling": 1.0, "devices_used": 1, **p,
         "steady_state": "from the end of the first evaluation period to the end of the run"}
    log = lambda msg: print(msg, flush=True)
    log(f"device: {info['device_kind']} ({info['platform']}), versions: {versions()}")
    log(f"{args.env}: {num_envs} envs x {p['iterations']} iterations = {p['total_steps']} steps "
        f"({args.evals} periods of {p['iterations_per_eval']}), learning starts at {p['learning_starts']}, "
        f"{args.updates_per_iteration} update(s) of {args.batch_size} per iteration")
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"vs_brax_{device_slug(info)}{args.suffix}.json"
    rows, ratios = [], {}

    def write():
        result = {"benchmark": "vs_brax", "device": info, "versions": versions(), "settings": s, "rows": rows,
                  "ours_over_brax": ratios or None,
                  "timestamp": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        path.write_text(json.dumps(result, indent=2))
        return result

    for impl in impls:
        log(f"{impl}:")
        rows.append((run_brax if impl == "brax" else run_ours)(s, p, log))
        write()  # after each trainer, so an interrupted run keeps what it measured
        gc.collect()
    by = {r["impl"]: r for r in rows}
    if "brax" in by and "ours" in by:
        b, o = by["brax"], by["ours"]
        for key in ("steps_per_second", "updates_per_second", "steady_steps_per_second",
                    "steady_updates_per_second"):
            ratios[key] = o[key] / b[key] if o[key] and b[key] else None
        ratios["wall_time"] = o["wall_time"] / b["wall_time"]
        # The headline, conservative for us: our steady rate with our evaluations inside,
        # against brax's training-only rate (its evaluations, which can dominate, left out).
        bt = b.get("steady_training_only_steps_per_second")
        ratios["steady_vs_brax_training_only"] = (o["steady_steps_per_second"] / bt
                                                  if bt and o["steady_steps_per_second"] else None)
    result = write()
    log("")
    log(f"{'implementation':>14s} {'wall s':>9s} {'env steps':>10s} {'updates':>9s} {'steps/s':>10s} "
        f"{'updates/s':>10s} {'steady steps/s':>15s} {'steady upd/s':>13s} {'final return':>13s}")
    for r in rows:
        log(f"{r['impl']:>14s} {r['wall_time']:>9.1f} {r['env_steps']:>10d} {r['updates']:>9.0f} "
            f"{r['steps_per_second']:>10.4g} {r['updates_per_second']:>10.4g} "
            f"{_fmt(r['steady_steps_per_second']):>15s} {_fmt(r['steady_updates_per_second']):>13s} "
            f"{_fmt(r['final_eval_return'], '.3f'):>13s}")
    if ratios:
        log(f"ours/brax env steps/s ratio: {_fmt(ratios['steady_vs_brax_training_only'], '.3g')} "
            f"(our steady rate with evaluations vs brax's training-only rate), "
            f"{_fmt(ratios['steady_steps_per_second'], '.3g')} (both steady, evaluations included), "
            f"{_fmt(ratios['steps_per_second'], '.3g')} (whole run, compile included)")
    if "brax" in by and by["brax"]["steady_training_only_steps_per_second"]:
        log(f"brax's own training/sps (epochs 2.., evaluation left out): "
            f"{by['brax']['steady_training_only_steps_per_second']:.4g}")
    log(f"wrote {path}")
    return result


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
