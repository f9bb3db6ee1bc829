"""Planning evaluation: a trained policy (or any planner) on a fixed set of queries.

A *query* is one scene with its start configuration and target (``scenes.Scene``).
``make_queries`` draws a seeded set once; ``save_queries`` / ``load_queries`` keep it
beside the results so every method sees the identical set.

Every method is scored by one function, ``path_metrics``, from the joint-space path
it produced (``(T, n)`` waypoints, consecutive ones at most ``resolution`` apart in
every joint): the arm is checked against the scene at every waypoint with the
environment's own collision model, the end-effector path length is the sum of the
end-effector displacements between waypoints (metres), and

* success: the path was found, no waypoint collides, and the last end effector is
  within the environment's ``goal_tolerance`` of the target (for the RL planner, within
  its step limit: its path is its rollout);
* final offset: the last end effector's distance to the target (paper B's offset cost).

A policy is run as a planner by ``make_rollout``: all queries in one jitted loop of at
most ``max_steps`` steps (deterministic actions); a path stops at its first success or
collision, and the loop exits as soon as every query's path has stopped, so a call
costs the steps of its longest episode, not the step limit (a single query: its own
steps). Planning time is reported both ways: ``planning_time_s`` is the wall time of
the batched call over all queries divided by their number (amortised), and
``latency_s`` the median wall time of the same call on a single query. Both are
measured after a warm-up call (compilation excluded, reported as ``compile_s``).

Aggregates of one run carry 95 % confidence intervals over its queries: Wilson intervals
for rates, percentile bootstrap (fixed seed) for means. Path lengths are averaged over
successful queries. Over several training seeds the seeds, not the queries, are the
independent units: see ``mjx_picker.stats`` and ``reproduce.analysis``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_picker import acting, geometry, scenes, stats
from mjx_picker._validate import ConfigError, check_int_range, check_range
from mjx_picker.config_utils import merge_nested
from mjx_picker.envs import batch as env_batch
from mjx_picker.envs.registry import env_config, make_env

Z95 = 1.959963984540054


# ----- queries ----------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Queries:
    """A fixed, seeded set of planning queries.

    Attributes:
      env: the environment's registered name.
      seed: the key the scenes came from.
      scenes: a batched ``scenes.Scene`` (leading axis = query), host arrays.
      env_overrides: the environment overrides the scenes were drawn with.
    """

    env: str
    seed: int
    scenes: scenes.Scene
    env_overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return int(np.shape(self.scenes.target)[0])


def make_queries(env_name: str, num: int, seed: int = 0, **env_overrides) -> Queries:
    """``num`` queries of ``env_name`` from ``seed`` (a key separate from training's)."""
    check_int_range("num", num, 1, 10_000_000)
    env = make_env(env_name, **env_overrides)
    if not hasattr(env, "sample_scene"):
        raise ConfigError(f"{env_name!r} has no scenes to plan in; use a picking environment")
    keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), 0x9E3779B9 & 0x7FFFFFFF), num)
    # The sampler's fixed chunk sizes: no compile of its own whatever ``num``.
    scenes_ = env_batch.sample_scenes(env, keys)
    return Queries(env=env_name, seed=seed, scenes=jax.tree.map(np.asarray, scenes_),
                   env_overrides=dict(env_overrides))


def query_arrays(queries: Queries) -> tuple[dict[str, np.ndarray], dict]:
    """The arrays and the metadata that ``save_queries`` writes (for files that add more)."""
    arrays, fields = env_batch.scene_arrays(queries.scenes)
    meta = {"env": queries.env, "seed": queries.seed, "env_overrides": dict(queries.env_overrides),
            "fields": fields}
    return arrays, meta


def queries_from_arrays(data, meta: dict, path: str = "queries") -> Queries:
    """The inverse of ``query_arrays``, checked against the env's scene layout."""
    env = make_env(meta["env"], **meta["env_overrides"])
    scenes_ = env_batch.scenes_from_arrays(env, data, meta["fields"], path)
    return Queries(env=meta["env"], seed=int(meta["seed"]), scenes=scenes_, env_overrides=meta["env_overrides"])


