"""Signed distances between spheres and capsules, in pure ``jax.numpy``.

Every pair function handles one pair and is ``vmap``-ed outside. A capsule is the
segment ``p0 -> p1`` swept by a sphere of radius ``r``; a sphere is a capsule whose
segment has zero length. The signed distance is the distance between the surfaces,
negative when they overlap (then it is minus the penetration depth along the line
between the closest points of the core segments).

Gradients are finite everywhere: norms go through ``safe_norm`` (derivative 0 at
the origin instead of NaN) and divisions by segment lengths are guarded, so
touching, coincident, parallel and zero-length segments are all well defined.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

# Distance reported for padded (masked-out) obstacles: far beyond any workspace.
FAR = 1.0e3
_EPS = 1.0e-12


def safe_norm(x: jax.Array, axis: int = -1) -> jax.Array:
    """Euclidean norm whose gradient is 0 (not NaN) at the origin."""
    sq = jnp.sum(x * x, axis=axis)
    positive = sq > _EPS
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def safe_unit(x: jax.Array, fallback: jax.Array) -> jax.Array:
    """``x / |x|``, or ``fallback`` where ``x`` is (numerically) zero."""
    n = safe_norm(x)
    ok = n > 1.0e-9
    return jnp.where(ok[..., None], x / jnp.where(ok, n, 1.0)[..., None], fallback)


_UP = jnp.array([0.0, 0.0, 1.0])


def closest_point_on_segment(p: jax.Array, a: jax.Array, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Closest point to ``p`` on segment ``a -> b`` and its parameter t in [0, 1]."""
    ab = b - a
    denom = jnp.dot(ab, ab)
    t = jnp.where(denom > _EPS, jnp.dot(p - a, ab) / jnp.where(denom > _EPS, denom, 1.0), 0.0)
    t = jnp.clip(t, 0.0, 1.0)
    return a + t * ab, t


