"""Signed distances against MuJoCo's own mj_geomDistance and brute-force references."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_picker import geometry

_XML = """
<mujoco>
  <worldbody>
    <body name="a" mocap="true"><geom name="a" type="{ta}" size="{sa}"/></body>
    <body name="b" mocap="true"><geom name="b" type="{tb}" size="{sb}"/></body>
  </worldbody>
</mujoco>
"""


def _quat_z_to(v):
    """Quaternion rotating +z onto the direction v."""
    v = v / np.linalg.norm(v)
    z = np.array([0.0, 0.0, 1.0])
    c = np.dot(z, v)
    if c < -1 + 1e-12:
        return np.array([0.0, 1.0, 0.0, 0.0])
    axis = np.cross(z, v)
    q = np.array([1.0 + c, *axis])
    return q / np.linalg.norm(q)


def mujoco_distance(shape_a, shape_b):
    """Signed distance between two shapes by mj_geomDistance.

    A shape is ("sphere", centre, r) or ("capsule", p0, p1, r).
    """
    def spec(shape):
        if shape[0] == "sphere":
            return "sphere", f"{shape[2]}", shape[1], np.array([1.0, 0, 0, 0])
        _, p0, p1, r = shape
        half = np.linalg.norm(p1 - p0) / 2
        return "capsule", f"{r} {half}", (p0 + p1) / 2, _quat_z_to(p1 - p0)

    ta, sa, pa, qa = spec(shape_a)
    tb, sb, pb, qb = spec(shape_b)
    m = mujoco.MjModel.from_xml_string(_XML.format(ta=ta, sa=sa, tb=tb, sb=sb))
    d = mujoco.MjData(m)
    d.mocap_pos[0], d.mocap_quat[0] = pa, qa
    d.mocap_pos[1], d.mocap_quat[1] = pb, qb
    mujoco.mj_kinematics(m, d)
    fromto = np.zeros(6)
    return mujoco.mj_geomDistance(m, d, 0, 1, 10.0, fromto)


def ours(shape_a, shape_b):
    a, b = shape_a, shape_b
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    if a[0] == "sphere" and b[0] == "sphere":
        return float(geometry.sphere_sphere_distance(f32(a[1]), a[2], f32(b[1]), b[2]))
    if a[0] == "sphere":
        return float(geometry.sphere_capsule_distance(f32(a[1]), a[2], f32(b[1]), f32(b[2]), b[3]))
    if b[0] == "sphere":
        return ours(b, a)
    return float(geometry.capsule_capsule_distance(f32(a[1]), f32(a[2]), a[3], f32(b[1]), f32(b[2]), b[3]))


def random_shape(rng, kind):
    if kind == "sphere":
        return ("sphere", rng.uniform(-0.5, 0.5, 3), rng.uniform(0.02, 0.2))
    p0 = rng.uniform(-0.5, 0.5, 3)
    return ("capsule", p0, p0 + rng.uniform(-0.6, 0.6, 3), rng.uniform(0.02, 0.15))


PAIRS = [("sphere", "sphere"), ("sphere", "capsule"), ("capsule", "capsule")]


@pytest.mark.parametrize("kinds", PAIRS)
def test_random_pairs_match_mujoco(kinds):
    rng = np.random.default_rng(0)
    errors, signs, refs = [], [], []
    for _ in range(150):
        a, b = random_shape(rng, kinds[0]), random_shape(rng, kinds[1])
        ref = mujoco_distance(a, b)
        refs.append(ref)
        errors.append(abs(ours(a, b) - ref))
        signs.append((ours(a, b) < 0) == (ref < 0))
    assert max(errors) < 2e-5
    assert all(signs)
    assert min(refs) < 0 < max(refs), "draw both separated and overlapping pairs"


def _core(shape):
    """A shape's core segment: a sphere is a zero-length segment."""
    return (shape[1], shape[1]) if shape[0] == "sphere" else (shape[1], shape[2])


@pytest.mark.parametrize("kinds", PAIRS)
def test_touching_pairs_are_zero(kinds):
    """Shapes moved along their separation vector until they touch read ~0 in both."""
    rng = np.random.default_rng(1)
    for _ in range(30):
        a, b = random_shape(rng, kinds[0]), random_shape(rng, kinds[1])
        d0 = ours(a, b)
        pa, pb, _, _ = geometry.segment_segment_closest(
            *(jnp.asarray(x, jnp.float32) for x in (*_core(a), *_core(b))))
        n = np.asarray(pb - pa, float)
        n /= np.linalg.norm(n)
        # For convex cores, translating b by -d0 along the separation closes the gap.
        shift = -d0 * n
        b = (b[0], b[1] + shift, b[2]) if b[0] == "sphere" else (b[0], b[1] + shift, b[2] + shift, b[3])
        assert abs(ours(a, b)) < 5e-5
        assert abs(mujoco_distance(a, b)) < 5e-5


