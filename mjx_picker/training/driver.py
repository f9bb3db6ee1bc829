"""The host side of a run: ``train``, ``train_many``, ``load`` and what they return.

``train`` drives the chunk function of ``training.loop`` from the host, so that it can
report progress, checkpoint and stop on a NaN between chunks; ``train_many`` does the
same for several seeds at once (``vmap`` over the whole run on one device); ``load``
restores a finished run from its checkpoint directory without training.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import os
import sys
import threading
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_picker import agents, parallel
from mjx_picker._validate import ConfigError, check_int_range
from mjx_picker.training.checkpoints import CheckpointError, Checkpoints, CheckpointWarning
from mjx_picker.training.config import TrainConfig, preset
from mjx_picker.training.loop import (RunnerState, Setup, build, check_memory, nonfinite_leaf_names, pool_shapes,
                                     reshard_replay, runner_shapes)

_LOG = logging.getLogger(__name__)


@dataclasses.dataclass
class TrainResult:
    """What ``train`` (and ``load``) return.

    Attributes:
      config: the run's config.
      params: the policy parameters (the actor's, or the Q-network's for DQN).
      agent_state: the full learner state (critics, targets, optimisers).
      policy: ``policy(obs, carry=None, first=None) -> (action, carry)`` on a batch of
        observations, deterministic, jitted; ``carry`` is the LSTM state (None: fresh).
      metrics: one dict per evaluation (see ``history``; ``wall_time`` counts seconds
        from the call, start-up included): with ``config.eval_at_start``
        first the initial policy's at ``env_steps`` 0 (evaluation keys only: no
        throughput, training or loss keys), then one per evaluation chunk.
      agent: the learner's pure functions.
      env: the training environment.
      best_env_steps: with ``config.keep_best``, the env step of the evaluation whose
        policy ``params`` holds (None: the last policy).
    """

    config: TrainConfig
    params: Any
    agent_state: Any
    policy: Callable[..., tuple[jax.Array, Any]]
    metrics: list[dict]
    agent: agents.Agent | None = None
    env: Any = None
    best_env_steps: int | None = None

    def history(self, key: str) -> np.ndarray:
        """One metric over the evaluations, e.g. ``history("eval_success")``."""
        return np.array([m.get(key, np.nan) for m in self.metrics])

    def last_policy(self) -> TrainResult:
        """This result with the run's last policy (the one ``agent_state`` holds): itself,
        unless ``config.keep_best`` kept an earlier one."""
        if self.best_env_steps is None:
            return self
        params = self.agent.policy_params(self.agent_state)
        return dataclasses.replace(self, params=params, policy=_policy_fn(self.agent, params), best_env_steps=None)


class TrainingDiverged(RuntimeError):
    """A loss or the learner state became NaN or infinite.

    Attributes:
      step: the environment step after which the first bad update ran.
      checkpoint_step: the last good checkpoint of this run (None: none was kept).
      quantities: what became non-finite, e.g. ``["critic_loss (inf)"]`` or
        ``["learner state .critic_opt[0].nu['params']['head']['Dense_2']['kernel']"]``.
    """

    def __init__(self, message: str, step: int, checkpoint_step: int | None, quantities: Sequence[str] = ()):
        super().__init__(message)
        self.step = step
        self.checkpoint_step = checkpoint_step
        self.quantities = list(quantities)


def _row(config: TrainConfig, out, env_steps: int, wall: float, chunk_seconds: float, seed_axis: bool):
    """Host-side metrics of one chunk (means over seeds when ``seed_axis``)."""
    out = jax.tree.map(np.asarray, out)
    it = out["iterations"]
    runs = np.size(it["updated"]) // config.iterations_per_eval
    updates = float(np.sum(it["updated"])) / runs * config.updates_per_iteration
    n = np.shape(it["episodes"])[0] if seed_axis else 1

    def per_run(v, dtype=None):  # one row a seed (one row in all without a seed axis)
        return np.asarray(v, dtype).reshape(n, -1)

    def mean(total, count):
        return float(total / count) if count else float("nan")

    episodes = per_run(it["episodes"]).sum(1)
    sums = {f"train_{name}": per_run(it[f"{name}_sum"], np.float64).sum(1) for name in ("return", "success", "collision")}
    row = {"env_steps": env_steps, "wall_time": wall,
           "steps_per_second": config.steps_per_eval / chunk_seconds,
           "updates_per_second": updates / chunk_seconds,
           "train_episodes": int(episodes.sum()),
           **{k: mean(v.sum(), episodes.sum()) for k, v in sums.items()}}
    row.update(_eval_values(out["eval"], seed_axis))
    for k, v in it["losses"].items():
        row[k] = _loss_mean(v)
    if seed_axis:  # each seed's own training figures beside its evaluation's (``per_seed``)
        per = row["per_seed"]
        per["train_episodes"] = [int(e) for e in episodes]
        per.update({k: [mean(x, e) for x, e in zip(v, episodes)] for k, v in sums.items()})
        per.update({k: [_loss_mean(x) for x in per_run(v)] for k, v in it["losses"].items()})
    return row


def _loss_mean(v) -> float:
    """The mean of a loss over a chunk's updates, NaN (iterations that did not update) left out."""
    v = np.asarray(v, np.float64)  # in float64: a mean of large finite float32 losses must not overflow to inf
    return float(np.nanmean(v)) if np.any(~np.isnan(v)) else float("nan")


