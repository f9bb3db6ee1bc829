"""Signed distances between spheres and capsules, in pure ``jax.numpy``.

Every pair function takes points on the last axis and broadcasts the others, so one
call covers one pair or all pairs of two sets (``a[:, None]`` against ``b[None]``);
what belongs to one segment alone (its squared length and the inverse of it) is then
computed once per segment, not once per pair. A capsule is the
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
import numpy as np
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


_UP = np.array([0.0, 0.0, 1.0], np.float32)  # numpy: importing the package starts no XLA backend


def _dot(x: jax.Array, y: jax.Array) -> jax.Array:
    """Dot product over the last axis, broadcasting the others."""
    return jnp.sum(x * y, axis=-1)


def _guarded_inverse(x: jax.Array) -> jax.Array:
    """``1 / x`` of a squared length, taken as 1 where ``x`` is (numerically) zero: the
    segment is then a point, every product with its direction is 0, and the formulas that
    use the inverse reduce to the point's case without a branch of their own."""
    return 1.0 / jnp.where(x > _EPS, x, 1.0)


def closest_point_on_segment(p: jax.Array, a: jax.Array, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Closest point to ``p`` on segment ``a -> b`` and its parameter t in [0, 1].

    Points are on the last axis, the others broadcast: the segment's inverse squared
    length is taken once per segment, not once per point."""
    ab = b - a
    t = jnp.clip(_dot(p - a, ab) * _guarded_inverse(_dot(ab, ab)), 0.0, 1.0)
    return a + t[..., None] * ab, t


def segment_segment_closest(
    p0: jax.Array, p1: jax.Array, q0: jax.Array, q1: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Closest points between segments ``p0 -> p1`` and ``q0 -> q1``.

    Branch-free form of Ericson, *Real-Time Collision Detection* (2005), 5.1.9:
    minimise |P(s) - Q(t)| over s, t in [0, 1], clamping s, recomputing t, and
    re-clamping s when t leaves [0, 1]. Parallel segments (denominator ~ 0) take s
    of the point closest to q0, which lies on one of the closest pairs; zero-length
    segments reduce to point-segment or point-point.

    Points are on the last axis and the others broadcast, so all pairs of L links and
    C capsules are ``(p0[:, None], p1[:, None], q0[None], q1[None])``. Each segment's
    squared length and its inverse are then taken once per segment; a pair costs one
    division (by the pair's own determinant).

    Returns:
      (point on the first segment, point on the second, s, t).
    """
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = _dot(d1, d1)
    e = _dot(d2, d2)
    f = _dot(d2, r)
    c = _dot(d1, r)
    b = _dot(d1, d2)
    inv_a = _guarded_inverse(a)
    inv_e = _guarded_inverse(e)
    # s for t = 0 (the closest point to q0) and for t = 1 (the closest to q1).
    s_t0 = jnp.clip(-c * inv_a, 0.0, 1.0)
    s_t1 = jnp.clip((b - c) * inv_a, 0.0, 1.0)
    denom = a * e - b * b
    denom_ok = denom > 1.0e-9 * a * e + _EPS
    # Parallel (or degenerate) pairs take s for t = 0, which lies on one of the closest pairs.
    s_general = jnp.where(denom_ok, jnp.clip((b * f - c * e) / jnp.where(denom_ok, denom, 1.0), 0.0, 1.0), s_t0)
    t_general = (b * s_general + f) * inv_e
    # t out of range: clamp it and recompute s for the clamped t.
    s = jnp.where(t_general < 0.0, s_t0, jnp.where(t_general > 1.0, s_t1, s_general))
    t = jnp.clip(t_general, 0.0, 1.0)
    return p0 + s[..., None] * d1, q0 + t[..., None] * d2, s, t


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


def obstacle_distances(links_p0: jax.Array, links_p1: jax.Array, links_r: jax.Array,
                       obstacles: Obstacles, ground_links: jax.Array) -> jax.Array:
    """Signed distance of every link to every obstacle.

    Only distances, so XLA can fuse them into the reductions that consume them.

    Args:
      links_p0, links_p1, links_r: the arm's L link capsules.
      obstacles: the scene's padded obstacles.
      ground_links: (L,) bool, which links are checked against the ground.

    Returns:
      (L, C + S + 1): capsules first, then spheres, then the ground; FAR for padding
      and for links not checked against the ground.
    """
    p0, p1, r = links_p0[:, None], links_p1[:, None], links_r[:, None]
    dc = capsule_capsule_distance(p0, p1, r, obstacles.capsule_p0[None], obstacles.capsule_p1[None],
                                  obstacles.capsule_radius[None])
    ds = sphere_capsule_distance(obstacles.sphere_center[None], obstacles.sphere_radius[None], p0, p1, r)
    dc = jnp.where(obstacles.capsule_mask[None, :], dc, FAR)
    ds = jnp.where(obstacles.sphere_mask[None, :], ds, FAR)
    # Ground half-space: the lower endpoint of each link is its closest point.
    dg = jnp.minimum(links_p0[:, 2], links_p1[:, 2]) - links_r - obstacles.ground_z
    dg = jnp.where(ground_links, dg, FAR)
    return jnp.concatenate([dc, ds, dg[:, None]], axis=1)


def arm_clearance(links_p0: jax.Array, links_p1: jax.Array, links_r: jax.Array,
                  obstacles: Obstacles, ground_links: jax.Array) -> Clearance:
    """Minimum signed distance of each arm link to all obstacles of a scene.

    All link-obstacle distances are computed first; closest points and the
    direction are then computed once per link, for its nearest obstacle only (a
    sphere is handled as a zero-length capsule there), which keeps the per-pair work
    to a distance.

    Args:
      links_p0, links_p1: (L, 3) link capsule endpoints.
      links_r: (L,) link radii.
      obstacles: the scene's padded obstacles.
      ground_links: (L,) bool, which links are checked against the ground.

    Returns:
      The per-link ``Clearance``; padded obstacles never count.
    """
    distance = obstacle_distances(links_p0, links_p1, links_r, obstacles, ground_links)
    # argmin is the only consumer of the (L, K) distances, so they can fuse into one
    # reduction; the winner's distance is recomputed below from its closest points.
    nearest = jnp.argmin(distance, axis=1)
    num_capsules = obstacles.capsule_p0.shape[0]
    num_spheres = obstacles.sphere_center.shape[0]
    on_ground = nearest == num_capsules + num_spheres
    is_sphere = nearest >= num_capsules
    cap_i = jnp.minimum(nearest, num_capsules - 1)
    sph_i = jnp.clip(nearest - num_capsules, 0, num_spheres - 1)
    ob_p0 = jnp.where(is_sphere[:, None], obstacles.sphere_center[sph_i], obstacles.capsule_p0[cap_i])
    ob_p1 = jnp.where(is_sphere[:, None], obstacles.sphere_center[sph_i], obstacles.capsule_p1[cap_i])
    ob_r = jnp.where(is_sphere, obstacles.sphere_radius[sph_i], obstacles.capsule_radius[cap_i])
    ob_real = jnp.where(is_sphere, obstacles.sphere_mask[sph_i], obstacles.capsule_mask[cap_i])
    point, ob_point, t, _ = segment_segment_closest(links_p0, links_p1, ob_p0, ob_p1)
    delta = point - ob_point
    pair_distance = jnp.where(ob_real, safe_norm(delta) - links_r - ob_r, FAR)
    low_is_p0 = links_p0[:, 2] <= links_p1[:, 2]
    ground_point = jnp.where(low_is_p0[:, None], links_p0, links_p1)
    ground_distance = jnp.where(ground_links, ground_point[:, 2] - links_r - obstacles.ground_z, FAR)
    return Clearance(
        distance=jnp.where(on_ground, ground_distance, pair_distance),
        direction=jnp.where(on_ground[:, None], _UP, safe_unit(delta, _UP)),
        link_point=jnp.where(on_ground[:, None], ground_point, point),
        link_t=jnp.where(on_ground, jnp.where(low_is_p0, 0.0, 1.0), t))


# ----- rays -------------------------------------------------------------------


def fibonacci_sphere(num: int) -> np.ndarray:
    """``num`` near-uniform unit vectors (the Fibonacci lattice), shape (num, 3), numpy."""
    i = np.arange(num) + 0.5
    z = 1.0 - 2.0 * i / num
    rho = np.sqrt(np.clip(1.0 - z ** 2, 0.0, 1.0))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=-1).astype(np.float32)


