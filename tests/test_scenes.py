"""Scenes: certified collision-free starts and reachable goals, determinism, clutter."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import batch_reset, compiled

from mjx_picker import geometry, scenes
from mjx_picker._validate import ConfigError
from mjx_picker.envs import make_env

ENVS = ["citrus_a", "citrus_b", "citrus_c", "grid_ur10"]


def _clearance(robot, q, scene):
    links = robot.link_capsules(robot.fk(q))
    return geometry.arm_clearance(links.p0, links.p1, links.radius, scene.obstacles,
                                  scenes.ground_links(robot)).distance.min()


@pytest.mark.parametrize("name", ENVS)
def test_start_collision_free_and_goal_reachable(name):
    env, _, _ = compiled(name)
    scene = batch_reset(name).info["scene"]
    cfg = env.config.scene
    robot = env.robot
    assert bool(jnp.all(scene.valid))
    start_clear = jax.jit(jax.vmap(lambda q, s: _clearance(robot, q, s)))(scene.start_q, scene)
    goal_clear = jax.jit(jax.vmap(lambda q, s: _clearance(robot, q, s)))(scene.goal_q, scene)
    margin = cfg.solvability.clearance_margin
    assert float(start_clear.min()) >= margin - 1e-5
    assert float(goal_clear.min()) >= margin - 1e-5
    # The goal configuration puts the end effector on the target, and the target is
    # in the target sphere of Fig. 3.
    ee = jax.vmap(lambda q: robot.fk(q)[-1])(scene.goal_q)
    np.testing.assert_allclose(ee, scene.target, atol=1e-5)
    to_center = jnp.linalg.norm(scene.target - scene.target_space_center, axis=-1)
    assert float(to_center.max()) <= cfg.target_space.radius + cfg.solvability.ik_tolerance
    # Joint limits hold.
    for q in (scene.start_q, scene.goal_q):
        assert bool(jnp.all(q >= robot.joint_lower - 1e-6)) and bool(jnp.all(q <= robot.joint_upper + 1e-6))
    # Padding: masks within the configured slots.
    assert scene.obstacles.capsule_mask.shape[-1] == cfg.max_capsules
    assert scene.obstacles.sphere_mask.shape[-1] == cfg.max_spheres


def test_scenes_are_deterministic_per_key_and_differ_across_keys():
    env, reset, _ = compiled("citrus_a")
    keys = jax.random.split(jax.random.key(0), 32)
    a = reset(keys).info["scene"]
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(reset(keys).info["scene"])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # The same keys through the chunked sampler (another program, so float32 rounding may
    # differ in the last place): the same scenes.
    b = batch_reset("citrus_a").info["scene"]
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-6)
    assert float(jnp.abs(a.target[0] - a.target[1]).max()) > 1e-3
    assert float(jnp.abs(a.obstacles.capsule_p1[0] - a.obstacles.capsule_p1[1]).max()) > 1e-3


def test_clutter_rises_from_a_to_c():
    counts = []
    for name in ("citrus_a", "citrus_b", "citrus_c"):
        s = batch_reset(name).info["scene"]
        counts.append(float(s.obstacles.capsule_mask.sum(-1).mean() + s.obstacles.sphere_mask.sum(-1).mean()))
    assert counts[0] < counts[1] < counts[2]


def test_pruning_is_rare():
    for name in ENVS:
        s = batch_reset(name).info["scene"]
        total = s.obstacles.capsule_mask.sum(-1) + s.obstacles.sphere_mask.sum(-1) + s.num_pruned
        assert float((s.num_pruned / total).mean()) < 0.1, name


def test_target_points_fill_the_sphere_uniformly_in_volume():
    space = scenes.TargetSpaceConfig(center=(0.5, 0.0, 0.6), center_jitter=0.0, radius=0.2)
    pts, center = scenes.sample_target_points(jax.random.key(3), space, 20000)
    r = np.linalg.norm(np.asarray(pts - center), axis=-1)
    assert r.max() <= 0.2 + 1e-6
    # Uniform in volume: P(r < R/2) = 1/8.
    assert abs((r < 0.1).mean() - 0.125) < 0.01


def test_bad_scene_configs_name_the_field():
    with pytest.raises(ConfigError, match="scene.branch_radius"):
        scenes.CitrusTreeConfig(branch_radius=(-0.01, 0.02))
    with pytest.raises(ConfigError, match="scene.max_capsules"):
        scenes.CitrusTreeConfig(num_branches=(20, 30), max_capsules=16)
    with pytest.raises(ConfigError, match="scene.max_spheres"):
        scenes.CitrusTreeConfig(num_fruits=(10, 40), max_spheres=32)
    with pytest.raises(ConfigError, match="target_space.radius"):
        scenes.TargetSpaceConfig(radius=-0.1)
    with pytest.raises(ConfigError, match="num_fruits"):
        scenes.CitrusTreeConfig(num_fruits=(10, 5))
    far = scenes.TargetSpaceConfig(center=(1.4, 0.0, 0.8))
    with pytest.raises(ConfigError, match="scene.target_space.*beyond"):
        make_env("citrus_a", scene={"target_space": far})
    with pytest.raises(ConfigError, match="scene.max_capsules"):
        make_env("grid_ur10", **{"scene.num_droppers": (2, 30)})