def _eval_values(evaluation, seed_axis: bool) -> dict:
    """An evaluation's metrics (means over seeds when ``seed_axis``, and then ``per_seed``)."""
    evaluation = jax.tree.map(np.asarray, evaluation)
    values = {k: float(np.mean(v)) for k, v in evaluation.items()}
    if seed_axis:
        values["per_seed"] = {k: v.tolist() for k, v in evaluation.items()}
    return values


def _first_nonfinite(iterations: Mapping[str, Any]) -> tuple[int, list[str], bool] | None:
    """The first iteration with a non-finite loss or learner state: (index, the losses, whether the state).

    ``iterations`` holds per-iteration arrays (leading seed axis for ``train_many``);
    skipped iterations hold NaN losses and are not counted.
    """
    updated = np.asarray(iterations["updated"])
    state_bad = ~np.asarray(iterations["state_finite"])
    bad_loss = {k: ~np.isfinite(v) & updated for k, v in
                ((k, np.asarray(v)) for k, v in iterations["losses"].items())}
    bad = state_bad.copy()
    for v in bad_loss.values():
        bad |= v
    if bad.ndim > 1:  # (seeds, iterations)
        bad, state_bad = bad.any(axis=0), state_bad.any(axis=0)
    if not bad.any():
        return None
    i = int(np.argmax(bad))
    losses = []
    for k, hit in bad_loss.items():
        hit = hit[..., i]
        if hit.any():
            values = np.asarray(iterations["losses"][k])[..., i][hit]
            losses.append(f"{k} ({'nan' if np.isnan(values).any() else 'inf'})")
    return i, losses, bool(state_bad[i])


def default_progress(total: int) -> Callable[[dict], None]:
    """A tqdm bar when interactive, else one line per evaluation."""
    if sys.stderr.isatty() or "ipykernel" in sys.modules:
        from tqdm.auto import tqdm
        bar = tqdm(total=total, unit="step", unit_scale=True, dynamic_ncols=True)

        def update(row):
            bar.update(row["env_steps"] - bar.n)
            shown = {"success": f"{row['eval_success']:.2f}", "ret": f"{row['eval_return']:.2f}"}
            if "steps_per_second" in row:  # not at step 0, the initial policy's evaluation
                shown["sps"] = f"{row['steps_per_second']:.3g}"
            bar.set_postfix(shown)
            if row["env_steps"] >= total:
                bar.close()
        return update

    def line(row):
        sps = f"  {row['steps_per_second']:.3g} steps/s" if "steps_per_second" in row else "  (initial policy)"
        print(f"steps {row['env_steps']:>10d}  t {row['wall_time']:7.1f}s  eval success {row['eval_success']:.3f}  "
              f"collision {row['eval_collision']:.3f}  return {row['eval_return']:8.3f}{sps}", flush=True)
    return line


