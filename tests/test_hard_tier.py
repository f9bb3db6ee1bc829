"""The hard tiers (citrus_dense, grid_ur10_dense), certified query sets on disk and the ray observation."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_picker import evaluate as ev
from mjx_picker import geometry, planners, scenes
from mjx_picker._validate import ConfigError
from mjx_picker.envs import make_env

needs_ompl = pytest.mark.skipif(not planners.available(), reason="OMPL is not installed")


@functools.lru_cache(maxsize=None)
def dense_queries(name="citrus_dense", num=6):
    return ev.make_queries(name, num, seed=3)


# The UR10's wrist (two short links at right angles) leans out of the hole's cone at the
# goal, and the cover elements it touches are pruned: a notch that may open the straight
# way in for a few grid scenes (about 1 in 13 of 64 measured).
@pytest.mark.parametrize("name, kind, closed_share", [("citrus_dense", scenes.KIND_LEAF, 1.0),
                                                      ("grid_ur10_dense", scenes.KIND_COVER, 0.5)])
def test_dense_scenes_are_padded_certified_at_both_ends_and_closed_toward_the_start(name, kind, closed_share):
    env = make_env(name)
    cfg = env.config.scene
    q = dense_queries(name)
    s = jax.tree.map(jnp.asarray, q.scenes)
    n = len(q)
    # One padded layout: the config's slot counts whatever the scene.
    assert s.obstacles.capsule_p0.shape == (n, cfg.max_capsules, 3)
    assert s.obstacles.sphere_center.shape == (n, cfg.max_spheres, 3)
    assert bool(jnp.all(s.valid))
    robot = env.robot
    margin = cfg.solvability.clearance_margin
    for qs in (s.start_q, s.goal_q):
        _, clearance = jax.vmap(env.sense)(qs, s)
        assert float(clearance.distance.min()) >= margin - 1e-5
    origins = jax.vmap(robot.fk)(s.goal_q)
    np.testing.assert_allclose(origins[:, -1], s.target, atol=1e-5)
    leaves = np.asarray((s.sphere_kind == kind) & s.obstacles.sphere_mask)
    assert leaves.sum(1).min() >= cfg.pocket.num_elements // 2
    # The last link comes in along an axis at the configured angle from the start's end
    # effector, through a hole at least as wide as configured.
    axis = origins[:, -2] - origins[:, -1]
    axis = axis / jnp.linalg.norm(axis, axis=1, keepdims=True)
    start_ee = jax.vmap(robot.fk)(s.start_q)[:, -1]
    toward = start_ee - s.target
    gap = jnp.linalg.norm(toward, axis=1)
    toward = toward / gap[:, None]
    angle = np.degrees(np.arccos(np.clip(np.asarray(jnp.sum(axis * toward, 1)), -1, 1)))
    lo, hi = cfg.pocket.approach_angle_deg
    assert np.all((angle >= lo - 0.5) & (angle <= hi + 0.5)), angle
    leaf_d = []
    for i in range(n):  # distance from the last link's axis to the nearest leaf surface, by numpy
        a, b = np.asarray(origins[i, -2]), np.asarray(origins[i, -1])
        c = np.asarray(s.obstacles.sphere_center[i])[leaves[i]]
        r = np.asarray(s.obstacles.sphere_radius[i])[leaves[i]]
        t = np.clip((c - a) @ (b - a) / np.dot(b - a, b - a), 0, 1)
        leaf_d.append(np.min(np.linalg.norm(c - a - t[:, None] * (b - a), axis=1) - r))
    assert 2 * min(leaf_d) >= cfg.pocket.opening_width[0] - 1e-4
    # The straight way in, the last link's capsule swept from the start's end effector to
    # the target, meets an obstacle (in every scene, or the share given).
    radius = robot.link_radii[-1:]
    swept = jax.vmap(lambda a, b, sc: geometry.obstacle_distances(a[None], b[None], radius, sc.obstacles,
                                                                  jnp.zeros(1, bool)).min())(start_ee, s.target, s)
    assert np.mean(np.asarray(swept) < 0.0) >= closed_share, swept


@needs_ompl
def test_a_certified_set_is_made_once_reloads_and_every_path_rechecks(tmp_path, monkeypatch):
    # The candidates are the first of the file's shared queries (drawn once, not again here;
    # drawn before the patch, so that the test also runs alone).
    shared = dense_queries()
    monkeypatch.setattr(ev, "make_queries", lambda env, num, seed: ev.subset(shared, range(num)))
    path = tmp_path / "dense.npz"
    cert = planners.certified_set("citrus_dense", 3, path, seed=3, time_limit_s=5.0)
    assert len(cert.kept) >= 2 and path.exists()
    # Made once: read back, or copied from a source holding the same set; never replaced.
    again = planners.certified_set("citrus_dense", 3, path, seed=3, time_limit_s=5.0)
    copy = tmp_path / "copy.npz"
    planners.certified_set("citrus_dense", 3, copy, seed=3, time_limit_s=5.0, source=path)
    assert list(again.kept) == list(cert.kept) and copy.read_bytes() == path.read_bytes()
    for wrong, field in (({"num": 4}, "candidates: 3"), ({"seed": 4}, "seed: 3"),
                         ({"time_limit_s": 1.0}, "time_limit_s: 5.0"), ({"env": "citrus_a"}, "env: 'citrus_dense'")):
        args = {"env": "citrus_dense", "num": 3, "seed": 3, "time_limit_s": 5.0, **wrong}
        with pytest.raises(ConfigError, match=field):
            planners.certified_set(args.pop("env"), args.pop("num"), path, **args)
    plain = tmp_path / "plain.npz"
    ev.save_queries(dense_queries(), str(plain))
    with pytest.raises(ConfigError, match="plain queries"):
        planners.certified_set("citrus_dense", 6, plain, seed=3)
    back = planners.load_certified(str(path))
    assert back.candidates == 3 and list(back.kept) == list(cert.kept)
    assert back.time_limit_s == 5.0 and back.resolution == cert.resolution
    np.testing.assert_array_equal(back.queries.scenes.target, cert.queries.scenes.target)
    check = planners.make_checker(ev.query_env(back.queries))
    longest = max(len(p) for p in back.paths)  # each path padded with its last waypoint: one compiled shape
    for i, p in enumerate(back.paths):
        np.testing.assert_array_equal(p, cert.paths[i])
        scene = jax.tree.map(lambda x: jnp.asarray(x[i]), back.queries.scenes)
        padded = np.concatenate([p, np.repeat(p[-1:], longest - len(p), axis=0)])
        assert np.all(np.asarray(check(jnp.asarray(padded, jnp.float32), scene)))
        assert np.max(np.abs(np.diff(p, axis=0))) <= back.resolution + 1e-6
        np.testing.assert_allclose(p[[0, -1]], np.stack([back.queries.scenes.start_q[i],
                                                         back.queries.scenes.goal_q[i]]), atol=1e-6)


def _hand_built():
    return geometry.Obstacles(
        capsule_p0=jnp.array([[0.3, -0.2, 0.0], [0.0, 0.3, 0.5], [9.0, 9.0, 9.0]]),
        capsule_p1=jnp.array([[0.3, 0.2, 0.0], [0.0, 0.3, 0.5], [9.0, 9.0, 10.0]]),
        capsule_radius=jnp.array([0.05, 0.08, 0.1]), capsule_mask=jnp.array([True, True, False]),
        sphere_center=jnp.array([[0.0, 0.0, 0.4], [0.0, -0.3, 0.0], [0.1, 0.0, 0.0]]),
        sphere_radius=jnp.array([0.1, 0.06, 0.05]), sphere_mask=jnp.array([True, True, False]),
        ground_z=jnp.asarray(-0.3))


def _marched(origins, directions, ob, max_range, step=1e-4):
    """Reference: the first point along each ray inside an obstacle, marched in numpy."""
    t = np.arange(0.0, max_range + step, step)
    out = np.full((len(origins), len(directions)), max_range)
    for i, o in enumerate(origins):
        for j, d in enumerate(directions):
            p = o + t[:, None] * d
            inside = p[:, 2] <= float(ob.ground_z)
            for a, b, r, m in zip(*(np.asarray(x) for x in (ob.capsule_p0, ob.capsule_p1, ob.capsule_radius,
                                                            ob.capsule_mask))):
                if m:
                    s = np.clip((p - a) @ (b - a) / max(np.dot(b - a, b - a), 1e-12), 0, 1)
                    inside |= np.linalg.norm(p - a - s[:, None] * (b - a), axis=1) <= r
            for c, r, m in zip(*(np.asarray(x) for x in (ob.sphere_center, ob.sphere_radius, ob.sphere_mask))):
                if m:
                    inside |= np.linalg.norm(p - c, axis=1) <= r
            if inside.any():
                out[i, j] = t[np.argmax(inside)]
    return out


def test_ray_distances_match_a_marched_reference():
    ob = _hand_built()
    origins = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.1, 0.1, 0.1], [0.1, 0.0, 0.0]], np.float32)
    directions = geometry.fibonacci_sphere(48)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0, atol=1e-6)
    got = np.asarray(jax.jit(geometry.ray_distances, static_argnums=3)(
        jnp.asarray(origins), jnp.asarray(directions), ob, 0.6))
    ref = _marched(origins, directions, ob, 0.6)
    np.testing.assert_allclose(got, ref, atol=2e-4)
    assert np.all(got[1] == 0.0)          # inside the first capsule
    assert 0.2 < np.mean(got < 0.6) < 0.9  # some rays hit, some do not


def test_the_ray_observation_is_appended_and_equals_the_rays():
    base = make_env("citrus_a")
    env = make_env("citrus_a", obs_rays=12, ray_range=0.4)
    assert env.observation_size == base.observation_size + 24
    assert env.observation_layout()[-2:] == [("ee_rays", 12), ("wrist_rays", 12)]
    # A hand-built scene around the home pose's end effector and wrist (no sampler to compile).
    shift = jnp.array([0.3, 0.0, 0.6])
    ob = _hand_built()
    ob = ob.replace(capsule_p0=ob.capsule_p0 + shift, capsule_p1=ob.capsule_p1 + shift,
                    sphere_center=ob.sphere_center + shift, ground_z=jnp.asarray(0.0))
    robot = env.robot
    scene = scenes.Scene(
        obstacles=ob, capsule_kind=jnp.zeros(3, jnp.int32), sphere_kind=jnp.zeros(3, jnp.int32),
        target=jnp.array([0.6, 0.0, 0.75]), target_radius=jnp.asarray(0.04), target_space_center=jnp.zeros(3),
        start_q=robot.home, goal_q=robot.home, valid=jnp.asarray(True), num_pruned=jnp.asarray(0, jnp.int32))
    obs = np.asarray(jax.jit(env.reset_to)(scene).obs)
    rays = obs[-24:].reshape(2, 12)
    origins = np.asarray(robot.fk(robot.home))
    ref = _marched(origins[[-1, -2]], geometry.fibonacci_sphere(12), ob, 0.4) / 0.4
    np.testing.assert_allclose(rays, ref, atol=1e-3)
    assert 0 < np.mean(rays < 1.0) < 1
    np.testing.assert_allclose(obs[:-24], np.asarray(jax.jit(base.reset_to)(scene).obs), atol=1e-6)


@pytest.mark.parametrize("env, overrides, field", [
    ("citrus_dense", {"scene": {"pocket": {"opening_width": (0.08, 0.12)}}}, "scene.pocket.opening_width[0]"),
    ("citrus_dense", {"scene": {"pocket": {"num_elements": 60}}}, "scene.max_spheres"),
    ("citrus_dense", {"scene": {"pocket": {"shell_radius": (0.09, 0.14)}}}, "scene.pocket.shell_radius[0]"),
    ("citrus_dense", {"scene": {"pocket": {"approach_angle_deg": (40.0, 90.0)}}},
     "scene.pocket.approach_angle_deg[0]"),
    ("citrus_dense", {"scene": {"pocket": {"approach_angle_deg": (60.0, 200.0)}}},
     "scene.pocket.approach_angle_deg[1]"),
    ("citrus_dense", {"obs_rays": -1}, "obs_rays"),
    ("citrus_dense", {"ray_range": 0.0}, "ray_range"),
    # The UR10's last link is thicker (0.04 m): citrus_dense's opening would not let it through.
    ("grid_ur10_dense", {"scene": {"pocket": {"opening_width": (0.11, 0.13)}}}, "scene.pocket.opening_width[0]"),
    ("grid_ur10_dense", {"scene": {"pocket": {"num_elements": 60}}}, "scene.max_spheres"),
    ("grid_ur10_dense", {"scene": {"pocket": {"element_radius": (0.0, 0.04)}}}, "scene.pocket.element_radius[0]"),
])
def test_bad_hard_tier_settings_fail_at_construction(env, overrides, field):
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        make_env(env, **overrides)


@pytest.mark.parametrize("name", ["citrus_dense", "grid_ur10_dense"])
def test_the_learning_benchmark_reads_its_committed_certified_set(name):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import learning

    assert (learning.CERTIFIED / f"{name}_seed0_200.npz").exists()  # else it would certify for minutes
    q, cert = learning.evaluation_queries(name, 200, learning.CERTIFIED, 10.0, lambda message: None)
    assert cert["candidates"] == 200 and cert["kept"] == len(q) >= 190 and cert["time_limit_s"] == 10.0
    cfg = make_env(name).config.scene
    assert q.scenes.obstacles.sphere_center.shape == (len(q), cfg.max_spheres, 3)


def test_the_hard_tiers_step_limits_cover_the_committed_certified_paths():
    """Every certified query's known free path (its shortcut, ``benchmarks/horizon.py``)
    fits its env's episode, so the step limit caps no policy below what a planner showed."""
    from pathlib import Path
    import json

    result = json.loads((Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "horizon_cpu.json").read_text())
    records = {r["env"]: r for r in result["records"]}
    for name in ("citrus_dense", "grid_ur10_dense"):
        limit = make_env(name).config.max_steps
        assert records[name]["max_steps"] == limit
        assert max(records[name]["per_query"]["shortcut"]) <= limit and records[name]["within_max_steps"]["shortcut"] == 1.0
