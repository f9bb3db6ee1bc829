"""Sampling-based baselines: OMPL's RRT and RRT-Connect on the same scenes and queries.

Planning is in joint space (``RealVectorStateSpace(n)`` bounded by the joint limits)
with the environment's own collision model: a configuration is valid when every link
capsule keeps a signed distance >= 0 to every obstacle and to the ground
(``PickingEnv.sense``), exactly what ends an RL episode as a collision.

* **Validity** is one jitted, vmapped JAX function over a batch of configurations;
  OMPL's state checker calls it on one state.
* **Motion validation** is ours (an ``ompl.base.MotionValidator``): a straight segment
  is cut into points at most ``resolution`` radians apart in every joint (the RL
  agents' own step bound, so both are checked at the same density) and all of them
  are checked in one batched call.
* **Goal**: the scene's certified goal configuration ``goal_q`` (damped-least-squares IK,
  collision-free, end effector on the target: the same target the RL query uses).
* **The same task as the policy** (``stop_at_tolerance``, default): a policy's episode
  ends at its first pose within the env's ``goal_tolerance`` of the target, so an OMPL
  path is scored up to its first waypoint (at ``resolution``) within that tolerance;
  the rest of the way to ``goal_q`` is neither checked nor counted in the length.
  ``stop_at_tolerance=False`` scores the whole path to ``goal_q``.
* **Time limit** per query (``time_limit_s``); a query without an exact solution by
  then is a failure. Planning time is OMPL's own solve time (it includes the
  Python-to-JAX checker calls); the simplified variant adds the simplification time.

Each method yields two rows: the raw path, and after OMPL's ``simplifySolution``
(shortcutting + smoothing). Both are scored by ``evaluate.path_metrics``.

OMPL is an optional extra: ``pip install "mjx_picker[planners]"``.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjx_picker import evaluate as ev
from mjx_picker._validate import ConfigError, check_choice, check_int_range, check_range, coerce_fields
from mjx_picker.envs import batch as env_batch

# The planners and their display names.
PLANNER_NAMES = {"rrt": "RRT", "rrt_connect": "RRT-Connect"}
MISSING = ('OMPL is not installed: pip install "mjx_picker[planners]" (the ompl package on PyPI). '
           "The RL rows of the evaluation run without it.")


def import_ompl():
    """``(ompl.base, ompl.geometric, ompl.util)``, or ImportError saying what to install."""
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(MISSING) from e
    return ob, og, ou


def available() -> bool:
    try:
        import_ompl()
    except ImportError:
        return False
    return True


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """An OMPL baseline.

    Attributes:
      algorithm: "rrt" or "rrt_connect".
      time_limit_s: wall-time budget of one query (s).
      resolution: largest joint change between collision-checked points on a motion (rad).
      range: the planners' step size in joint space (rad, Euclidean); 0 lets OMPL pick it.
      goal_bias: RRT's probability of sampling the goal.
      simplify_time_s: budget of OMPL's path simplification (s); 0 runs its default
        single full pass (shortcutting, smoothing) without a time budget.
      seed: OMPL's random seed (set once per process: OMPL ignores later calls).
      stop_at_tolerance: score each path up to its first waypoint within the env's
        goal tolerance of the target, where a policy's episode ends (the same task);
        False: the whole path to the goal configuration.
      clearance: plan only through configurations at least this far (m) from every
        obstacle (``evaluate.config_checker``); 0: collision-free is enough.
    """

    algorithm: str = "rrt_connect"
    time_limit_s: float = 10.0
    resolution: float = 0.05
    range: float = 0.0
    goal_bias: float = 0.05
    simplify_time_s: float = 0.0
    seed: int = 0
    stop_at_tolerance: bool = True
    clearance: float = 0.0

    def __post_init__(self):
        coerce_fields(self)
        check_choice("algorithm", self.algorithm, tuple(PLANNER_NAMES))
        check_range("time_limit_s", self.time_limit_s, 0.0, 3600.0, low_inclusive=False)
        check_range("resolution", self.resolution, 0.0, 1.0, low_inclusive=False)
        check_range("range", self.range, 0.0, 100.0)
        check_range("goal_bias", self.goal_bias, 0.0, 1.0)
        check_range("simplify_time_s", self.simplify_time_s, 0.0, 3600.0)
        check_int_range("seed", self.seed, 0, 2 ** 31 - 1)
        check_choice("stop_at_tolerance", self.stop_at_tolerance, (True, False))
        check_range("clearance", self.clearance, 0.0, 0.5)


# ``valid(qs (K, n), scene) -> (K,) bool``: inside the joint limits and collision-free.
make_checker = ev.config_checker


class _BatchChecker:
    """Host-side wrapper: checks in fixed batch sizes (compiled once each, before timing).

    The checks run on the host CPU even where an accelerator is the default device: OMPL
    asks for one state or one short segment at a time, and each call would otherwise pay
    a device round trip.
    """

    SIZES = (1, 16, 64)

    def __init__(self, checker, scene, num_joints: int):
        self.device = jax.devices("cpu")[0]
        self.checker, self.n = checker, num_joints
        self.scene = jax.device_put(scene, self.device)
        self.states = 0

    def _check(self, qs: np.ndarray):
        return self.checker(jax.device_put(qs, self.device), self.scene)

    def warm_up(self) -> None:
        for size in self.SIZES:
            jax.block_until_ready(self._check(np.zeros((size, self.n), np.float32)))

    def __call__(self, qs: np.ndarray) -> bool:
        """True if every configuration is valid (stops at the first invalid chunk)."""
        qs = np.asarray(qs, np.float32)
        big = self.SIZES[-1]
        for i in range(0, qs.shape[0], big):
            part = qs[i:i + big]
            k = part.shape[0]
            size = next(s for s in self.SIZES if s >= k)
            if size != k:
                part = np.concatenate([part, np.repeat(part[:1], size - k, axis=0)])
            self.states += k
            if not bool(np.all(np.asarray(self._check(part))[:k])):
                return False
        return True


@dataclasses.dataclass
class PlanOutcome:
    """One query's raw and simplified paths (waypoints as planned, not densified)."""

    found: bool
    path: np.ndarray
    simplified: np.ndarray
    planning_time_s: float
    simplify_time_s: float
    collision_checks: int