@dataclasses.dataclass
class _Run:
    """What one host-driven run leaves behind."""

    setup: Setup
    runner: RunnerState
    history: list[dict]
    chunk_fn: Callable
    best: _Best | None = None  # config.keep_best: the policy of the best evaluation so far


@struct.dataclass
class _Best:
    """``config.keep_best``: per run (leading seed axis in ``train_many``), the policy
    parameters of the best training-time evaluation so far, its success and env step."""

    params: Any
    success: jax.Array
    env_steps: jax.Array


@jax.jit
def _keep_best(best: _Best, params, success: jax.Array, env_steps) -> _Best:
    """``best`` with each run whose ``success`` is at least its best so far (the later
    evaluation wins a tie) taking ``params``; new arrays throughout (the run's own are
    donated to its next chunk)."""
    take = success >= best.success

    def pick(new, old):
        return jnp.where(take.reshape(take.shape + (1,) * (new.ndim - take.ndim)), new, old)
    return _Best(params=jax.tree.map(pick, params, best.params), success=jnp.where(take, success, best.success),
                 env_steps=jnp.where(take, env_steps, best.env_steps))


def _first_best(params, runs: int | None) -> _Best:
    """A ``_Best`` that any evaluation beats."""
    shape = () if runs is None else (runs,)
    return _Best(params=jax.tree.map(jnp.zeros_like, params), success=jnp.full(shape, -jnp.inf),
                 env_steps=jnp.zeros(shape, jnp.int32))


def _abstract(tree):
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), tree)


def _saved_shapes(config: TrainConfig, meta: dict, sharding: jax.sharding.Sharding | None = None):
    """The runner state's shapes as the run of ``meta`` saved it, every leaf on ``sharding``.

    ``sharding`` None: this process's first device.
    """
    shapes = runner_shapes(config, meta.get("shards"))
    if meta.get("seeds") is not None:
        shapes = jax.tree.map(lambda x: jax.ShapeDtypeStruct((len(meta["seeds"]),) + x.shape, x.dtype), shapes)
    where = jax.sharding.SingleDeviceSharding(jax.local_devices()[0]) if sharding is None else sharding
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=where), shapes)


def _restore_runner(setup: Setup, runner: RunnerState, batched: bool, ckpt: Checkpoints, seeds):
    """The newest checkpoint of ``ckpt`` in ``runner``'s layout, from whatever device count wrote it."""
    config = setup.config
    target = jax.tree.map(lambda x: x.sharding, runner)
    # A state of another layout is read whole: on one process onto its first device; on
    # several, replicated over the run's mesh (every process needs all of it to convert).
    whole = jax.sharding.NamedSharding(setup.mesh, jax.sharding.PartitionSpec()) if jax.process_count() > 1 else None

    def abstract(meta):
        if meta.get("shards") == setup.shards:
            return _abstract(runner)
        return _saved_shapes(config, meta, whole)
    restored = ckpt.restore_latest(abstract, config.to_dict(), seeds)
    if restored is None or restored.meta.get("shards") == setup.shards:
        return restored
    saved = restored.meta.get("shards")
    convert = functools.partial(reshard_replay, setup, saved_shards=saved)

    def relayout(state):
        return state.replace(replay=jax.vmap(convert)(state.replay) if batched else convert(state.replay))
    if whole is None:
        state = jax.device_put(relayout(restored.state), target)
    else:
        state = jax.jit(relayout, out_shardings=target)(restored.state)
    return dataclasses.replace(restored, state=state)