def ray_sphere_hit(origin: jax.Array, direction: jax.Array, center: jax.Array, radius: jax.Array) -> jax.Array:
    """Distance along a unit ray to a sphere's surface: 0 from inside, FAR on a miss."""
    w = origin - center
    b = jnp.dot(w, direction)
    c = jnp.dot(w, w) - radius ** 2
    disc = b * b - c
    t = -b - jnp.sqrt(jnp.maximum(disc, 0.0))
    hit = (disc >= 0.0) & (t >= 0.0)
    return jnp.where(c <= 0.0, 0.0, jnp.where(hit, t, FAR))


def ray_capsule_hit(origin: jax.Array, direction: jax.Array, p0: jax.Array, p1: jax.Array,
                    radius: jax.Array) -> jax.Array:
    """Distance along a unit ray to a capsule's surface: 0 from inside, FAR on a miss.

    The nearer of the two end spheres and the cylinder between them (its hit counts
    only where it lies between the ends)."""
    axis = p1 - p0
    length = safe_norm(axis)
    unit = axis / jnp.maximum(length, 1e-9)
    w = origin - p0
    d_perp = direction - jnp.dot(direction, unit) * unit
    w_perp = w - jnp.dot(w, unit) * unit
    a = jnp.dot(d_perp, d_perp)
    b = jnp.dot(w_perp, d_perp)
    c = jnp.dot(w_perp, w_perp) - radius ** 2
    disc = b * b - a * c
    t = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / jnp.maximum(a, 1e-12)
    s = jnp.dot(w + t * direction, unit)
    body = (a > 1e-12) & (disc >= 0.0) & (t >= 0.0) & (s >= 0.0) & (s <= length)
    t_body = jnp.where(body, t, FAR)
    # An origin inside an end sphere already gives 0 there; inside the cylinder, c <= 0.
    ends = jnp.minimum(ray_sphere_hit(origin, direction, p0, radius), ray_sphere_hit(origin, direction, p1, radius))
    along = jnp.dot(w, unit)
    inside = (c <= 0.0) & (along >= 0.0) & (along <= length)
    return jnp.where(inside, 0.0, jnp.minimum(t_body, ends))