def save_queries(queries: Queries, path: str) -> None:
    """Writes the queries as ``.npz`` (one array per scene field plus the metadata)."""
    arrays, meta = query_arrays(queries)
    np.savez_compressed(path, meta=np.array(json.dumps(meta)), **arrays)


def load_queries(path: str) -> Queries:
    """Reads queries written by ``save_queries`` (checked against the env's scene layout)."""
    with np.load(path) as data:
        meta = json.loads(str(data["meta"]))
        return queries_from_arrays(data, meta, path)


def subset(queries: Queries, indices) -> Queries:
    """The queries at ``indices`` (e.g. the certified ones), in that order."""
    indices = np.asarray(indices, np.int64)
    return dataclasses.replace(queries, scenes=jax.tree.map(lambda x: np.asarray(x)[indices], queries.scenes))


def _check_queries(queries: Queries) -> None:
    if not isinstance(queries, Queries):
        raise ConfigError(f"queries must be a Queries (see make_queries), got {type(queries).__name__}")
    if len(queries) == 0:
        raise ConfigError("queries is empty: make_queries(env, num >= 1)")


def query_env(queries: Queries, planner: PolicyPlanner | None = None):
    """The environment the queries belong to (with their overrides, then the planner's)."""
    if planner is None:
        return make_env(queries.env, **queries.env_overrides)
    name = queries.env.removesuffix("_discrete") + ("_discrete" if planner.discrete else "")
    return make_env(name, **merge_nested(queries.env_overrides, planner.env_overrides))


# ----- scoring paths ----------------------------------------------------------------
def segment_points(a: np.ndarray, b: np.ndarray, resolution: float) -> np.ndarray:
    """Points on the segment (a, b] (``a`` excluded), at most ``resolution`` apart in every joint."""
    k = max(1, int(np.ceil(np.max(np.abs(b - a)) / resolution - 1e-9)))
    t = np.arange(1, k + 1)[:, None] / k
    return a + t * (b - a)


def densify(path: np.ndarray, resolution: float) -> np.ndarray:
    """Inserts waypoints on each straight joint-space segment so that consecutive
    waypoints differ by at most ``resolution`` in every joint."""
    path = np.asarray(path, np.float64)
    if len(path) < 2:
        return path
    return np.concatenate([path[:1]] + [segment_points(a, b, resolution) for a, b in zip(path[:-1], path[1:])])


def pad_paths(paths: list[np.ndarray], num_joints: int) -> tuple[np.ndarray, np.ndarray]:
    """Stacks ragged paths as ``(N, T, n)`` (each padded with its last waypoint) and lengths."""
    lengths = np.array([max(len(p), 1) for p in paths], np.int32)
    t = int(lengths.max())
    out = np.zeros((len(paths), t, num_joints), np.float32)
    for i, p in enumerate(paths):
        p = np.asarray(p, np.float32).reshape(-1, num_joints)
        if len(p) == 0:
            continue
        out[i, :len(p)] = p
        out[i, len(p):] = p[-1]
    return out, lengths


def _bucketed(padded: np.ndarray) -> np.ndarray:
    """``(N, T, n)`` paths padded (with each one's last waypoint) to a power-of-two ``T``:
    a jitted scorer compiles once per size bucket, not once per longest path, so methods
    and calls share it."""
    bucket = max(16, 1 << int(np.ceil(np.log2(max(padded.shape[1], 1)))))
    if bucket > padded.shape[1]:
        padded = np.concatenate([padded, np.repeat(padded[:, -1:], bucket - padded.shape[1], axis=1)], axis=1)
    return padded