def _open_checkpoints(config: TrainConfig, seeds: list[int] | None, resume: bool,
                      overwrite: bool) -> Checkpoints | None:
    """The run's checkpoint directory, checked against ``resume`` / ``overwrite`` before anything is built."""
    if resume and overwrite:
        raise ConfigError("resume=True continues the run in checkpoint_dir and overwrite=True replaces it; "
                          "pass one of them")
    if not config.checkpoint_dir:
        if resume:
            raise ConfigError("resume=True needs checkpoint_dir (--checkpoint-dir): the directory of the run "
                              "to continue")
        return None
    ckpt = Checkpoints(config.checkpoint_dir)
    if os.path.exists(ckpt.directory) and not os.path.isdir(ckpt.directory):
        raise CheckpointError(f"checkpoint_dir {ckpt.directory} is a file, not a directory")
    if resume:
        # The saved config and seeds are compared here, before building or restoring anything.
        if ckpt.find(config.to_dict(), seeds) is None:
            warnings.warn(f"checkpoint_dir {ckpt.directory} holds no checkpoint to resume; starting a new run",
                          CheckpointWarning, stacklevel=4)
    elif ckpt.holds_run() and not overwrite:
        raise CheckpointError(
            f"checkpoint_dir {ckpt.directory} already holds {ckpt.describe()}; continue it with resume=True "
            f"(--resume), or replace it with overwrite=True (--overwrite: its checkpoints stay until the new "
            f"run has written its first), or use another directory")
    return ckpt


@functools.lru_cache(maxsize=32)
def _over_seeds(fn: Callable) -> Callable:
    """``jax.vmap(fn)``, one per function: the batched chunk of a setup built before (``build``)
    is then the same function again, whose traced and compiled programs JAX has kept."""
    return jax.vmap(fn)


def _compile_ahead(setup: Setup, init_jit: Callable, chunk_fn, evaluate_fn, runs: int | None) -> threading.Thread:
    """Starts compiling the run's chunk (and its step-0 evaluation, ``evaluate_fn`` unless
    None) for the run's shapes on a second thread, and returns that thread.

    The scene pools are sampled on the calling thread meanwhile: XLA compiles without
    holding Python's lock, so the two largest compiles of a start (the scene sampler's and
    the chunk's) overlap instead of following each other. The shapes come from tracing the
    pools here (``loop.pool_shapes``; the sampler's trace is the one the sampling then uses)
    and the initial runner state there. The calls that follow find the compiled programs in
    JAX's caches; should compiling here fail, they compile (and raise) as they would have.
    ``runs``: seeds trained together (a leading axis on every input), or None for one run.
    One device only: a mesh's programs compile at their first call; and not where the run
    resumes (see ``_run``). The thread does not inherit the caller's thread-local JAX
    settings (``with jax.default_device(...)`` and the like): under one, the run's calls
    miss these programs and compile their own, as without this.
    """
    key = jax.eval_shape(jax.random.PRNGKey, 0)
    pools = pool_shapes(setup.config, setup.env, key)
    if runs is not None:
        key, pools = jax.tree.map(lambda x: jax.ShapeDtypeStruct((runs,) + x.shape, x.dtype, weak_type=x.weak_type),
                                  (key, pools))
    init = init_jit if runs is None else jax.vmap(init_jit)

    def compile_all():
        try:
            runner = jax.eval_shape(init, key, pools[0])
            chunk_fn.lower(runner, *pools).compile()
            if evaluate_fn is not None:
                evaluate_fn.lower(runner.agent, pools[1]).compile()
        except Exception as e:  # noqa: BLE001  (the run's own calls compile again and raise it)
            _LOG.debug("compiling ahead failed: %r", e)
    thread = threading.Thread(target=compile_all, name="mjx_picker-compile-ahead", daemon=True)
    thread.start()
    return thread


