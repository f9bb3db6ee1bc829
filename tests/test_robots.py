"""Forward kinematics through MJX against an independent numpy D-H chain."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_picker import robots
from mjx_picker._validate import ConfigError


def numpy_dh(spec: robots.DHArmSpec, q: np.ndarray) -> np.ndarray:
    """Frame origins by the textbook product of standard D-H matrices (float64)."""
    T = np.eye(4)
    out = [T[:3, 3].copy()]
    for i, qi in enumerate(q):
        th = qi + math.radians(spec.theta_offset_deg[i])
        al = math.radians(spec.alpha_deg[i])
        ct, st, ca, sa = math.cos(th), math.sin(th), math.cos(al), math.sin(al)
        A = np.array([[ct, -st * ca, st * sa, spec.a[i] * ct],
                      [st, ct * ca, -ct * sa, spec.a[i] * st],
                      [0.0, sa, ca, spec.d[i]],
                      [0.0, 0.0, 0.0, 1.0]])
        T = T @ A
        out.append(T[:3, 3].copy())
    return np.array(out)


@pytest.mark.parametrize("make", [robots.citrus_arm, robots.ur10])
def test_fk_matches_numpy_dh(make):
    robot = make()
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(robot.joint_lower), np.asarray(robot.joint_upper)
    q = rng.uniform(lo, hi, (64, robot.num_joints))
    got = np.asarray(jax.jit(jax.vmap(robot.fk))(jnp.asarray(q, jnp.float32)))
    ref = np.stack([numpy_dh(robot.spec, x) for x in q])
    assert got.shape == (64, robot.num_joints + 1, 3)
    np.testing.assert_allclose(got, ref, atol=2e-6)


@pytest.mark.parametrize("make", [robots.citrus_arm, robots.ur10])
def test_mjcf_matches_mujoco_cpu_and_has_ee_site(make):
    robot = make()
    m = robot.mj_model
    d = mujoco.MjData(m)
    q = np.random.default_rng(1).uniform(-1, 1, robot.num_joints)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ee")
    np.testing.assert_allclose(d.site_xpos[site], numpy_dh(robot.spec, q)[-1], atol=1e-9)
    np.testing.assert_allclose(np.asarray(robot.fk(jnp.asarray(q, jnp.float32)))[-1], d.site_xpos[site], atol=2e-6)
    np.testing.assert_allclose(m.jnt_range, np.radians(np.stack([robot.spec.joint_lower_deg,
                                                                  robot.spec.joint_upper_deg], 1)), atol=1e-7)


@pytest.mark.parametrize("make", [robots.citrus_arm, robots.ur10])
def test_link_capsules_and_jacobians(make):
    robot = make()
    q = jnp.asarray(np.random.default_rng(2).uniform(-1, 1, robot.num_joints), jnp.float32)
    kin = robot.kinematics(q)
    caps = robot.link_capsules(kin.origins)
    assert caps.p0.shape == caps.p1.shape == (robot.num_joints, 3)
    np.testing.assert_allclose(caps.radius, robot.spec.link_radii)
    # Link capsule i joins frame i-1 and frame i.
    np.testing.assert_allclose(caps.p1[:-1], caps.p0[1:])
    # The analytic Jacobian of a point on each link equals autodiff through MJX.
    origins_jac = jax.jit(jax.jacfwd(robot.fk))(q)  # (n+1, 3, n)
    t = 0.3
    for link in range(robot.num_joints):
        ref = (1 - t) * origins_jac[link] + t * origins_jac[link + 1]
        got = robot.point_jacobian(kin, (1 - t) * kin.origins[link] + t * kin.origins[link + 1], link)
        np.testing.assert_allclose(got, ref, atol=2e-5)
    np.testing.assert_allclose(robot.ee_jacobian(kin), origins_jac[-1], atol=2e-5)


def test_home_poses_are_inside_limits_and_above_ground():
    for robot in (robots.citrus_arm(), robots.ur10()):
        origins = np.asarray(robot.fk(robot.home))
        assert origins[2:, 2].min() > 0.2
        assert np.all(np.asarray(robot.home) >= np.asarray(robot.joint_lower))


def test_bad_specs_name_the_field():
    spec = robots.CITRUS_ARM_SPEC
    import dataclasses

    with pytest.raises(ConfigError, match="link_radii\\[1\\]"):
        dataclasses.replace(spec, link_radii=(0.05, -0.01, 0.04, 0.03, 0.03, 0.03))
    with pytest.raises(ConfigError, match="a must have 6 entries"):
        dataclasses.replace(spec, a=(0.0, 0.38))
    with pytest.raises(ConfigError, match="joint_upper_deg\\[0\\]"):
        dataclasses.replace(spec, joint_upper_deg=(-180.0, 190.0, 170.0, 170.0, 120.0, 170.0))
    with pytest.raises(ConfigError, match="robot must be one of"):
        robots.get_robot("ur5")
    with pytest.raises(ValueError, match="q must have shape"):
        robots.citrus_arm().fk(jnp.zeros(5))


def test_the_mjx_kinematics_is_traced_once_per_robot(monkeypatch):
    """Every program that calls the kinematics (reset, step, the scene sampler, the planners)
    reuses one trace of MJX per robot, batched or not: tracing MJX cost ~1 s a call."""
    calls = []
    real = robots.mjx.kinematics
    monkeypatch.setattr(robots.mjx, "kinematics", lambda *a: calls.append(1) or real(*a))
    robot = robots.Robot(robots.CITRUS_ARM_SPEC)  # a new robot: nothing traced yet
    q = jnp.zeros((robot.num_joints,))
    jax.jit(robot.fk).lower(q)
    jax.jit(lambda q: robot.fk(q) + robot.kinematics(q).joint_anchors.sum()).lower(q)
    jax.jit(jax.vmap(robot.fk)).lower(jnp.zeros((5, robot.num_joints)))
    assert len(calls) == 1
    np.testing.assert_allclose(robot.fk(q), robots.get_robot("citrus_arm").fk(q), atol=0)