def brute_capsule_capsule(a0, a1, ra, b0, b1, rb, n=20001):
    """Brute force over the first segment: ``n`` points on it, each one's exact distance to the
    second segment (projection clamped to it); the minimum, less the radii. Its error is at
    most the spacing of the points, |a1 - a0| / (n - 1)."""
    p = a0[None] + np.linspace(0, 1, n)[:, None] * (a1 - a0)[None]
    d = b1 - b0
    t = np.clip((p - b0) @ d / max(float(d @ d), 1e-300), 0.0, 1.0)
    return np.min(np.linalg.norm(p - (b0[None] + t[:, None] * d[None]), axis=-1)) - ra - rb


def test_parallel_degenerate_and_penetrating_segments_match_brute_force():
    rng = np.random.default_rng(2)
    cases = []
    for _ in range(40):
        p0 = rng.uniform(-0.5, 0.5, 3)
        d = rng.uniform(-0.5, 0.5, 3)
        off = rng.uniform(-0.3, 0.3, 3)
        t = rng.uniform(-1.0, 1.0)
        cases.append((p0, p0 + d, p0 + off, p0 + off + t * d))  # parallel / anti-parallel
        cases.append((p0, p0, p0 + off, p0 + off + d))  # first is a point
        cases.append((p0, p0 + d, p0 + off, p0 + off))  # second is a point
        cases.append((p0, p0, p0 + off, p0 + off))  # both points
        cases.append((p0, p0 + d, p0 + 0.5 * d, p0 + 0.5 * d + off))  # crossing
    cases.append((np.zeros(3), np.ones(3), np.zeros(3), np.ones(3)))  # identical
    a0, a1, b0, b1 = (jnp.asarray(np.stack(c), jnp.float32) for c in zip(*cases))
    got = jax.jit(jax.vmap(lambda a0, a1, b0, b1: geometry.capsule_capsule_distance(a0, a1, 0.05, b0, b1, 0.03)))(
        a0, a1, b0, b1)
    for case, g in zip(cases, np.asarray(got)):
        ref = brute_capsule_capsule(*case[:2], 0.05, *case[2:], 0.03)
        assert abs(g - ref) < 1e-4, (*case, g, ref)


def test_gradients_finite_at_zero_and_degenerate_configurations():
    z = jnp.zeros(3)
    e = jnp.array([1.0, 0.0, 0.0])
    fns = {
        "sphere_sphere_coincident": lambda c: geometry.sphere_sphere_distance(c, 0.1, z, 0.1),
        "sphere_on_segment": lambda c: geometry.sphere_capsule_distance(c, 0.1, -e, e, 0.1),
        "capsules_identical": lambda c: geometry.capsule_capsule_distance(c, c + e, 0.1, z, e, 0.1),
        "capsules_crossing": lambda c: geometry.capsule_capsule_distance(
            c - jnp.array([0, 1.0, 0]), c + jnp.array([0, 1.0, 0]), 0.1, -e, e, 0.1),
        "point_capsules": lambda c: geometry.capsule_capsule_distance(c, c, 0.1, z, z, 0.1),
    }
    for name, fn in fns.items():
        g = jax.grad(fn)(z)
        assert bool(jnp.all(jnp.isfinite(g))), name
        assert bool(jnp.isfinite(fn(z))), name
    # Touching (zero signed distance) with separated cores.
    g = jax.grad(lambda c: geometry.sphere_sphere_distance(c, 0.5, e, 0.5))(z)
    np.testing.assert_allclose(np.asarray(g), [-1.0, 0.0, 0.0], atol=1e-6)


def _obstacles(rng, nc=5, ns=7, masked_c=(1,), masked_s=(0, 3)):
    p0 = rng.uniform(-0.5, 0.5, (nc, 3))
    cmask = np.ones(nc, bool)
    cmask[list(masked_c)] = False
    smask = np.ones(ns, bool)
    smask[list(masked_s)] = False
    return geometry.Obstacles(
        capsule_p0=jnp.asarray(p0, jnp.float32), capsule_p1=jnp.asarray(p0 + rng.uniform(-0.4, 0.4, (nc, 3)), jnp.float32),
        capsule_radius=jnp.asarray(rng.uniform(0.01, 0.05, nc), jnp.float32), capsule_mask=jnp.asarray(cmask),
        sphere_center=jnp.asarray(rng.uniform(-0.5, 0.5, (ns, 3)), jnp.float32),
        sphere_radius=jnp.asarray(rng.uniform(0.02, 0.06, ns), jnp.float32), sphere_mask=jnp.asarray(smask),
        ground_z=jnp.asarray(-0.4, jnp.float32))