def segment_segment_closest(
    p0: jax.Array, p1: jax.Array, q0: jax.Array, q1: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Closest points between segments ``p0 -> p1`` and ``q0 -> q1``.

    Branch-free form of Ericson, *Real-Time Collision Detection* (2005), 5.1.9:
    minimise |P(s) - Q(t)| over s, t in [0, 1], clamping s, recomputing t, and
    re-clamping s when t leaves [0, 1]. Parallel segments (denominator ~ 0) take
    s = 0, which gives one of the closest pairs; zero-length segments reduce to
    point-segment or point-point.

    Returns:
      (point on the first segment, point on the second, s, t).
    """
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = jnp.dot(d1, d1)
    e = jnp.dot(d2, d2)
    f = jnp.dot(d2, r)
    c = jnp.dot(d1, r)
    b = jnp.dot(d1, d2)
    a_ok = a > _EPS
    e_ok = e > _EPS
    a_safe = jnp.where(a_ok, a, 1.0)
    e_safe = jnp.where(e_ok, e, 1.0)
    denom = a * e - b * b
    denom_ok = denom > 1.0e-9 * a * e + _EPS
    s_general = jnp.where(denom_ok, (b * f - c * e) / jnp.where(denom_ok, denom, 1.0), 0.0)
    s_general = jnp.clip(s_general, 0.0, 1.0)
    t_general = (b * s_general + f) / e_safe
    # t out of range: clamp it and recompute s for the clamped t.
    s_t0 = jnp.clip(-c / a_safe, 0.0, 1.0)
    s_t1 = jnp.clip((b - c) / a_safe, 0.0, 1.0)
    s_both = jnp.where(t_general < 0.0, s_t0, jnp.where(t_general > 1.0, s_t1, s_general))
    t_both = jnp.clip(t_general, 0.0, 1.0)
    # Degenerate cases: the first or the second segment is a point.
    s_first_point = 0.0
    t_first_point = jnp.clip(f / e_safe, 0.0, 1.0)
    s_second_point = jnp.clip(-c / a_safe, 0.0, 1.0)
    s = jnp.where(a_ok, jnp.where(e_ok, s_both, s_second_point), s_first_point)
    t = jnp.where(a_ok, jnp.where(e_ok, t_both, 0.0), jnp.where(e_ok, t_first_point, 0.0))
    return p0 + s * d1, q0 + t * d2, s, t


def sphere_sphere_distance(c1: jax.Array, r1: jax.Array, c2: jax.Array, r2: jax.Array) -> jax.Array:
    """Signed distance between two spheres."""
    return safe_norm(c1 - c2) - r1 - r2


def sphere_capsule_distance(
    c: jax.Array, rc: jax.Array, p0: jax.Array, p1: jax.Array, r: jax.Array
) -> jax.Array:
    """Signed distance between a sphere (centre ``c``, radius ``rc``) and a capsule."""
    closest, _ = closest_point_on_segment(c, p0, p1)
    return safe_norm(c - closest) - rc - r


def capsule_capsule_distance(
    a0: jax.Array, a1: jax.Array, ra: jax.Array, b0: jax.Array, b1: jax.Array, rb: jax.Array
) -> jax.Array:
    """Signed distance between two capsules."""
    pa, pb, _, _ = segment_segment_closest(a0, a1, b0, b1)
    return safe_norm(pa - pb) - ra - rb


@struct.dataclass
class Obstacles:
    """Padded obstacle arrays of one scene (all shapes static).

    Attributes:
      capsule_p0, capsule_p1: (C, 3) capsule segment endpoints.
      capsule_radius: (C,) capsule radii.
      capsule_mask: (C,) True for real capsules, False for padding.
      sphere_center: (S, 3) sphere centres.
      sphere_radius: (S,) sphere radii.
      sphere_mask: (S,) True for real spheres.
      ground_z: height of the ground plane (a half-space below it is solid).
    """

    capsule_p0: jax.Array
    capsule_p1: jax.Array
    capsule_radius: jax.Array
    capsule_mask: jax.Array
    sphere_center: jax.Array
    sphere_radius: jax.Array
    sphere_mask: jax.Array
    ground_z: jax.Array


@struct.dataclass
class Clearance:
    """Nearest obstacle of each link.

    Attributes:
      distance: (L,) minimum signed distance of each link to any obstacle.
      direction: (L, 3) unit vector from the obstacle's closest point to the link's
        closest point: the direction a repulsive force pushes the link.
      link_point: (L, 3) closest point on each link's core segment.
      link_t: (L,) parameter of that point along the link, 0 at p0, 1 at p1.
    """

    distance: jax.Array
    direction: jax.Array
    link_point: jax.Array
    link_t: jax.Array


def _capsule_pair(a0, a1, ra, b0, b1, rb):
    pa, pb, s, _ = segment_segment_closest(a0, a1, b0, b1)
    delta = pa - pb
    return safe_norm(delta) - ra - rb, safe_unit(delta, _UP), pa, s


def _capsule_sphere_pair(a0, a1, ra, c, rc):
    pa, s = closest_point_on_segment(c, a0, a1)
    delta = pa - c
    return safe_norm(delta) - ra - rc, safe_unit(delta, _UP), pa, s


def _pairwise(links_p0, links_p1, links_r, obstacles: Obstacles):
    """(L, C + S + 1) distances, directions, link points and parameters."""
    cap = jax.vmap(jax.vmap(_capsule_pair, in_axes=(None, None, None, 0, 0, 0)),
                   in_axes=(0, 0, 0, None, None, None))
    sph = jax.vmap(jax.vmap(_capsule_sphere_pair, in_axes=(None, None, None, 0, 0)),
                   in_axes=(0, 0, 0, None, None))
    dc, nc, pc, sc = cap(links_p0, links_p1, links_r,
                         obstacles.capsule_p0, obstacles.capsule_p1, obstacles.capsule_radius)
    ds, ns, ps, ss = sph(links_p0, links_p1, links_r, obstacles.sphere_center, obstacles.sphere_radius)
    dc = jnp.where(obstacles.capsule_mask[None, :], dc, FAR)
    ds = jnp.where(obstacles.sphere_mask[None, :], ds, FAR)
    # Ground half-space: the lower endpoint of each link is its closest point.
    low_is_p0 = links_p0[:, 2] <= links_p1[:, 2]
    pg = jnp.where(low_is_p0[:, None], links_p0, links_p1)
    dg = pg[:, 2] - links_r - obstacles.ground_z
    sg = jnp.where(low_is_p0, 0.0, 1.0)
    ng = jnp.broadcast_to(_UP, pg.shape)
    distance = jnp.concatenate([dc, ds, dg[:, None]], axis=1)
    direction = jnp.concatenate([nc, ns, ng[:, None, :]], axis=1)
    point = jnp.concatenate([pc, ps, pg[:, None, :]], axis=1)
    t = jnp.concatenate([sc, ss, sg[:, None]], axis=1)
    return distance, direction, point, t


def obstacle_distances(links_p0: jax.Array, links_p1: jax.Array, links_r: jax.Array,
                       obstacles: Obstacles, ground_links: jax.Array) -> jax.Array:
    """Signed distance of every link to every obstacle.

    Args:
      links_p0, links_p1, links_r: the arm's L link capsules.
      obstacles: the scene's padded obstacles.
      ground_links: (L,) bool, which links are checked against the ground.

    Returns:
      (L, C + S + 1): capsules first, then spheres, then the ground; FAR for padding
      and for links not checked against the ground.
    """
    distance, _, _, _ = _pairwise(links_p0, links_p1, links_r, obstacles)
    return distance.at[:, -1].set(jnp.where(ground_links, distance[:, -1], FAR))


def arm_clearance(links_p0: jax.Array, links_p1: jax.Array, links_r: jax.Array,
                  obstacles: Obstacles, ground_links: jax.Array) -> Clearance:
    """Minimum signed distance of each arm link to all obstacles of a scene.

    Args:
      links_p0, links_p1: (L, 3) link capsule endpoints.
      links_r: (L,) link radii.
      obstacles: the scene's padded obstacles.
      ground_links: (L,) bool, which links are checked against the ground.

    Returns:
      The per-link ``Clearance``; padded obstacles never count.
    """
    distance, direction, point, t = _pairwise(links_p0, links_p1, links_r, obstacles)
    distance = distance.at[:, -1].set(jnp.where(ground_links, distance[:, -1], FAR))
    nearest = jnp.argmin(distance, axis=1)
    take = lambda x: jnp.take_along_axis(x, nearest[:, None], axis=1)[:, 0]
    take3 = lambda x: jnp.take_along_axis(x, nearest[:, None, None], axis=1)[:, 0]
    return Clearance(distance=take(distance), direction=take3(direction),
                     link_point=take3(point), link_t=take(t))