def plan_queries(queries: ev.Queries, config: PlannerConfig = PlannerConfig(),
                 progress: Callable[[int, int], None] | None = None) -> list[PlanOutcome]:
    """Plans every query with OMPL (one query at a time: OMPL is sequential)."""
    ob, og, ou = import_ompl()
    ev._check_queries(queries)
    env = ev.query_env(queries)
    n = env.robot.num_joints
    ou.setLogLevel(ou.LOG_ERROR)
    ou.RNG.setSeed(config.seed)
    checker = make_checker(env, config.clearance)
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(env.robot.joint_lower[i]))
        bounds.setHigh(i, float(env.robot.joint_upper[i]))
    space.setBounds(bounds)
    scenes_ = jax.tree.map(jnp.asarray, queries.scenes)
    outcomes = []
    for qi in range(len(queries)):
        scene = jax.tree.map(lambda x: x[qi], scenes_)
        check = _BatchChecker(checker, scene, n)
        check.warm_up()  # compiles (first query only) and touches the scene outside the timed solve
        outcomes.append(_plan_one(ob, og, space, n, check, np.asarray(queries.scenes.start_q[qi], np.float64),
                                  np.asarray(queries.scenes.goal_q[qi], np.float64), config))
        if progress is not None:
            progress(qi + 1, len(queries))
    return outcomes