def test_arm_clearance_matches_mujoco_pair_by_pair():
    rng = np.random.default_rng(3)
    obs = _obstacles(rng)
    L = 4
    l0 = rng.uniform(-0.5, 0.5, (L, 3))
    l1 = l0 + rng.uniform(-0.3, 0.3, (L, 3))
    lr = rng.uniform(0.02, 0.05, L)
    ground = np.array([False, True, True, True])
    clr = jax.jit(geometry.arm_clearance)(jnp.asarray(l0, jnp.float32), jnp.asarray(l1, jnp.float32),
                                          jnp.asarray(lr, jnp.float32), obs, jnp.asarray(ground))
    for i in range(L):
        link = ("capsule", l0[i], l1[i], lr[i])
        ref = []
        for j in range(5):
            if obs.capsule_mask[j]:
                ref.append(mujoco_distance(link, ("capsule", np.asarray(obs.capsule_p0[j], float),
                                                  np.asarray(obs.capsule_p1[j], float), float(obs.capsule_radius[j]))))
        for j in range(7):
            if obs.sphere_mask[j]:
                ref.append(mujoco_distance(link, ("sphere", np.asarray(obs.sphere_center[j], float),
                                                  float(obs.sphere_radius[j]))))
        if ground[i]:
            ref.append(min(l0[i, 2], l1[i, 2]) - lr[i] + 0.4)
        assert abs(float(clr.distance[i]) - min(ref)) < 2e-5
        assert abs(float(np.linalg.norm(clr.direction[i])) - 1.0) < 1e-5
    # The direction points from the obstacle towards the link: moving the link along
    # it increases the clearance.
    moved = jax.vmap(lambda p0, p1, d: jnp.stack([p0 + 1e-3 * d, p1 + 1e-3 * d]))(
        jnp.asarray(l0, jnp.float32), jnp.asarray(l1, jnp.float32), clr.direction)
    clr2 = geometry.arm_clearance(moved[:, 0], moved[:, 1], jnp.asarray(lr, jnp.float32), obs, jnp.asarray(ground))
    assert bool(jnp.all(clr2.distance >= clr.distance - 1e-6))


def test_masked_obstacles_never_count():
    rng = np.random.default_rng(4)
    obs = _obstacles(rng, masked_c=range(5), masked_s=range(7))
    l0 = jnp.asarray(obs.capsule_p0[:2])  # links right on top of (masked) obstacles
    clr = geometry.arm_clearance(l0, l0 + 0.1, jnp.full((2,), 0.03), obs, jnp.zeros((2,), bool))
    np.testing.assert_allclose(np.asarray(clr.distance), geometry.FAR)


def test_clearance_equals_min_of_all_pair_distances():
    """The winner's recomputed distance equals the minimum over all pairs."""
    rng = np.random.default_rng(5)
    clear = jax.jit(geometry.arm_clearance)
    dists = jax.jit(geometry.obstacle_distances)
    for trial in range(20):
        obs = _obstacles(rng, masked_c=rng.choice(5, trial % 5, replace=False),
                         masked_s=rng.choice(7, trial % 7, replace=False))
        l0 = jnp.asarray(rng.uniform(-0.5, 0.5, (6, 3)), jnp.float32)
        l1 = l0 + jnp.asarray(rng.uniform(-0.3, 0.3, (6, 3)), jnp.float32)
        lr = jnp.full((6,), 0.03)
        ground = jnp.asarray(rng.uniform(size=6) < 0.5)
        got = clear(l0, l1, lr, obs, ground).distance
        ref = dists(l0, l1, lr, obs, ground).min(axis=1)
        np.testing.assert_allclose(np.asarray(got), np.asarray(ref), atol=2e-6)


def test_all_pairs_in_one_broadcast_call_match_brute_force_with_degenerate_segments():
    """``obstacle_distances`` takes every link-obstacle pair in one broadcast call (each
    segment's inverse length taken once): point links, point capsules and parallel pairs
    among them match the brute force pair by pair."""
    rng = np.random.default_rng(6)
    obs = _obstacles(rng, masked_c=(), masked_s=())
    c0, c1 = np.asarray(obs.capsule_p0, float), np.asarray(obs.capsule_p1, float).copy()
    c1[2] = c0[2]  # a zero-length obstacle capsule
    obs = obs.replace(capsule_p1=jnp.asarray(c1, jnp.float32))
    l0 = rng.uniform(-0.5, 0.5, (5, 3))
    l1 = l0 + rng.uniform(-0.3, 0.3, (5, 3))
    l1[1] = l0[1]  # a point link
    l0[3], l1[3] = c0[0] + 0.2, c0[0] + 0.2 + 0.5 * (c1[0] - c0[0])  # parallel to capsule 0
    lr = rng.uniform(0.02, 0.05, 5)
    got = np.asarray(jax.jit(geometry.obstacle_distances)(
        jnp.asarray(l0, jnp.float32), jnp.asarray(l1, jnp.float32), jnp.asarray(lr, jnp.float32), obs,
        jnp.zeros((5,), bool)))
    radii_c, centres, radii_s = (np.asarray(x, float) for x in (obs.capsule_radius, obs.sphere_center,
                                                                  obs.sphere_radius))
    for i in range(5):
        for j in range(len(c0)):
            ref = brute_capsule_capsule(l0[i], l1[i], lr[i], c0[j], c1[j], radii_c[j])
            assert abs(got[i, j] - ref) < 1e-4, (i, j, got[i, j], ref)
        for j in range(len(centres)):
            ref = brute_capsule_capsule(l0[i], l1[i], lr[i], centres[j], centres[j], radii_s[j])
            assert abs(got[i, len(c0) + j] - ref) < 1e-4, (i, j, got[i, len(c0) + j], ref)
    assert np.all(got[:, -1] == geometry.FAR)  # no link is checked against the ground