@functools.lru_cache(maxsize=32)
def make_path_scorer(env, stop_at_tolerance: bool = False) -> Callable:
    """``score(scenes, paths (N, T, n), lengths (N,), found (N,)) -> dict of (N,) arrays``, jitted.

    With ``stop_at_tolerance`` a path ends at its first waypoint within the goal
    tolerance of the target (later waypoints are not scored), as an RL episode ends
    at its first pose within it.
    """
    tol = env.config.goal_tolerance

    def one(scene, path, length, found):
        t = jnp.arange(path.shape[0])

        def sense(q):
            kin, clearance = env.sense(q, scene)
            return kin.ee_pos, jnp.min(clearance.distance)
        ee, clearance = jax.vmap(sense)(path)
        if stop_at_tolerance:
            inside = (t < length) & (geometry.safe_norm(ee - scene.target) < tol)
            length = jnp.where(jnp.any(inside), jnp.argmax(inside) + 1, length)
        valid = t < length
        step_valid = valid[1:]
        ee_len = jnp.sum(jnp.where(step_valid, geometry.safe_norm(ee[1:] - ee[:-1]), 0.0))
        joint_len = jnp.sum(jnp.where(step_valid, geometry.safe_norm(path[1:] - path[:-1]), 0.0))
        min_clear = jnp.min(jnp.where(valid, clearance, jnp.inf))
        last = jnp.maximum(length - 1, 0)
        offset = geometry.safe_norm(ee[last] - scene.target)
        collision = found & (min_clear < 0.0)
        success = found & ~collision & (offset < tol)
        return {"success": success, "collision": collision, "found": found,
                "path_length_m": ee_len, "joint_path_length": joint_len, "final_offset_m": offset,
                "min_clearance_m": min_clear, "waypoints": length}

    return jax.jit(jax.vmap(one))


def path_metrics(env, scenes_: scenes.Scene, paths: list[np.ndarray] | np.ndarray,
                 found: np.ndarray | None = None, lengths: np.ndarray | None = None,
                 stop_at_tolerance: bool = False) -> dict[str, np.ndarray]:
    """Per-query metrics of joint-space paths (see the module docstring).

    ``paths`` is a list of ``(T_i, n)`` arrays (or a padded ``(N, T, n)`` array with
    ``lengths``); waypoints must already be at most the collision-check resolution apart
    (``densify``). ``found`` marks queries where the method returned a path at all.
    ``stop_at_tolerance``: each path ends at its first waypoint within the goal
    tolerance (``make_path_scorer``); ``waypoints`` then counts the waypoints kept.
    """
    n = env.robot.num_joints
    if lengths is None:
        padded, lengths = pad_paths(list(paths), n)
    else:
        padded, lengths = np.asarray(paths, np.float32), np.asarray(lengths, np.int32)
    num = padded.shape[0]
    padded = _bucketed(padded)
    found = np.ones(num, bool) if found is None else np.asarray(found, bool)
    score = make_path_scorer(env, stop_at_tolerance)
    out = score(scenes_, jnp.asarray(padded), jnp.asarray(lengths), jnp.asarray(found))
    return {k: np.asarray(v) for k, v in out.items()}


@functools.lru_cache(maxsize=16)
def config_checker(env, clearance: float = 0.0) -> Callable:
    """``valid(qs (K, n), scene) -> (K,) bool``: inside the joint limits and collision-free
    (the env's own collision model, as ends an episode), jitted. With ``clearance`` (m) > 0
    a configuration is valid only that far from every obstacle (a margin for a path that an
    imitator, whose steps are never exact, is to follow)."""
    check_range("clearance", clearance, 0.0, 0.5)
    lower, upper = jnp.asarray(env.robot.joint_lower), jnp.asarray(env.robot.joint_upper)

    def one(q, scene):
        _, near = env.sense(q, scene)
        inside = jnp.all((q >= lower - 1e-6) & (q <= upper + 1e-6))
        return inside & (jnp.min(near.distance) >= clearance)
    return jax.jit(jax.vmap(one, in_axes=(0, None)))