def ray_distances(origins: jax.Array, directions: jax.Array, obstacles: Obstacles, max_range: float) -> jax.Array:
    """Distance to the first obstacle surface along rays, capped at ``max_range``.

    Args:
      origins: (P, 3) ray origins.
      directions: (R, 3) unit directions, cast from every origin.
      obstacles: the scene's padded obstacles (padding never hits), the ground included.
      max_range: the cap (m), also the value of a ray that hits nothing.

    Returns:
      (P, R) distances in [0, max_range].
    """
    def one(origin, direction):
        cap = jax.vmap(ray_capsule_hit, in_axes=(None, None, 0, 0, 0))(
            origin, direction, obstacles.capsule_p0, obstacles.capsule_p1, obstacles.capsule_radius)
        sph = jax.vmap(ray_sphere_hit, in_axes=(None, None, 0, 0))(
            origin, direction, obstacles.sphere_center, obstacles.sphere_radius)
        t = jnp.minimum(jnp.min(jnp.where(obstacles.capsule_mask, cap, FAR)),
                        jnp.min(jnp.where(obstacles.sphere_mask, sph, FAR)))
        below = origin[2] - obstacles.ground_z
        ground = jnp.where(below <= 0.0, 0.0,
                           jnp.where(direction[2] < 0.0, below / jnp.maximum(-direction[2], 1e-9), FAR))
        return jnp.minimum(jnp.minimum(t, ground), max_range)

    return jax.vmap(lambda o: jax.vmap(lambda d: one(o, d))(directions))(origins)