def _plan_one(ob, og, space, n, check: _BatchChecker, start: np.ndarray, goal: np.ndarray,
              config: PlannerConfig) -> PlanOutcome:
    ss = og.SimpleSetup(space)
    to_np = lambda s: np.array([s[i] for i in range(n)])  # noqa: E731
    ss.setStateValidityChecker(lambda s: check(to_np(s)[None]))
    si = ss.getSpaceInformation()

    class Motion(ob.MotionValidator):
        def checkMotion(self, s1, s2, *rest):
            return check(ev.segment_points(to_np(s1), to_np(s2), config.resolution))

    motion = Motion(si)
    si.setMotionValidator(motion)
    planner = og.RRTConnect(si) if config.algorithm == "rrt_connect" else og.RRT(si)
    if config.range > 0:
        planner.setRange(config.range)
    if config.algorithm == "rrt":
        planner.setGoalBias(config.goal_bias)
    ss.setPlanner(planner)
    s0, s1 = space.allocState(), space.allocState()
    for i in range(n):
        s0[i], s1[i] = float(start[i]), float(goal[i])
    ss.setStartAndGoalStates(s0, s1)
    t0 = time.perf_counter()
    ss.solve(config.time_limit_s)
    planning = time.perf_counter() - t0
    found = bool(ss.haveExactSolutionPath())
    if not found:
        empty = np.zeros((0, n))
        return PlanOutcome(False, empty, empty, planning, 0.0, check.states)
    path = ss.getSolutionPath()
    raw = np.array([to_np(path.getState(i)) for i in range(path.getStateCount())])
    t0 = time.perf_counter()
    if config.simplify_time_s > 0:
        ss.simplifySolution(config.simplify_time_s)
    else:
        ss.simplifySolution()
    simplify = time.perf_counter() - t0
    path = ss.getSolutionPath()
    simplified = np.array([to_np(path.getState(i)) for i in range(path.getStateCount())])
    return PlanOutcome(True, raw, simplified, planning, simplify, check.states)


@dataclasses.dataclass(frozen=True)
class CertifiedQueries:
    """The queries of a candidate set that have a known collision-free joint path.

    Attributes:
      queries: the certified queries (``ev.subset`` of the candidates).
      kept: their indices among the candidates.
      candidates: how many queries were tried.
      paths: each certified query's path, densified at the resolution it was checked at.
      time_limit_s, resolution: RRT-Connect's budget per query and the check resolution.
      clearance: the margin (m) the paths keep from every obstacle (0: free is enough).
    """

    queries: ev.Queries
    kept: np.ndarray
    candidates: int
    paths: list[np.ndarray]
    time_limit_s: float
    resolution: float
    clearance: float = 0.0

    @property
    def fraction(self) -> float:
        """The share of the candidates kept."""
        return len(self.kept) / self.candidates


def certify_queries(queries: ev.Queries, time_limit_s: float = 10.0, resolution: float = 0.05,
                    progress: Callable[[int, int], None] | None = None, clearance: float = 0.0) -> CertifiedQueries:
    """Keeps the queries for which RRT-Connect finds a path within ``time_limit_s`` that the
    env's own collision model, checked again every ``resolution`` rad, finds free and
    ending at the goal configuration (so the query is solvable; the rest are dropped).
    With ``clearance`` (m) the path must also keep that margin from every obstacle (its
    start and goal configurations included), so fewer queries may be kept."""
    config = PlannerConfig("rrt_connect", time_limit_s=time_limit_s, resolution=resolution, stop_at_tolerance=False,
                           clearance=clearance)
    outcomes = plan_queries(queries, config, progress)
    env = ev.query_env(queries)
    found = np.array([o.found for o in outcomes])
    paths = [ev.densify(o.path, resolution) if o.found else np.asarray(queries.scenes.start_q[i])[None]
             for i, o in enumerate(outcomes)]
    checked = ev.path_metrics(env, queries.scenes, paths, found=found)
    kept = np.flatnonzero(checked["success"])
    return CertifiedQueries(queries=ev.subset(queries, kept), kept=kept, candidates=len(queries),
                            paths=[paths[i] for i in kept], time_limit_s=time_limit_s, resolution=resolution,
                            clearance=clearance)