def shortcut(env, scene: scenes.Scene, path: np.ndarray, resolution: float = 0.05, chunk: int = 2048,
             clearance: float = 0.0) -> np.ndarray:
    """Greedy shortcut of a free joint-space path: from its first waypoint, a straight
    segment to the farthest later waypoint it reaches free (checked every ``resolution``
    rad, ``config_checker``), then on from there. Returns the kept waypoints (not
    densified), first and last included. Deterministic. Not the shortest path, but no
    segment needs more steps of ``resolution`` than the stretch of ``path`` it replaces
    (the max-norm's triangle inequality), so the whole never needs more.

    ``scene`` is one query's scene (no batch axis). The candidate segments from a
    waypoint are checked farthest first, ``chunk`` configurations per call (one compiled
    shape), until one is wholly checked and free (``clearance``: as ``config_checker``'s).
    """
    check = config_checker(env, clearance)
    path = np.asarray(path, np.float64)
    kept, i = [0], 0
    while i < len(path) - 1:
        later = path[:i:-1]  # farthest first: later[c] is path[-1 - c]
        segments = [segment_points(path[i], b, resolution) for b in later]
        points = np.concatenate(segments)
        owner = np.repeat(np.arange(len(later)), [len(s) for s in segments])
        ends = np.cumsum([len(s) for s in segments])
        free, pick = np.ones(len(later), bool), len(later) - 1  # none free (a colliding path): the next one
        for lo in range(0, len(points), chunk):
            part = points[lo:lo + chunk]
            padded = np.concatenate([part, np.repeat(part[-1:], chunk - len(part), axis=0)])
            ok = np.asarray(check(jnp.asarray(padded, jnp.float32), scene))[:len(part)]
            np.logical_and.at(free, owner[lo:lo + len(part)], ok)
            found = np.flatnonzero(free & (ends <= lo + len(part)))
            if found.size:  # wholly checked and free, every farther one checked and not
                pick = int(found[0])
                break
        i = len(path) - 1 - pick
        kept.append(i)
    return path[kept]


def horizon_steps(queries: Queries, paths: list[np.ndarray], clearance: float = 0.0) -> dict[str, np.ndarray]:
    """Policy steps each query needs: a policy moves at most ``max_joint_step`` in every
    joint per step and its episode ends at the first pose within ``goal_tolerance`` of the
    target, so following a path takes its waypoints, densified at ``max_joint_step`` and
    cut there, less one. Per query, ``(N,)`` arrays:

    * ``straight``: along the straight joint-space line to the goal configuration,
      obstacles ignored (a lower bound for reaching that goal configuration; another IK
      solution may be nearer);
    * ``path``: along ``paths`` (e.g. a certified RRT-Connect path) as given;
    * ``shortcut``: along its ``shortcut`` (an upper bound of the fewest steps of a free
      path), with ``shortcut_free`` whether that path is free and reaches the target, and
      ``shortcut_paths`` the paths themselves (a list, densified at ``max_joint_step``);
      its segments keep ``clearance`` (m) from every obstacle, as ``config_checker``'s.
    """
    env = query_env(queries)
    step = env.config.max_joint_step
    start, goal = np.asarray(queries.scenes.start_q), np.asarray(queries.scenes.goal_q)
    short = [densify(shortcut(env, jax.tree.map(lambda x, i=i: jnp.asarray(x[i]), queries.scenes), p, step,
                              clearance=clearance), step)
             for i, p in enumerate(paths)]

    def steps(ps):
        m = path_metrics(env, queries.scenes, [densify(p, step) for p in ps], stop_at_tolerance=True)
        return m["waypoints"] - 1, m["success"]
    straight, _ = steps([np.stack([a, b]) for a, b in zip(start, goal)])
    given, _ = steps(paths)
    cut, free = steps(short)
    return {"straight": straight, "path": given, "shortcut": cut, "shortcut_free": free, "shortcut_paths": short}


@functools.lru_cache(maxsize=16)
def _replayer(env, gamma: float) -> Callable:
    step = env.config.max_joint_step

    def one(scene, path, length):
        def body(carry, t):
            state, terms, total, discount, alive, success = carry
            nxt = env.step(state, jnp.clip((path[t + 1] - path[t]) / step, -1.0, 1.0))
            live = alive & (t + 1 < length)
            terms = {k: v + jnp.where(live, discount * nxt.metrics[k], 0.0) for k, v in terms.items()}
            total = total + jnp.where(live, nxt.reward, 0.0)
            success = success | (live & (nxt.info["success"] > 0))
            state = jax.tree.map(lambda a, b: jnp.where(live, a, b), nxt, state)
            return (state, terms, total, jnp.where(live, discount * gamma, discount),
                    live & (nxt.done == 0), success), None
        zero, start = jnp.zeros(()), env.reset_to(scene)
        init = (start, {k: zero for k in start.metrics}, zero, jnp.ones(()), jnp.ones((), bool), jnp.zeros((), bool))
        (state, terms, total, _, _, success), _ = jax.lax.scan(body, init, jnp.arange(path.shape[0] - 1))
        return {"return": sum(terms.values()), "total_reward": total, "success": success,
                "steps": state.pipeline_state.steps, **{f"return_{k}": v for k, v in terms.items()}}

    return jax.jit(jax.vmap(one))