def _run(config: TrainConfig, seeds: Sequence[int] | None, progress_fn, resume: bool,
         overwrite: bool = False) -> _Run:
    called = time.perf_counter()
    batched = seeds is not None
    seed_list = list(seeds) if batched else [config.seed]
    saved_seeds = seed_list if batched else None
    ckpt = _open_checkpoints(config, saved_seeds, resume, overwrite)
    setup = build(config)
    check_memory(config, setup.env, setup.agent, runs=len(seed_list), shards=setup.shards or 1)
    init_jit = jax.jit(setup.init_runner)
    over_seeds = _over_seeds if batched else (lambda f: f)
    chunk_fn = jax.jit(over_seeds(setup.chunk), donate_argnums=0)
    evaluate_fn = jax.jit(over_seeds(setup.evaluate))
    ahead = None
    # Not for a run that resumes: a restored state's leaves lose their weak types (orbax), so
    # its chunk is another program than the fresh state's.
    if setup.mesh is None and not (resume and ckpt is not None and ckpt.holds_run()):
        ahead = _compile_ahead(setup, init_jit, chunk_fn, evaluate_fn if config.eval_at_start else None,
                               len(seed_list) if batched else None)
    starts = [setup.initial(jax.random.PRNGKey(s), init_jit) for s in seed_list]
    runner, (pool, eval_states) = jax.tree.map(lambda *xs: jnp.stack(xs), *starts) if batched else starts[0]
    if ahead is not None:
        ahead.join()

    history: list[dict] = []
    start = 0
    kept = None  # the last checkpoint of this run
    if ckpt is not None:
        restored = _restore_runner(setup, runner, batched, ckpt, saved_seeds) if resume else None
        if restored is not None:
            runner, history, start = restored.state, restored.history, restored.step
            kept = start
        ckpt.begin(config.to_dict(), saved_seeds, continue_run=restored is not None, shards=setup.shards)
    if progress_fn is None:
        progress_fn = default_progress(config.num_evals * config.steps_per_eval)
    # wall_time: seconds since the call (build, scene pools and compiles included), after
    # those of the run it resumes.
    wall0 = called - (history[-1]["wall_time"] if history else 0.0)
    stop = False
    best = _first_best(setup.agent.policy_params(runner.agent), len(seed_list) if batched else None) \
        if config.keep_best else None

    def evaluated(out, env_steps):  # keep_best: this evaluation's policy where it is the best so far
        nonlocal best
        if best is not None:
            best = _keep_best(best, setup.agent.policy_params(runner.agent), jnp.asarray(out["eval_success"]),
                              env_steps)

    if config.eval_at_start and not history:  # the initial policy: the curve's first point, at step 0
        out = jax.tree.map(parallel.host_value, evaluate_fn(runner.agent, eval_states))
        evaluated(out, 0)
        history.append({"env_steps": 0, "wall_time": time.perf_counter() - wall0, **_eval_values(out, batched)})
        stop = progress_fn(history[-1]) is True
    for i in range(start, 0 if stop else config.num_evals):
        t0 = time.perf_counter()
        runner, out = chunk_fn(runner, pool, eval_states)
        out = jax.tree.map(parallel.host_value, out)
        dt = time.perf_counter() - t0
        env_steps = (i + 1) * config.steps_per_eval
        bad = _first_nonfinite(out["iterations"])
        if bad is not None:
            iteration, what, state_bad = bad
            if state_bad:  # named from the chunk's last state: a NaN or an overflow stays
                what += [f"learner state {n}" for n in nonfinite_leaf_names(runner.agent)] or ["the learner state"]
            step = i * config.steps_per_eval + (iteration + 1) * config.steps_per_iteration
            shown = ", ".join(what[:3]) + (f" and {len(what) - 3} more" if len(what) > 3 else "")
            raise TrainingDiverged(
                f"{shown} became NaN or infinite in the updates after environment step {step} "
                f"(evaluation chunk {i}); " + (f"the last good checkpoint is step {kept} in {ckpt.directory}"
                                                if kept is not None else "no checkpoint was kept"),
                step=step, checkpoint_step=kept, quantities=what)
        evaluated(out["eval"], env_steps)
        row = _row(config, out, env_steps, time.perf_counter() - wall0, dt, batched)
        history.append(row)
        if ckpt is not None:
            ckpt.save(i + 1, runner, history)
            kept = i + 1
        if progress_fn(row) is True:
            break
    return _Run(setup=setup, runner=runner, history=history, chunk_fn=chunk_fn, best=best)