def save_certified(cert: CertifiedQueries, path: str) -> None:
    """Writes a certified set, its paths with it, as one ``.npz`` (``load_certified``)."""
    arrays, meta = ev.query_arrays(cert.queries)
    meta.update(candidates=cert.candidates, time_limit_s=cert.time_limit_s, resolution=cert.resolution)
    if cert.clearance:
        meta.update(clearance=cert.clearance)  # absent: 0 (the sets written before the field)
    paths = env_batch.path_arrays(cert.paths, cert.queries.scenes.start_q.shape[-1])
    np.savez_compressed(path, meta=np.array(json.dumps(meta)), kept=np.asarray(cert.kept), **paths, **arrays)


def load_certified(path: str) -> CertifiedQueries:
    """Reads a set written by ``save_certified`` (its scenes checked against the env's layout)."""
    with np.load(path) as data:
        meta = json.loads(str(data["meta"]))
        queries = ev.queries_from_arrays(data, meta, path)
        paths = env_batch.paths_from_arrays(data)
        kept = np.asarray(data["kept"])
    return CertifiedQueries(queries=queries, kept=kept, candidates=int(meta["candidates"]), paths=list(paths),
                            time_limit_s=float(meta["time_limit_s"]), resolution=float(meta["resolution"]),
                            clearance=float(meta.get("clearance", 0.0)))


def certified_differences(path, env: str, num: int, seed: int = 0, time_limit_s: float = 10.0) -> list[str] | None:
    """What differs between the certified set in ``path`` and the one ``certified_set`` would
    make (None: no file; empty: it fits). Reads the file's metadata only."""
    path = Path(path)
    if not path.exists():
        return None
    with np.load(path) as data:
        meta = json.loads(str(data["meta"]))
    if "candidates" not in meta:
        return [f"{path.name} holds plain queries, not a certified set"]
    meta = {"clearance": 0.0, **meta}  # a set written without the field has none
    wanted = {"env": env, "candidates": num, "seed": seed, "time_limit_s": float(time_limit_s), "env_overrides": {},
              "clearance": 0.0}
    return [f"{k}: {meta.get(k)!r} in {path.name} vs {v!r} wanted" for k, v in wanted.items() if meta.get(k) != v]


def certified_name(env: str, num: int, seed: int = 0) -> str:
    """The file name of a certified set of ``num`` candidates of ``env`` drawn from ``seed``
    (as kept in a folder of sets, e.g. ``benchmarks/results/certified``)."""
    return f"{env}_seed{seed}_{num}.npz"


def certified_set(env: str, num: int, path, *, seed: int = 0, time_limit_s: float = 10.0, source=None,
                  log: Callable[[str], None] | None = None) -> CertifiedQueries:
    """The certified queries among ``num`` candidates of ``env`` drawn from ``seed``
    (``ev.make_queries``), with RRT-Connect at ``time_limit_s`` as the certificate.

    Read from ``path`` if it holds this set; else copied there from ``source`` (e.g. a
    committed set of the same settings) if that holds it; else certified here (OMPL
    needed) and written to ``path``. A file at ``path`` made with other settings is
    refused with a ``ConfigError`` naming what differs, never replaced.
    """
    path = Path(path)
    differs = certified_differences(path, env, num, seed, time_limit_s)
    if differs:
        raise ConfigError(f"{path} is another certified set: " + "; ".join(differs))
    if differs is None and source is not None and certified_differences(source, env, num, seed, time_limit_s) == []:
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, path)
    if path.exists():
        cert = load_certified(str(path))
    else:
        if not available():
            raise ConfigError(f"{env} is a hard tier: its queries must be certified, and {MISSING}")
        if log:
            log(f"[{env}] certifying {num} candidate queries (RRT-Connect, {time_limit_s:g} s each at most)")
        cert = certify_queries(ev.make_queries(env, num, seed=seed), time_limit_s)
        path.parent.mkdir(parents=True, exist_ok=True)
        save_certified(cert, str(path))
    if log:
        log(f"[{env}] certified {len(cert.kept)} of {cert.candidates} candidate queries ({path.name})")
    return cert