def replay_returns(env, scenes_: scenes.Scene, paths: list[np.ndarray], gamma: float = 0.99) -> dict[str, np.ndarray]:
    """Each joint-space path replayed through ``env.step`` as a policy's actions (each
    step's joint increment over ``max_joint_step``; densify first, so that no step is
    larger): per query its discounted return (``gamma``) and that of each reward term
    (``return_<term>``, e.g. ``return_repulsion``), undiscounted total reward, success and
    steps, the episode ending where the env ends it (success, collision, the step limit).

    What the env's reward makes of a fixed plan, e.g. a certified path against the APF
    prior's: does the reward rank the way into a pocket above the prior's stop at its
    wall? Needs an env whose action is the policy's alone (not ``apf="reward+prior"``),
    with continuous actions."""
    if getattr(env, "discrete", False):
        raise ConfigError("replay_returns: a discrete env takes move indices, not joint increments; "
                          "replay in its continuous variant")
    if env.config.reward.apf == "reward+prior":
        raise ConfigError("replay_returns: reward.apf='reward+prior' adds the prior to every action; "
                          "replay in an env without it")
    padded, lengths = pad_paths(list(paths), env.robot.num_joints)
    out = _replayer(env, float(gamma))(scenes_, jnp.asarray(_bucketed(padded)), jnp.asarray(lengths))
    return {k: np.asarray(v) for k, v in out.items()}


# ----- policies as planners ------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class PolicyPlanner:
    """A policy as pure pieces: ``apply(params, carry, obs, first) -> (action, carry)``.

    ``initial_carry(n)`` is the recurrent state of ``n`` fresh episodes (``()`` for MLPs).
    ``env`` is the environment name it was trained on (its robot is checked against the
    queries'); ``env_overrides`` are the environment settings it was trained with (its
    observation, e.g. ``observe_prior``), applied on top of the queries' own overrides,
    so one query set serves every method. A discrete policy runs on the queries'
    ``_discrete`` variant (same scenes).
    """

    name: str
    apply: Callable
    params: Any
    initial_carry: Callable[[int], Any]
    observation_size: int
    action_size: int
    discrete: bool
    env: str | None = None
    env_overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)


def planner_from_result(result, name: str | None = None) -> PolicyPlanner:
    """The deterministic policy of a ``training.TrainResult`` (from ``train`` or ``load``) as a planner."""
    config, env, agent = result.config, result.env, result.agent
    return PolicyPlanner(name=name or config.algorithm, apply=agent.policy, params=result.params,
                         initial_carry=agent.policy_carry, observation_size=env.observation_size,
                         action_size=env.action_size, discrete=env.discrete, env=config.env,
                         env_overrides=dict(config.env_overrides))


def apf_planner(env_name: str = "citrus_a") -> PolicyPlanner:
    """Follows the APF joint-space prior alone (needs ``observe_prior``; no learning)."""
    env = make_env(env_name, observe_prior=True)
    return PolicyPlanner(name="APF", apply=_apf_apply(env.robot.num_joints), params=(), initial_carry=_no_carry,
                         observation_size=env.observation_size, action_size=env.action_size,
                         discrete=False, env=env_name, env_overrides={"observe_prior": True})


@functools.lru_cache(maxsize=None)
def _apf_apply(num_joints: int) -> Callable:
    """The APF planner's policy: the prior (the observation's last ``num_joints`` entries),
    clipped. One function per arm size, so that every APF planner of an env shares one
    compiled rollout (``make_rollout`` is cached on the policy function)."""
    def apply(params, carry, obs, first):
        return jnp.clip(obs[..., -num_joints:], -1.0, 1.0), carry
    return apply


def _no_carry(num: int) -> tuple:
    return ()