def _local(agent_state):
    """The learner state as this process's values (on several processes the trained arrays span them all)."""
    return jax.tree.map(parallel.host_value, agent_state) if jax.process_count() > 1 else agent_state


def _policy_fn(agent: agents.Agent, params):
    apply = jax.jit(agent.policy)

    def policy(obs, carry=None, first=None):
        obs = jnp.asarray(obs)
        squeeze = obs.ndim == 1
        obs = obs[None] if squeeze else obs
        n = obs.shape[0]
        carry = agent.policy_carry(n) if carry is None else carry
        first = jnp.zeros((n,), bool) if first is None else jnp.asarray(first, bool).reshape(n)
        action, carry = apply(params, carry, obs, first)
        return (action[0] if squeeze else action), carry
    return policy


def _result(setup: Setup, config: TrainConfig, agent_state, metrics: list[dict], best: _Best | None = None) -> TrainResult:
    params = setup.agent.policy_params(agent_state) if best is None else best.params
    return TrainResult(config=config, params=params, agent_state=agent_state,
                       policy=_policy_fn(setup.agent, params), metrics=metrics, agent=setup.agent, env=setup.env,
                       best_env_steps=None if best is None else int(best.env_steps))


def _split_seeds(setup: Setup, config: TrainConfig, seeds: Sequence[int], agent_states,
                 history: list[dict], best: _Best | None = None) -> list[TrainResult]:
    results = []
    for i, s in enumerate(seeds):
        agent_state, seed_best = jax.tree.map(lambda x: x[i], (agent_states, best))
        rows = [{**{k: v for k, v in row.items() if k != "per_seed"},
                 **{k: v[i] for k, v in row.get("per_seed", {}).items()}} for row in history]
        results.append(_result(setup, dataclasses.replace(config, seed=s), agent_state, rows, seed_best))
    return results


def train(config: TrainConfig | None = None, progress_fn: Callable[[dict], None] | None = None,
          resume: bool = False, overwrite: bool = False) -> TrainResult:
    """Trains one run; see ``training.loop`` for its structure.

    Args:
      config: the run (default: ``preset("lstm_sac", "citrus_a")``).
      progress_fn: called with the metrics dict after every evaluation, the initial
        one at step 0 included (``config.eval_at_start``) (default: a progress bar when
        interactive, else a line per evaluation); returning True stops the run there
        (e.g. once ``row["eval_success"] >= 0.95``).
      resume: continue from the newest intact checkpoint in ``config.checkpoint_dir``;
        the saved run must have the same config (paths aside). An empty or missing
        directory starts a new run, with a ``CheckpointWarning``.
      overwrite: start a new run in a ``checkpoint_dir`` that already holds one; the
        old checkpoints are deleted only once the new run has written its first.
        Without ``resume`` or ``overwrite``, such a directory is refused.

    Raises:
      ConfigError: a config that cannot run (checked before anything is allocated).
      CheckpointError: ``checkpoint_dir`` holds a run and neither ``resume`` nor
        ``overwrite`` is given; or, resuming, the saved run has another config (the
        message names each differing field) or every checkpoint of it is damaged.
      TrainingDiverged: a loss or the learner state became NaN or infinite (the last
        good checkpoint is kept).

    A damaged checkpoint (its SHA256SUMS do not match) is skipped with a
    ``CheckpointWarning`` naming it; the run resumes from the newest intact one.

    A new run on one device compiles its chunk and its step-0 evaluation on a second
    thread while it samples its scene pools (``_compile_ahead``).
    """
    config = preset() if config is None else config
    run = _run(config, None, progress_fn, resume, overwrite)
    return _result(run.setup, config, _local(run.runner.agent), run.history, run.best)