def shortcut_demonstrations(cert: CertifiedQueries) -> CertifiedQueries:
    """The certified set with each path replaced by its greedy shortcut (``evaluate.shortcut``,
    densified at the env's ``max_joint_step``, keeping the set's ``clearance``) where that
    shortcut is free and reaches the target, else by the path itself densified so: paths a
    training env can follow one action a waypoint (``TrainConfig.demonstrations``)."""
    step = ev.query_env(cert.queries).config.max_joint_step
    got = ev.horizon_steps(cert.queries, cert.paths, clearance=cert.clearance)
    paths = [short if free else ev.densify(p, step)
             for short, p, free in zip(got["shortcut_paths"], cert.paths, got["shortcut_free"])]
    return dataclasses.replace(cert, paths=[np.asarray(p, np.float64) for p in paths], resolution=step)


def demonstration_set(env: str, num: int, path, *, seed: int = 1, time_limit_s: float = 10.0,
                      clearance: float = 0.0, log: Callable[[str], None] | None = None) -> CertifiedQueries:
    """Training demonstrations of ``env`` written to ``path`` (``save_certified``'s format):
    the certified queries among ``num`` candidates drawn from ``seed`` (RRT-Connect within
    ``time_limit_s``), their paths shortcut (``shortcut_demonstrations``), both keeping
    ``clearance`` (m) from every obstacle. ``seed`` must not be the evaluation queries' 0,
    so that no held-out scene is demonstrated."""
    check_int_range("seed", seed, 1, 2 ** 31 - 1)
    if not available():
        raise ConfigError(f"demonstrations are planned paths, and {MISSING}")
    if log:
        log(f"[{env}] planning {num} demonstrations (RRT-Connect, {time_limit_s:g} s each at most, seed {seed})")
    demo = shortcut_demonstrations(certify_queries(ev.make_queries(env, num, seed=seed), time_limit_s,
                                                   clearance=clearance))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    save_certified(demo, str(path))
    if log:
        log(f"[{env}] {len(demo.kept)} of {num} candidates have a demonstration ({path})")
    return demo


def certificate_summary(path) -> dict:
    """What a result file records of the certified set in ``path`` (its metadata and the
    number kept, read without building the scenes)."""
    with np.load(path) as data:
        meta = json.loads(str(data["meta"]))
        kept = int(data["kept"].shape[0])
    return {"candidates": int(meta["candidates"]), "kept": kept, "time_limit_s": float(meta["time_limit_s"]),
            "resolution": float(meta["resolution"])}


def evaluate_planner(queries: ev.Queries, config: PlannerConfig = PlannerConfig(),
                     progress: Callable[[int, int], None] | None = None) -> tuple[ev.EvalResult, ev.EvalResult]:
    """RRT / RRT-Connect on ``queries``: ``(raw, simplified)`` results, scored like the RL planner."""
    outcomes = plan_queries(queries, config, progress)
    env = ev.query_env(queries)
    found = np.array([o.found for o in outcomes])
    name = PLANNER_NAMES[config.algorithm]
    results = []
    for label, attr, extra in ((name, "path", None), (f"{name} (simplified)", "simplified", "simplify_time_s")):
        # A query without a path stays at its start (its offset is the start's).
        paths = [ev.densify(getattr(o, attr), config.resolution) if o.found else
                 np.asarray(queries.scenes.start_q[i])[None] for i, o in enumerate(outcomes)]
        per_query = ev.path_metrics(env, queries.scenes, paths, found=found,
                                    stop_at_tolerance=config.stop_at_tolerance)
        per_query["planning_time_s"] = np.array(
            [o.planning_time_s + (getattr(o, extra) if extra else 0.0) for o in outcomes])
        per_query["collision_checks"] = np.array([o.collision_checks for o in outcomes])
        summary = ev.summarize(per_query)
        summary.update(latency_s=float(np.median(per_query["planning_time_s"])),
                       time_limit_s=config.time_limit_s, resolution=config.resolution,
                       stop_at_tolerance=config.stop_at_tolerance,
                       found_rate=float(found.mean()))
        results.append(ev.EvalResult(method=label, env=queries.env, per_query=per_query, summary=summary,
                                     paths=[getattr(o, attr) for o in outcomes]))
    return results[0], results[1]