def _check_planner(planner: PolicyPlanner, env, queries: Queries) -> None:
    if planner.env is not None:
        trained_robot = getattr(env_config(planner.env), "robot", None)
        if trained_robot != env.config.robot:
            raise ConfigError(f"the policy was trained on {planner.env!r} (robot {trained_robot}) but the "
                              f"queries are of {queries.env!r} (robot {env.config.robot})")
    if planner.discrete != env.discrete or planner.action_size != env.action_size:
        kind = lambda d, a: f"{'discrete' if d else 'continuous'} actions of size {a}"  # noqa: E731
        raise ConfigError(f"the policy has {kind(planner.discrete, planner.action_size)} but {queries.env!r} "
                          f"has {kind(env.discrete, env.action_size)}")
    if planner.observation_size != env.observation_size:
        raise ConfigError(f"the policy takes observations of size {planner.observation_size} but {env.name!r} "
                          f"gives {env.observation_size}; give the planner the env_overrides it was trained with")


def make_rollout(env, planner: PolicyPlanner, *, early_exit: bool = True) -> Callable:
    """``rollout(params, scenes) -> (paths (N, T+1, n), lengths (N,))``, jitted.

    The shared rollout: a path stops at its first success or collision. With
    ``early_exit`` (``acting.unroll_until_done``, a ``lax.while_loop``) the call returns
    as soon as every query's path has stopped, so a single query costs the steps its
    episode takes; without it (``acting.unroll``, a ``lax.scan``) every call runs the
    environment's ``max_episode_steps``. Both give the same paths and lengths; waypoints
    past a path's length are unspecified. Compiled once per (env, policy function,
    early_exit): planners that differ only in their parameters (the seeds of one run)
    share it, and so do the APF planners of one env.
    """
    return _rollout(env, planner.apply, planner.initial_carry, bool(early_exit))


@functools.lru_cache(maxsize=32)
def _rollout(env, apply: Callable, initial_carry: Callable, early_exit: bool = True) -> Callable:
    vstep = jax.vmap(env.step)

    def policy(params, carry, obs, first, key):
        del key  # planners are deterministic
        return apply(params, carry, obs, first)

    def joint_angles(before: acting.Rollout, after, action):
        return jnp.where(before.alive[:, None], after.pipeline_state.q, before.state.pipeline_state.q)

    def rollout(params, scenes_):
        state = jax.vmap(env.reset_to)(scenes_)
        start = acting.start(state, initial_carry(state.obs.shape[0]))
        if early_exit:
            end, qs, _ = acting.unroll_until_done(vstep, policy, params, start, env.max_episode_steps, joint_angles)
        else:
            end, qs = acting.unroll(vstep, policy, params, start, env.max_episode_steps, joint_angles)
        paths = jnp.concatenate([state.pipeline_state.q[:, None], jnp.swapaxes(qs, 0, 1)], axis=1)
        return paths, end.steps + 1

    return jax.jit(rollout)


def _timed(fn, *args, repeats: int = 3) -> tuple[Any, float]:
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return out, best


# ----- results ------------------------------------------------------------------------
@dataclasses.dataclass
class EvalResult:
    """Per-query metrics of one method on one query set, and their aggregates."""

    method: str
    env: str
    per_query: dict[str, np.ndarray]
    summary: dict[str, Any]
    paths: list[np.ndarray] | None = None

    def to_dict(self, with_queries: bool = False) -> dict:
        out = {"method": self.method, "env": self.env, "summary": self.summary}
        if with_queries:
            out["per_query"] = {k: np.asarray(v).tolist() for k, v in self.per_query.items()}
        return out


def straight_line(queries: Queries, resolution: float = 0.05) -> EvalResult:
    """The straight joint-space segment from each start to its goal configuration, scored
    like every method (collisions checked every ``resolution`` rad): how far the simplest
    plan goes."""
    env = query_env(queries)
    start, goal = np.asarray(queries.scenes.start_q), np.asarray(queries.scenes.goal_q)
    paths = [densify(np.stack([a, b]), resolution) for a, b in zip(start, goal)]
    per_query = path_metrics(env, queries.scenes, paths, stop_at_tolerance=True)
    return EvalResult(method="straight line", env=queries.env, per_query=per_query, summary=summarize(per_query))