def train_many(config: TrainConfig, seeds: Sequence[int], progress_fn: Callable[[dict], None] | None = None,
               resume: bool = False, overwrite: bool = False) -> list[TrainResult]:
    """Trains one run per seed at once (``vmap`` over the whole run on one device).

    Each seed's run equals ``train(replace(config, seed=s))`` up to floating-point
    reassociation. The metrics rows hold means over seeds and ``per_seed`` values.
    ``resume`` and ``overwrite`` are as in ``train``; the seed list is part of the
    compared config (resuming with other seeds is refused).
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ConfigError("seeds must list at least one seed")
    for s in seeds:
        check_int_range("seeds[i]", s, 0, 2 ** 31 - 1)
    run = _run(config, seeds, progress_fn, resume, overwrite)
    return _split_seeds(run.setup, config, seeds, _local(run.runner.agent), run.history, run.best)


def _restore(checkpoint_dir: str, allow_unfinished: bool):
    ckpt = Checkpoints(checkpoint_dir)
    if not os.path.isdir(ckpt.directory):
        raise CheckpointError(f"checkpoint_dir {ckpt.directory} "
                              + ("is a file, not a directory" if os.path.exists(ckpt.directory) else "does not exist"))
    found = ckpt.find()
    if found is None:
        raise CheckpointError(f"checkpoint_dir {ckpt.directory} holds no checkpoint")
    latest, meta = found
    config = TrainConfig.from_dict(meta["config"])
    newest = ckpt.steps()[-1]
    if latest < config.num_evals and not allow_unfinished:
        damaged = f"; its newest step {newest} is damaged" if newest != latest else ""
        raise CheckpointError(f"checkpoint_dir {ckpt.directory} holds an unfinished run ({latest} of "
                              f"{config.num_evals} evaluations{damaged}); finish it with train(config, "
                              f"resume=True) or load it with allow_unfinished=True")
    setup = build(config, mesh=None)  # the policy runs on one device, whatever device count trained it
    seeds = meta.get("seeds")
    restored = ckpt.restore_latest(lambda meta: _saved_shapes(config, meta))
    if restored is None:  # removed while reading
        raise CheckpointError(f"checkpoint_dir {ckpt.directory} holds no checkpoint")
    if restored.step < config.num_evals and not allow_unfinished:
        raise CheckpointError(f"checkpoint_dir {ckpt.directory} holds an unfinished run ({restored.step} of "
                              f"{config.num_evals} evaluations; the newer steps are damaged); load it with "
                              f"allow_unfinished=True")
    return setup, config, seeds, restored.state, restored.history


def load(checkpoint_dir: str, allow_unfinished: bool = False) -> TrainResult:
    """The run saved in ``checkpoint_dir`` (config, history, trained policy), without training.

    Loading never trains and never writes: a missing or empty directory is an error.
    A damaged newest step (SHA256SUMS mismatch) is skipped with a ``CheckpointWarning``.

    Raises:
      CheckpointError: the directory is missing, holds no checkpoint, holds an
        unfinished run (unless ``allow_unfinished``), or only damaged steps.
      ConfigError: it holds a ``train_many`` run (use ``load_many``).
    """
    setup, config, seeds, runner, history = _restore(checkpoint_dir, allow_unfinished)
    if seeds is not None:
        raise ConfigError(f"checkpoint_dir {checkpoint_dir} holds a train_many run of seeds {seeds}; use load_many")
    return _result(setup, config, runner.agent, history)


def load_many(checkpoint_dir: str, allow_unfinished: bool = False) -> list[TrainResult]:
    """The runs of a ``train_many`` checkpoint directory, one per seed (see ``load``)."""
    setup, config, seeds, runner, history = _restore(checkpoint_dir, allow_unfinished)
    if seeds is None:
        return [_result(setup, config, runner.agent, history)]
    return _split_seeds(setup, config, seeds, runner.agent, history)


def save_history(result: TrainResult, path: str) -> None:
    """Writes the config and metrics history as JSON."""
    with open(path, "w") as f:
        json.dump({"config": result.config.to_dict(), "metrics": result.metrics}, f, indent=1)