def wilson_interval(successes: int, n: int) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial rate (``stats.wilson``): one run's queries
    as independent trials. Over several seeds use ``stats.seed_interval`` instead."""
    return stats.wilson(int(successes), int(n), 0.95)


def bootstrap_interval(values: np.ndarray, resamples: int = 2000, seed: int = 0) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of the mean (fixed seed)."""
    values = np.asarray(values, np.float64)
    if values.size == 0:
        return (float("nan"), float("nan"))
    if values.size == 1:
        return (float(values[0]), float(values[0]))
    rng = np.random.default_rng(seed)
    means = values[rng.integers(0, values.size, (resamples, values.size))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return (float(lo), float(hi))


def summarize(per_query: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Aggregates with 95 % CIs (rates: Wilson; means: bootstrap; lengths over successes)."""
    success = np.asarray(per_query["success"], bool)
    n = int(success.size)
    out: dict[str, Any] = {"queries": n}
    for rate in ("success", "collision"):
        k = int(np.sum(per_query[rate]))
        out[f"{rate}_rate"] = k / n if n else float("nan")
        out[f"{rate}_rate_ci"] = wilson_interval(k, n)
    for key in ("path_length_m", "joint_path_length"):
        v = np.asarray(per_query[key])[success]
        out[key] = float(v.mean()) if v.size else float("nan")
        out[f"{key}_ci"] = bootstrap_interval(v)
    for key in ("final_offset_m", "planning_time_s"):
        if key in per_query:
            v = np.asarray(per_query[key], np.float64)
            out[key] = float(v.mean())
            out[f"{key}_ci"] = bootstrap_interval(v)
    return out


def evaluate(policy: PolicyPlanner, env_name: str | None = None, queries: Queries | None = None, *,
             latency_queries: int = 8, keep_paths: bool = False, timed: bool = True) -> EvalResult:
    """Runs ``policy`` as a planner on every query (see the module docstring).

    Args:
      policy: a ``PolicyPlanner`` (``planner_from_result(train(...))`` or ``apf_planner``).
      env_name: must match ``queries.env`` if given (a guard against mixing sets).
      queries: from ``make_queries`` / ``load_queries``.
      latency_queries: how many single-query calls the latency median is taken over.
      keep_paths: also return each query's joint-space path.
      timed: time the planner (the batch three times more, ``latency_queries`` single
        queries). ``False`` runs the batch once and leaves the times out of the summary and
        the per-query metrics (``planning_time_s``, ``latency_s``, ``batch_wall_s``,
        ``compile_s``): for a caller that needs the paths' success alone.
    """
    if queries is None:
        raise ConfigError("queries is required: make_queries(env_name, num)")
    _check_queries(queries)
    if env_name is not None and env_name != queries.env:
        raise ConfigError(f"env_name {env_name!r} does not match the queries' env {queries.env!r}")
    if not isinstance(policy, PolicyPlanner):
        raise ConfigError("policy must be a PolicyPlanner (planner_from_result(train_result) makes one), "
                          f"got {type(policy).__name__}")
    env = query_env(queries, policy)
    _check_planner(policy, env, queries)
    rollout = make_rollout(env, policy)
    scenes_ = jax.tree.map(jnp.asarray, queries.scenes)
    t0 = time.perf_counter()
    paths, lengths = jax.block_until_ready(rollout(policy.params, scenes_))
    times, num = {}, len(queries)
    if timed:
        compile_s = time.perf_counter() - t0
        (paths, lengths), batch_s = _timed(rollout, policy.params, scenes_)
        one = lambda i: jax.tree.map(lambda x: x[i:i + 1], scenes_)  # noqa: E731
        jax.block_until_ready(rollout(policy.params, one(0)))  # compiles the single-query shape
        lat = [_timed(rollout, policy.params, one(i), repeats=1)[1] for i in range(min(latency_queries, num))]
        times = dict(latency_s=float(np.median(lat)), batch_wall_s=batch_s, compile_s=compile_s)
    per_query = path_metrics(env, scenes_, np.asarray(paths), lengths=np.asarray(lengths))
    if timed:
        per_query["planning_time_s"] = np.full(num, times["batch_wall_s"] / num)
    summary = summarize(per_query)
    summary.update(times)
    kept = [np.asarray(p[:l]) for p, l in zip(np.asarray(paths), np.asarray(lengths))] if keep_paths else None
    return EvalResult(method=policy.name, env=queries.env, per_query=per_query, summary=summary, paths=kept)
