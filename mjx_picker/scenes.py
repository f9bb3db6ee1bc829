"""Procedural scenes as fixed-size, padded array pytrees, sampled from a key in jit.

Two families:

* **Citrus trees** (paper A, environments A, B, C of rising clutter) [reconstruction]:
  a vertical trunk capsule, primary branches leaving it at random heights, azimuths
  and elevations, secondary twigs forking from the branches, and fruits as spheres
  hanging under branches and twigs. The picking point ``Pg`` is drawn in the fruit
  sphere of the paper's Fig. 3: ``Pg = O + r (sin rho cos phi, sin rho sin phi,
  cos rho)`` with ``r <= rO``, uniform in volume over the configured ranges.
* **Power grid** (paper B, UR10 live working) [reconstruction]: a pole, a cross-arm,
  insulators standing on it (capsules with shed spheres), conductor lines running
  over the arm, droppers hanging from the lines and clamps on them; the target
  point is drawn in a target sphere below the lines.

The hard tiers add a pocket to either family (``PocketConfig``, off unless
``num_elements > 0``): leaf clusters (trees) or insulating cover elements (power grid)
on a shell around the target with one hole, whose axis the goal's last link lies on,
drawn at an angle from the start's end effector so that the direct way in is closed.

Every scene comes with a witness that it is solvable: ``goal_q``, a joint
configuration found by damped-least-squares IK from several seeds whose end
effector is at ``target`` and which is collision-free, and ``start_q``, a
collision-free start drawn around the arm's home pose. The IK solution with the
largest clearance is taken; obstacles that still touch the start or goal arm (within
``clearance_margin``) are pruned (masked out, as a grower would prune a branch) and
counted in ``num_pruned``. ``valid`` is False only if no IK seed converged for any
candidate target, or the start or goal arm comes within ``clearance_margin`` of the
ground; the generator's defaults make that vanishingly rare and the tests
check it. A collision-free *path* between start and goal is not certified.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

from mjx_picker import geometry
from mjx_picker._validate import (
    ConfigError,
    IntInterval,
    Interval,
    check_int_interval,
    check_int_range,
    check_interval,
    check_range,
    check_vector,
    coerce_fields,
)
from mjx_picker.robots import Robot

# Obstacle kinds, for drawing and statistics.
KIND_TRUNK, KIND_BRANCH, KIND_TWIG, KIND_FRUIT = 0, 1, 2, 3
KIND_POLE, KIND_CROSSARM, KIND_INSULATOR, KIND_LINE, KIND_DROPPER, KIND_CLAMP = 4, 5, 6, 7, 8, 9
KIND_LEAF, KIND_COVER = 10, 11
KIND_NAMES = ("trunk", "branch", "twig", "fruit", "pole", "crossarm", "insulator", "line",
              "dropper", "clamp", "leaf", "cover")


def _check_position(field: str, value, length: int, bound: float = 10.0) -> None:
    """A position of ``length`` coordinates, each finite and within +-``bound`` metres."""
    check_vector(field, value, length)
    for i, v in enumerate(value):
        check_range(f"{field}[{i}]", v, -bound, bound)


@dataclasses.dataclass(frozen=True)
class TargetSpaceConfig:
    """The sphere the target is drawn in (paper A, Fig. 3).

    Attributes:
      center: O, the centre of the sphere, in the arm's base frame (m).
      center_jitter: half-width of a uniform box that O is moved by per scene (m).
      radius: rO, the radius of the sphere (m).
      r_min: smallest r (m); r is drawn uniformly in volume over [r_min, rO].
      phi_range_deg: azimuth range (deg).
      rho_range_deg: polar angle range from +z (deg); cos(rho) is uniform over it.
    """

    center: tuple[float, float, float] = (0.6, 0.0, 0.75)
    center_jitter: float = 0.05
    radius: float = 0.15
    r_min: float = 0.0
    phi_range_deg: Interval = (-180.0, 180.0)
    rho_range_deg: Interval = (0.0, 180.0)

    def __post_init__(self):
        coerce_fields(self, "target_space.")
        _check_position("target_space.center", self.center, 3)
        check_range("target_space.center_jitter", self.center_jitter, 0.0, 1.0)
        check_range("target_space.radius", self.radius, 0.0, 1.0, low_inclusive=False)
        check_range("target_space.r_min", self.r_min, 0.0, self.radius)
        check_interval("target_space.phi_range_deg", self.phi_range_deg, -360.0, 360.0)
        check_interval("target_space.rho_range_deg", self.rho_range_deg, 0.0, 180.0)


@dataclasses.dataclass(frozen=True)
class SolvabilityConfig:
    """How the generator certifies a start and a reachable goal.

    Attributes:
      num_targets: candidate targets per scene; the first one IK reaches is used.
      ik_seeds: IK restarts per candidate target.
      ik_iterations: damped-least-squares iterations per seed.
      ik_damping: damping lambda of the least-squares step (m).
      ik_tolerance: end-effector error under which IK has converged (m).
      clearance_margin: obstacles closer than this to the start or goal arm are pruned (m).
      start_noise_deg: half-width of the uniform noise added to the home pose (deg).
    """

    num_targets: int = 2
    ik_seeds: int = 12
    ik_iterations: int = 30
    ik_damping: float = 0.05
    ik_tolerance: float = 0.005
    clearance_margin: float = 0.02
    start_noise_deg: float = 5.0

    def __post_init__(self):
        coerce_fields(self, "solvability.")
        check_int_range("solvability.num_targets", self.num_targets, 1, 64)
        check_int_range("solvability.ik_seeds", self.ik_seeds, 1, 256)
        check_int_range("solvability.ik_iterations", self.ik_iterations, 1, 1000)
        check_range("solvability.ik_damping", self.ik_damping, 0.0, 1.0, low_inclusive=False)
        check_range("solvability.ik_tolerance", self.ik_tolerance, 0.0, 0.1, low_inclusive=False)
        check_range("solvability.clearance_margin", self.clearance_margin, 0.0, 0.5)
        check_range("solvability.start_noise_deg", self.start_noise_deg, 0.0, 90.0)


@dataclasses.dataclass(frozen=True)
class PocketConfig:
    """A pocket around the target with one opening [hard tier].

    The pocket's elements are spheres on a shell around the target (leaf clusters on
    a tree, insulating cover elements on the power grid), at the points of a
    Fibonacci lattice turned at random per scene; the elements inside a cone around
    the opening's axis ``u`` are left out, so that a hole of clear diameter
    ``opening_width`` remains (from the axis to the nearest element surface, twice).
    The goal configuration comes in through the hole: the IK places the end
    effector at the target *and* the base of the last link at ``target + L u`` (L
    the last link's length), and ``u`` makes an angle in ``approach_angle_deg`` with
    the direction from the target to the start's end effector, so that the direct way
    in is closed and the arm has to go round.

    ``num_elements = 0`` (the default) turns the pocket off and leaves the scene as it is.

    Attributes:
      num_elements: points of the lattice, before the opening is cut out (0: no pocket).
      shell_radius: (min, max) distance of the elements' centres from the target (m).
      element_radius: (min, max) element radius (m).
      opening_width: (min, max) clear diameter of the hole (m).
      approach_angle_deg: (min, max) angle between the hole's axis and the direction
        from the target to the start's end effector (deg).
    """

    num_elements: int = 0
    shell_radius: Interval = (0.15, 0.17)
    element_radius: Interval = (0.035, 0.045)
    opening_width: Interval = (0.11, 0.13)
    approach_angle_deg: Interval = (55.0, 90.0)

    def __post_init__(self):
        coerce_fields(self, "scene.pocket.")
        check_int_range("scene.pocket.num_elements", self.num_elements, 0, 1024)
        check_interval("scene.pocket.shell_radius", self.shell_radius, 0.0, 1.0)
        check_interval("scene.pocket.element_radius", self.element_radius, 0.0, 0.5)
        check_range("scene.pocket.element_radius[0]", self.element_radius[0], 0.0, 0.5, low_inclusive=False)
        check_interval("scene.pocket.opening_width", self.opening_width, 0.0, 1.0)
        check_interval("scene.pocket.approach_angle_deg", self.approach_angle_deg, 0.0, 180.0)
        rim = self.opening_width[1] / 2 + self.element_radius[1]
        if rim >= self.shell_radius[0]:
            raise ConfigError(
                f"scene.pocket.shell_radius[0] must exceed opening_width[1] / 2 + element_radius[1] = {rim:g} m "
                f"(the hole must fit in the shell), got {self.shell_radius[0]:g}")
        widest = math.degrees(math.asin(rim / self.shell_radius[0]))
        if self.enabled and self.approach_angle_deg[0] <= widest:
            raise ConfigError(
                f"scene.pocket.approach_angle_deg[0] must exceed the hole's widest half-angle, asin((opening_width[1]"
                f" / 2 + element_radius[1]) / shell_radius[0]) = {widest:.1f} deg, so that the way in from the start "
                f"is closed; got {self.approach_angle_deg[0]:g}")

    @property
    def enabled(self) -> bool:
        return self.num_elements > 0


@dataclasses.dataclass(frozen=True)
class CitrusTreeConfig:
    """Generator of a citrus tree [reconstruction]; lengths in metres, angles in degrees.

    A (min, max) field may be given as one value v, meaning exactly v: ``(v, v)``.

    Attributes:
      trunk_xy: trunk position in the arm's base frame.
      trunk_xy_jitter: half-width of the uniform jitter of the trunk position.
      trunk_height: (min, max) trunk height.
      trunk_radius: (min, max) trunk radius.
      num_branches: (min, max) number of primary branches.
      branch_height: (min, max) height at which branches leave the trunk.
      branch_length: (min, max) primary branch length.
      branch_radius: (min, max) primary branch radius.
      branch_elevation_deg: (min, max) branch elevation above horizontal.
      num_twigs: (min, max) number of secondary twigs forking off branches.
      twig_length: (min, max) twig length.
      twig_radius: (min, max) twig radius.
      num_fruits: (min, max) number of obstacle fruits (the target excluded).
      fruit_radius: (min, max) fruit radius.
      target_fruit_radius: radius of the drawn target fruit (not an obstacle).
      target_space: the fruit sphere of Fig. 3 the picking point is drawn in.
      max_capsules: padding: capsule slots (trunk + branches + twigs must fit).
      max_spheres: padding: sphere slots (fruits must fit).
      ground_z: height of the ground plane.
      solvability: start and goal certification.
      pocket: the pocket of leaf clusters around the target (off by default); its
        clusters take the sphere slots after the fruits'.
    """

    trunk_xy: tuple[float, float] = (0.95, 0.0)
    trunk_xy_jitter: float = 0.05
    trunk_height: Interval = (1.2, 1.5)
    trunk_radius: Interval = (0.04, 0.06)
    num_branches: IntInterval = (4, 6)
    branch_height: Interval = (0.35, 1.3)
    branch_length: Interval = (0.3, 0.6)
    branch_radius: Interval = (0.015, 0.03)
    branch_elevation_deg: Interval = (-10.0, 50.0)
    num_twigs: IntInterval = (2, 4)
    twig_length: Interval = (0.15, 0.35)
    twig_radius: Interval = (0.008, 0.015)
    num_fruits: IntInterval = (6, 10)
    fruit_radius: Interval = (0.03, 0.045)
    target_fruit_radius: float = 0.04
    target_space: TargetSpaceConfig = TargetSpaceConfig()
    max_capsules: int = 32
    max_spheres: int = 32
    ground_z: float = 0.0
    solvability: SolvabilityConfig = SolvabilityConfig()
    pocket: PocketConfig = PocketConfig()

    pocket_kind = KIND_LEAF  # the kind of the pocket's elements (a class constant, not a field)

    @property
    def pocket_first_slot(self) -> int:
        """The pocket's first sphere slot: after the fruits'."""
        return self.num_fruits[1]

    def __post_init__(self):
        coerce_fields(self, "scene.")
        _check_position("scene.trunk_xy", self.trunk_xy, 2)
        check_range("scene.trunk_xy_jitter", self.trunk_xy_jitter, 0.0, 1.0)
        check_interval("scene.trunk_height", self.trunk_height, 0.0, 5.0)
        for name in ("trunk_radius", "branch_radius", "twig_radius", "fruit_radius"):
            check_interval(f"scene.{name}", getattr(self, name), 0.0, 0.5)
            check_range(f"scene.{name}[0]", getattr(self, name)[0], 0.0, 0.5, low_inclusive=False)
        check_interval("scene.branch_height", self.branch_height, 0.0, 5.0)
        check_interval("scene.branch_length", self.branch_length, 0.0, 3.0)
        check_interval("scene.branch_elevation_deg", self.branch_elevation_deg, -90.0, 90.0)
        check_interval("scene.twig_length", self.twig_length, 0.0, 3.0)
        check_int_interval("scene.num_branches", self.num_branches, 1, 1024)
        check_int_interval("scene.num_twigs", self.num_twigs, 0, 1024)
        check_int_interval("scene.num_fruits", self.num_fruits, 0, 1024)
        check_range("scene.target_fruit_radius", self.target_fruit_radius, 0.0, 0.5, low_inclusive=False)
        check_int_range("scene.max_capsules", self.max_capsules, 1, 4096)
        check_int_range("scene.max_spheres", self.max_spheres, 1, 4096)
        need = 1 + self.num_branches[1] + self.num_twigs[1]
        if need > self.max_capsules:
            raise ConfigError(
                f"scene.max_capsules must be >= 1 + num_branches[1] + num_twigs[1] = {need} "
                f"(trunk, branches, twigs), got {self.max_capsules}")
        need_s = self.pocket_first_slot + self.pocket.num_elements
        if need_s > self.max_spheres:
            raise ConfigError(
                f"scene.max_spheres must be >= num_fruits[1] + pocket.num_elements = {need_s} "
                f"(fruits, leaf clusters), got {self.max_spheres}")
        check_range("scene.ground_z", self.ground_z, -5.0, 5.0)


@dataclasses.dataclass(frozen=True)
class PowerGridConfig:
    """Generator of a live-working distribution-line scene for the UR10 [reconstruction].

    A (min, max) field may be given as one value v, meaning exactly v: ``(v, v)``.

    Attributes:
      pole_xy: pole position in the arm's base frame (m).
      pole_radius: pole radius (m).
      crossarm_height: (min, max) cross-arm height (m).
      crossarm_half_length: half-length of the cross-arm along y (m).
      crossarm_radius: cross-arm radius (m).
      num_lines: conductor lines (and insulators), spaced along y.
      line_spacing: distance between neighbouring lines (m).
      line_x: (start, end) x extent of the lines, which run along x over the arm (m).
      line_radius: conductor radius (m).
      insulator_length: (min, max) insulator height from cross-arm to line (m).
      insulator_radius: insulator core radius (m).
      shed_radius: radius of the insulator sheds (spheres, 3 per insulator) (m).
      num_droppers: (min, max) vertical droppers hanging from the lines.
      dropper_length: (min, max) dropper length (m).
      dropper_radius: dropper radius (m).
      dropper_x: (min, max) x of the droppers (m).
      num_clamps: (min, max) clamp spheres on the lines.
      clamp_radius: (min, max) clamp radius (m).
      target_space: the sphere the target point is drawn in.
      target_radius: radius of the drawn target fitting (not an obstacle) (m).
      max_capsules: padding: capsule slots.
      max_spheres: padding: sphere slots.
      ground_z: height of the ground (or the bucket floor) (m).
      solvability: start and goal certification.
      pocket: a pocket of insulating cover elements around the target (off by
        default); its elements take the sphere slots after the clamps'.
    """

    pole_xy: tuple[float, float] = (1.3, 0.0)
    pole_radius: float = 0.09
    crossarm_height: Interval = (0.95, 1.1)
    crossarm_half_length: float = 0.9
    crossarm_radius: float = 0.05
    num_lines: int = 3
    line_spacing: float = 0.6
    line_x: tuple[float, float] = (-0.3, 2.3)
    line_radius: float = 0.015
    insulator_length: Interval = (0.2, 0.3)
    insulator_radius: float = 0.03
    shed_radius: float = 0.06
    num_droppers: IntInterval = (2, 5)
    dropper_length: Interval = (0.2, 0.45)
    dropper_radius: float = 0.01
    dropper_x: Interval = (0.3, 1.1)
    num_clamps: IntInterval = (2, 5)
    clamp_radius: Interval = (0.03, 0.05)
    target_space: TargetSpaceConfig = TargetSpaceConfig(
        center=(0.7, 0.0, 0.75), center_jitter=0.05, radius=0.2)
    target_radius: float = 0.02
    max_capsules: int = 16
    max_spheres: int = 24
    ground_z: float = 0.0
    solvability: SolvabilityConfig = SolvabilityConfig()
    pocket: PocketConfig = PocketConfig()

    pocket_kind = KIND_COVER  # the kind of the pocket's elements (a class constant, not a field)

    @property
    def pocket_first_slot(self) -> int:
        """The pocket's first sphere slot: after the insulator sheds' and the clamps'."""
        return 3 * self.num_lines + self.num_clamps[1]

    def __post_init__(self):
        coerce_fields(self, "scene.")
        _check_position("scene.pole_xy", self.pole_xy, 2)
        for name in ("pole_radius", "crossarm_radius", "line_radius", "insulator_radius",
                     "shed_radius", "dropper_radius"):
            check_range(f"scene.{name}", getattr(self, name), 0.0, 0.5, low_inclusive=False)
        check_interval("scene.crossarm_height", self.crossarm_height, 0.0, 5.0)
        check_range("scene.crossarm_half_length", self.crossarm_half_length, 0.0, 5.0, low_inclusive=False)
        check_int_range("scene.num_lines", self.num_lines, 1, 16)
        check_range("scene.target_radius", self.target_radius, 0.0, 0.5, low_inclusive=False)
        check_range("scene.line_spacing", self.line_spacing, 0.0, 5.0)
        check_interval("scene.line_x", self.line_x, -10.0, 10.0)
        check_interval("scene.insulator_length", self.insulator_length, 0.0, 3.0)
        check_int_interval("scene.num_droppers", self.num_droppers, 0, 1024)
        check_interval("scene.dropper_length", self.dropper_length, 0.0, 3.0)
        check_interval("scene.dropper_x", self.dropper_x, -10.0, 10.0)
        check_int_interval("scene.num_clamps", self.num_clamps, 0, 1024)
        check_interval("scene.clamp_radius", self.clamp_radius, 0.0, 0.5)
        check_range("scene.clamp_radius[0]", self.clamp_radius[0], 0.0, 0.5, low_inclusive=False)
        check_int_range("scene.max_capsules", self.max_capsules, 1, 4096)
        check_int_range("scene.max_spheres", self.max_spheres, 1, 4096)
        need_c = 2 + 2 * self.num_lines + self.num_droppers[1]
        if need_c > self.max_capsules:
            raise ConfigError(
                f"scene.max_capsules must be >= 2 + 2 * num_lines + num_droppers[1] = {need_c} "
                f"(pole, cross-arm, insulators, lines, droppers), got {self.max_capsules}")
        need_s = self.pocket_first_slot + self.pocket.num_elements
        if need_s > self.max_spheres:
            raise ConfigError(
                f"scene.max_spheres must be >= 3 * num_lines + num_clamps[1] + pocket.num_elements = {need_s} "
                f"(insulator sheds, clamps, cover elements), got {self.max_spheres}")
        check_range("scene.ground_z", self.ground_z, -5.0, 5.0)


SceneConfig = CitrusTreeConfig | PowerGridConfig


@struct.dataclass
class Scene:
    """One scene: padded obstacles, the target and a certified start and goal.

    Attributes:
      obstacles: padded capsules and spheres (see ``geometry.Obstacles``).
      capsule_kind: (C,) int kind of each capsule (``KIND_NAMES``).
      sphere_kind: (S,) int kind of each sphere.
      target: (3,) target point of the end effector.
      target_radius: radius of the drawn target fruit or fitting (not an obstacle).
      target_space_center: (3,) O, the centre of the sphere the target came from.
      start_q: (n,) collision-free start configuration.
      goal_q: (n,) collision-free configuration whose end effector is at ``target``.
      valid: IK converged for some candidate target.
      num_pruned: obstacles masked out because they touched the start or goal arm.
    """

    obstacles: geometry.Obstacles
    capsule_kind: jax.Array
    sphere_kind: jax.Array
    target: jax.Array
    target_radius: jax.Array
    target_space_center: jax.Array
    start_q: jax.Array
    goal_q: jax.Array
    valid: jax.Array
    num_pruned: jax.Array


def _uniform(key, interval, shape=()):
    return jax.random.uniform(key, shape, minval=interval[0], maxval=interval[1])


def _count(key, interval):
    return jax.random.randint(key, (), interval[0], interval[1] + 1)


def _direction(azimuth, elevation):
    return jnp.stack([jnp.cos(elevation) * jnp.cos(azimuth),
                      jnp.cos(elevation) * jnp.sin(azimuth),
                      jnp.sin(elevation)], axis=-1)


def _place(slots, start, values):
    """Writes ``values`` (k, ...) into ``slots`` from index ``start`` on."""
    return jax.lax.dynamic_update_slice(slots, values, (start,) + (0,) * (slots.ndim - 1))


@struct.dataclass
class _Raw:
    capsule_p0: jax.Array
    capsule_p1: jax.Array
    capsule_radius: jax.Array
    capsule_mask: jax.Array
    capsule_kind: jax.Array
    sphere_center: jax.Array
    sphere_radius: jax.Array
    sphere_mask: jax.Array
    sphere_kind: jax.Array


def _empty(max_capsules, max_spheres):
    return _Raw(
        capsule_p0=jnp.zeros((max_capsules, 3)), capsule_p1=jnp.zeros((max_capsules, 3)),
        capsule_radius=jnp.full((max_capsules,), 0.01), capsule_mask=jnp.zeros((max_capsules,), bool),
        capsule_kind=jnp.zeros((max_capsules,), jnp.int32),
        sphere_center=jnp.zeros((max_spheres, 3)), sphere_radius=jnp.full((max_spheres,), 0.01),
        sphere_mask=jnp.zeros((max_spheres,), bool), sphere_kind=jnp.zeros((max_spheres,), jnp.int32))


def _citrus_obstacles(key, cfg: CitrusTreeConfig) -> _Raw:
    nb_max, nt_max, nf_max = cfg.num_branches[1], cfg.num_twigs[1], cfg.num_fruits[1]
    keys = jax.random.split(key, 20)
    # Trunk.
    txy = jnp.asarray(cfg.trunk_xy) + _uniform(keys[0], (-cfg.trunk_xy_jitter, cfg.trunk_xy_jitter), (2,))
    trunk_h = _uniform(keys[1], cfg.trunk_height)
    trunk_p0 = jnp.array([txy[0], txy[1], cfg.ground_z])
    trunk_p1 = jnp.array([txy[0], txy[1], cfg.ground_z + trunk_h])
    trunk_r = _uniform(keys[2], cfg.trunk_radius)
    # Primary branches.
    nb = _count(keys[3], cfg.num_branches)
    h = jnp.minimum(_uniform(keys[4], cfg.branch_height, (nb_max,)), trunk_h)
    az = _uniform(keys[5], (-math.pi, math.pi), (nb_max,))
    el = jnp.radians(_uniform(keys[6], cfg.branch_elevation_deg, (nb_max,)))
    length = _uniform(keys[7], cfg.branch_length, (nb_max,))
    b_p0 = jnp.stack([jnp.full((nb_max,), txy[0]), jnp.full((nb_max,), txy[1]), cfg.ground_z + h], axis=-1)
    b_p1 = b_p0 + length[:, None] * _direction(az, el)
    b_r = _uniform(keys[8], cfg.branch_radius, (nb_max,))
    b_mask = jnp.arange(nb_max) < nb
    # Twigs fork from active branches at 30-90 % of their length.
    nt = _count(keys[9], cfg.num_twigs)
    parent = jax.random.randint(keys[10], (nt_max,), 0, jnp.maximum(nb, 1))
    fork_t = _uniform(keys[11], (0.3, 0.9), (nt_max,))
    t_p0 = b_p0[parent] + fork_t[:, None] * (b_p1[parent] - b_p0[parent])
    t_az = az[parent] + _uniform(keys[12], (-1.2, 1.2), (nt_max,))
    t_el = el[parent] + _uniform(keys[13], (-0.6, 0.6), (nt_max,))
    t_p1 = t_p0 + _uniform(keys[14], cfg.twig_length, (nt_max,))[:, None] * _direction(t_az, t_el)
    t_r = _uniform(keys[15], cfg.twig_radius, (nt_max,))
    t_mask = jnp.arange(nt_max) < nt
    # Fruits hang below a random active branch or twig.
    nf = _count(keys[16], cfg.num_fruits)
    hosts_p0 = jnp.concatenate([b_p0, t_p0])
    hosts_p1 = jnp.concatenate([b_p1, t_p1])
    hosts_r = jnp.concatenate([b_r, t_r])
    host_logits = jnp.log(jnp.concatenate([b_mask, t_mask]).astype(jnp.float32) + 1e-9)
    host = jax.random.categorical(keys[17], host_logits, shape=(nf_max,))
    along = _uniform(keys[18], (0.5, 1.0), (nf_max,))
    f_r = _uniform(keys[19], cfg.fruit_radius, (nf_max,))
    jitter = _uniform(jax.random.fold_in(key, 1), (-0.03, 0.03), (nf_max, 2))
    anchor = hosts_p0[host] + along[:, None] * (hosts_p1[host] - hosts_p0[host])
    f_c = anchor + jnp.concatenate([jitter, -(hosts_r[host] + f_r + 0.01)[:, None]], axis=-1)
    f_mask = jnp.arange(nf_max) < nf

    raw = _empty(cfg.max_capsules, cfg.max_spheres)
    p0 = _place(_place(_place(raw.capsule_p0, 0, trunk_p0[None]), 1, b_p0), 1 + nb_max, t_p0)
    p1 = _place(_place(_place(raw.capsule_p1, 0, trunk_p1[None]), 1, b_p1), 1 + nb_max, t_p1)
    r = _place(_place(_place(raw.capsule_radius, 0, trunk_r[None]), 1, b_r), 1 + nb_max, t_r)
    mask = _place(_place(_place(raw.capsule_mask, 0, jnp.ones((1,), bool)), 1, b_mask), 1 + nb_max, t_mask)
    kind = _place(_place(_place(raw.capsule_kind, 0, jnp.full((1,), KIND_TRUNK)), 1,
                         jnp.full((nb_max,), KIND_BRANCH)), 1 + nb_max, jnp.full((nt_max,), KIND_TWIG))
    return raw.replace(
        capsule_p0=p0, capsule_p1=p1, capsule_radius=r, capsule_mask=mask, capsule_kind=kind,
        sphere_center=_place(raw.sphere_center, 0, f_c), sphere_radius=_place(raw.sphere_radius, 0, f_r),
        sphere_mask=_place(raw.sphere_mask, 0, f_mask),
        sphere_kind=_place(raw.sphere_kind, 0, jnp.full((nf_max,), KIND_FRUIT)))


def _grid_obstacles(key, cfg: PowerGridConfig) -> _Raw:
    keys = jax.random.split(key, 12)
    nl, nd_max, nc_max = cfg.num_lines, cfg.num_droppers[1], cfg.num_clamps[1]
    z_c = cfg.ground_z + _uniform(keys[0], cfg.crossarm_height)
    px, py = cfg.pole_xy
    pole = (jnp.array([px, py, cfg.ground_z]), jnp.array([px, py, 0.0]).at[2].set(z_c + 0.15))
    cross = (jnp.array([px, py - cfg.crossarm_half_length, 0.0]).at[2].set(z_c),
             jnp.array([px, py + cfg.crossarm_half_length, 0.0]).at[2].set(z_c))
    line_y = py + (jnp.arange(nl) - (nl - 1) / 2) * cfg.line_spacing
    ins_len = _uniform(keys[1], cfg.insulator_length, (nl,))
    line_z = z_c + ins_len
    ins_p0 = jnp.stack([jnp.full((nl,), px), line_y, jnp.full((nl,), z_c)], -1)
    ins_p1 = jnp.stack([jnp.full((nl,), px), line_y, line_z], -1)
    line_p0 = jnp.stack([jnp.full((nl,), cfg.line_x[0]), line_y, line_z], -1)
    line_p1 = jnp.stack([jnp.full((nl,), cfg.line_x[1]), line_y, line_z], -1)
    sheds = ins_p0[:, None, :] + jnp.array([0.25, 0.5, 0.75])[None, :, None] * (ins_p1 - ins_p0)[:, None, :]
    sheds = sheds.reshape(-1, 3)
    # Droppers hang from random lines at random x.
    nd = _count(keys[2], cfg.num_droppers)
    d_line = jax.random.randint(keys[3], (nd_max,), 0, nl)
    d_x = _uniform(keys[4], cfg.dropper_x, (nd_max,))
    d_len = _uniform(keys[5], cfg.dropper_length, (nd_max,))
    d_p0 = jnp.stack([d_x, line_y[d_line], line_z[d_line]], -1)
    d_p1 = d_p0 - jnp.stack([jnp.zeros(nd_max), jnp.zeros(nd_max), d_len], -1)
    d_mask = jnp.arange(nd_max) < nd
    # Clamps sit on random lines at random x within the lines' reachable part.
    nc = _count(keys[6], cfg.num_clamps)
    c_line = jax.random.randint(keys[7], (nc_max,), 0, nl)
    c_x = _uniform(keys[8], (cfg.line_x[0] + 0.3, px - 0.2), (nc_max,))
    c_c = jnp.stack([c_x, line_y[c_line], line_z[c_line]], -1)
    c_r = _uniform(keys[9], cfg.clamp_radius, (nc_max,))
    c_mask = jnp.arange(nc_max) < nc

    raw = _empty(cfg.max_capsules, cfg.max_spheres)
    cap_p0 = jnp.concatenate([pole[0][None], cross[0][None], ins_p0, line_p0, d_p0])
    cap_p1 = jnp.concatenate([pole[1][None], cross[1][None], ins_p1, line_p1, d_p1])
    cap_r = jnp.concatenate([jnp.array([cfg.pole_radius, cfg.crossarm_radius]),
                             jnp.full((nl,), cfg.insulator_radius), jnp.full((nl,), cfg.line_radius),
                             jnp.full((nd_max,), cfg.dropper_radius)])
    cap_mask = jnp.concatenate([jnp.ones((2 + 2 * nl,), bool), d_mask])
    cap_kind = jnp.concatenate([jnp.array([KIND_POLE, KIND_CROSSARM]), jnp.full((nl,), KIND_INSULATOR),
                                jnp.full((nl,), KIND_LINE), jnp.full((nd_max,), KIND_DROPPER)])
    sph_c = jnp.concatenate([sheds, c_c])
    sph_r = jnp.concatenate([jnp.full((3 * nl,), cfg.shed_radius), c_r])
    sph_mask = jnp.concatenate([jnp.ones((3 * nl,), bool), c_mask])
    sph_kind = jnp.concatenate([jnp.full((3 * nl,), KIND_INSULATOR), jnp.full((nc_max,), KIND_CLAMP)])
    return raw.replace(
        capsule_p0=_place(raw.capsule_p0, 0, cap_p0), capsule_p1=_place(raw.capsule_p1, 0, cap_p1),
        capsule_radius=_place(raw.capsule_radius, 0, cap_r), capsule_mask=_place(raw.capsule_mask, 0, cap_mask),
        capsule_kind=_place(raw.capsule_kind, 0, cap_kind.astype(jnp.int32)),
        sphere_center=_place(raw.sphere_center, 0, sph_c), sphere_radius=_place(raw.sphere_radius, 0, sph_r),
        sphere_mask=_place(raw.sphere_mask, 0, sph_mask),
        sphere_kind=_place(raw.sphere_kind, 0, sph_kind.astype(jnp.int32)))


def sample_target_points(key: jax.Array, space: TargetSpaceConfig, num: int) -> tuple[jax.Array, jax.Array]:
    """Draws ``num`` points in the target sphere; returns (points (num, 3), O (3,))."""
    k_o, k_r, k_phi, k_rho = jax.random.split(key, 4)
    j = space.center_jitter
    center = jnp.asarray(space.center) + jax.random.uniform(k_o, (3,), minval=-j, maxval=j)
    lo3, hi3 = (space.r_min / space.radius) ** 3, 1.0
    r = space.radius * jax.random.uniform(k_r, (num,), minval=lo3, maxval=hi3) ** (1.0 / 3.0)
    phi = jnp.radians(_uniform(k_phi, space.phi_range_deg, (num,)))
    cos_lo = math.cos(math.radians(space.rho_range_deg[1]))
    cos_hi = math.cos(math.radians(space.rho_range_deg[0]))
    cos_rho = _uniform(k_rho, (cos_lo, cos_hi), (num,))
    sin_rho = jnp.sqrt(jnp.clip(1.0 - cos_rho ** 2, 0.0, 1.0))
    offsets = r[:, None] * jnp.stack([sin_rho * jnp.cos(phi), sin_rho * jnp.sin(phi), cos_rho], -1)
    return center + offsets, center


def solve_ik(robot: Robot, target: jax.Array, q0: jax.Array, iterations: int, damping: float,
             wrist_target: jax.Array | None = None):
    """Position damped least squares: dq = J^T (J J^T + lambda^2 I)^-1 e.

    With ``wrist_target`` the origin of frame n-1 (the base of the last link) is
    placed too: the task stacks both points' errors and Jacobians (6 rows).
    Steps are capped at 0.5 rad per joint and q is clipped to the joint limits.

    Returns:
      (q, error norm at q, frame origins at q) for the last configuration whose
      kinematics were evaluated (``iterations - 1`` updates from ``q0``), so that no
      extra kinematics pass is needed.
    """
    eye = jnp.eye(3 if wrist_target is None else 6)

    def body(carry, _):
        q = carry[0]
        kin = robot.kinematics(q)
        jac = robot.ee_jacobian(kin)
        err = target - kin.ee_pos
        if wrist_target is not None:
            wrist = kin.origins[-2]
            jac = jnp.concatenate([jac, robot.point_jacobian(kin, wrist, robot.num_joints - 2)])
            err = jnp.concatenate([err, wrist_target - wrist])
        dq = jac.T @ jnp.linalg.solve(jac @ jac.T + damping ** 2 * eye, err)
        q_next = robot.clip_to_limits(q + jnp.clip(dq, -0.5, 0.5))
        return (q_next, q, geometry.safe_norm(err), kin.origins), None

    n = robot.num_joints
    init = (q0, q0, jnp.zeros(()), jnp.zeros((n + 1, 3)))
    (_, q, err, origins), _ = jax.lax.scan(body, init, None, length=iterations)
    return q, err, origins


_AXIS_TRIES = 8


def _directions_at_angle(key: jax.Array, axis: jax.Array, angle_deg: Interval) -> jax.Array:
    """Unit vectors at an angle in ``angle_deg`` from each unit ``axis`` (k, 3), uniform
    in solid angle over that band."""
    k_cos, k_phi = jax.random.split(key)
    k = axis.shape[0]
    cos_t = _uniform(k_cos, (math.cos(math.radians(angle_deg[1])), math.cos(math.radians(angle_deg[0]))), (k,))
    sin_t = jnp.sqrt(jnp.clip(1.0 - cos_t ** 2, 0.0, 1.0))
    phi = _uniform(k_phi, (-math.pi, math.pi), (k,))
    helper = jnp.where(jnp.abs(axis[:, :1]) < 0.9, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
    e1 = jnp.cross(axis, helper)
    e1 = e1 / jnp.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = jnp.cross(axis, e1)
    return (cos_t[:, None] * axis + sin_t[:, None] * (jnp.cos(phi)[:, None] * e1 + jnp.sin(phi)[:, None] * e2))


def _random_rotation(key: jax.Array) -> jax.Array:
    """A uniformly random 3x3 rotation (from a uniform unit quaternion)."""
    q = jax.random.normal(key, (4,))
    w, x, y, z = q / jnp.linalg.norm(q)
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def pocket_elements(key: jax.Array, cfg: PocketConfig, target: jax.Array, axis: jax.Array):
    """The pocket's elements around ``target`` with the hole on unit ``axis``.

    Returns (centres (N, 3), radii (N,), mask (N,)) with N =
    ``cfg.num_elements``; the elements in the hole's cone are masked out. An element at
    angle b from the axis leaves the hole a clear radius of ``R sin b - r`` (b < 90
    deg), so the cone's half-angle is ``asin((w / 2 + r) / R)``.
    """
    k_rot, k_r, k_leaf, k_w = jax.random.split(key, 4)
    directions = geometry.fibonacci_sphere(cfg.num_elements) @ _random_rotation(k_rot).T
    shell = _uniform(k_r, cfg.shell_radius)
    radius = _uniform(k_leaf, cfg.element_radius)
    width = _uniform(k_w, cfg.opening_width)
    half_angle = jnp.arcsin(jnp.clip((width / 2 + radius) / shell, 0.0, 1.0))
    keep = directions @ axis < jnp.cos(half_angle)
    return target + shell * directions, jnp.full((cfg.num_elements,), radius), keep


def _pocket(config: SceneConfig) -> PocketConfig | None:
    """The scene's pocket config if it is switched on."""
    return config.pocket if config.pocket.enabled else None


def ground_links(robot: Robot) -> jax.Array:
    """Links checked against the ground: all but the base column."""
    return jnp.arange(robot.num_joints) > 0


def _obstacles_of(raw: _Raw, ground_z: float) -> geometry.Obstacles:
    return geometry.Obstacles(
        capsule_p0=raw.capsule_p0, capsule_p1=raw.capsule_p1, capsule_radius=raw.capsule_radius,
        capsule_mask=raw.capsule_mask, sphere_center=raw.sphere_center, sphere_radius=raw.sphere_radius,
        sphere_mask=raw.sphere_mask, ground_z=jnp.asarray(ground_z, jnp.float32))


def sample_scene(key: jax.Array, config: SceneConfig, robot: Robot) -> Scene:
    """Samples one scene with a certified start and goal (see the module docstring)."""
    k_obs, k_tgt, k_seed, k_start = jax.random.split(key, 4)
    if isinstance(config, CitrusTreeConfig):
        raw = _citrus_obstacles(k_obs, config)
        target_radius = config.target_fruit_radius
    elif isinstance(config, PowerGridConfig):
        raw = _grid_obstacles(k_obs, config)
        target_radius = config.target_radius
    else:
        raise ConfigError(f"scene must be a CitrusTreeConfig or PowerGridConfig, got {type(config).__name__}")
    sol = config.solvability
    obstacles = _obstacles_of(raw, config.ground_z)
    n = robot.num_joints

    # Start: home pose plus noise.
    noise = jnp.radians(sol.start_noise_deg)
    start_q = robot.clip_to_limits(robot.home + jax.random.uniform(k_start, (n,), minval=-noise, maxval=noise))

    # Goal: IK over candidate targets x seeds (half near home, half anywhere).
    targets, center = sample_target_points(k_tgt, config.target_space, sol.num_targets)
    pocket = _pocket(config)
    if pocket is not None:  # each candidate target gets an axis the arm's end must lie along
        start_ee = robot.fk(start_q)[-1]
        toward = start_ee - targets
        toward = toward / jnp.linalg.norm(toward, axis=-1, keepdims=True)
        # Of _AXIS_TRIES axes per target, the first whose wrist point is within the
        # reach of the links before the last (most of the band is out of reach).
        tries = _directions_at_angle(jax.random.fold_in(key, 7), jnp.repeat(toward, _AXIS_TRIES, axis=0),
                                     pocket.approach_angle_deg).reshape(-1, _AXIS_TRIES, 3)
        wrists = targets[:, None] + robot.last_link_length * tries
        inner_reach = 0.97 * (robot.reach - robot.last_link_length)
        pick = jnp.argmax(jnp.linalg.norm(wrists - robot.shoulder, axis=-1) < inner_reach, axis=1)
        wrist_targets = jnp.take_along_axis(wrists, pick[:, None, None], axis=1)[:, 0]
    n_seeds = sol.num_targets * sol.ik_seeds
    k_near, k_any = jax.random.split(k_seed)
    near = robot.home + jax.random.normal(k_near, (n_seeds, n)) * 0.6
    anywhere = jax.random.uniform(k_any, (n_seeds, n), minval=robot.joint_lower, maxval=robot.joint_upper)
    use_near = (jnp.arange(n_seeds) % 2 == 0)[:, None]
    seeds = robot.clip_to_limits(jnp.where(use_near, near, anywhere))
    seed_targets = jnp.repeat(targets, sol.ik_seeds, axis=0)
    if pocket is not None:
        q_sol, err, origins = jax.vmap(lambda t, w, q0: solve_ik(
            robot, t, q0, sol.ik_iterations, sol.ik_damping, wrist_target=w))(
            seed_targets, jnp.repeat(wrist_targets, sol.ik_seeds, axis=0), seeds)
    else:
        q_sol, err, origins = jax.vmap(lambda t, q0: solve_ik(robot, t, q0, sol.ik_iterations, sol.ik_damping))(
            seed_targets, seeds)
    gl = ground_links(robot)

    def distances(origins_one):
        links = robot.link_capsules(origins_one)
        return geometry.obstacle_distances(links.p0, links.p1, links.radius, obstacles, gl).min(0)

    clearance = jax.vmap(lambda o: distances(o).min())(origins)
    converged = err < sol.ik_tolerance
    # Prefer earlier targets, then clear solutions (up to 5 cm), then little joint motion.
    target_rank = jnp.arange(n_seeds) // sol.ik_seeds
    score = (jnp.where(converged, 1000.0, 0.0) - 10.0 * target_rank
             + 100.0 * jnp.minimum(clearance, 0.05) - 0.1 * jnp.abs(q_sol - start_q).sum(-1))
    best = jnp.argmax(score)
    goal_q = q_sol[best]
    target = origins[best, -1]
    if pocket is not None:  # the pocket goes round the chosen target, the hole on its axis
        axis = origins[best, -2] - origins[best, -1]
        first, kind = config.pocket_first_slot, config.pocket_kind
        c, r, keep = pocket_elements(jax.random.fold_in(key, 8), pocket, target, axis / jnp.linalg.norm(axis))
        raw = raw.replace(
            sphere_center=_place(raw.sphere_center, first, c), sphere_radius=_place(raw.sphere_radius, first, r),
            sphere_mask=_place(raw.sphere_mask, first, keep),
            sphere_kind=_place(raw.sphere_kind, first, jnp.full(keep.shape, kind)))
        obstacles = _obstacles_of(raw, config.ground_z)

    # Prune obstacles touching the start or goal arm; the ground cannot be pruned, so a
    # start or goal arm too close to it makes the scene invalid.
    closest = jnp.minimum(distances(robot.fk(start_q)), distances(origins[best]))
    touching = closest < sol.clearance_margin
    valid = converged[best] & ~touching[-1]
    nc = raw.capsule_mask.shape[0]
    cap_keep = raw.capsule_mask & ~touching[:nc]
    sph_keep = raw.sphere_mask & ~touching[nc:-1]
    num_pruned = (raw.capsule_mask & touching[:nc]).sum() + (raw.sphere_mask & touching[nc:-1]).sum()
    obstacles = obstacles.replace(capsule_mask=cap_keep, sphere_mask=sph_keep)
    return Scene(
        obstacles=obstacles, capsule_kind=raw.capsule_kind, sphere_kind=raw.sphere_kind,
        target=target, target_radius=jnp.asarray(target_radius, jnp.float32),
        target_space_center=center, start_q=start_q, goal_q=goal_q, valid=valid,
        num_pruned=num_pruned.astype(jnp.int32))


def check_reachable(config: SceneConfig, robot: Robot, field: str = "scene.target_space") -> None:
    """Raises ConfigError if the target sphere is not inside the arm's reach."""
    space = config.target_space
    far = math.dist(space.center, robot.shoulder) + space.radius + math.sqrt(3) * space.center_jitter
    if far > 0.97 * robot.reach:
        raise ConfigError(
            f"{field}: the sphere (center {space.center}, radius {space.radius}, jitter "
            f"{space.center_jitter}) reaches {far:.3f} m from the shoulder of {robot.name}, beyond "
            f"97 % of its reach ({0.97 * robot.reach:.3f} m); move center closer or shrink radius")
    if space.center[2] - space.radius - space.center_jitter < config.ground_z:
        raise ConfigError(f"{field}: the sphere reaches below the ground (ground_z={config.ground_z})")


def check_openings(config: SceneConfig, robot: Robot, field: str = "scene.pocket.opening_width") -> None:
    """Raises ConfigError if the pocket's opening cannot let the last link through.

    The last link lies on the hole's axis at the goal; the nearest element surface is then
    ``opening_width / 2`` from it, which must exceed the link's radius plus the
    generator's ``clearance_margin`` (else the rim's elements would be pruned as touching
    the goal arm, and the hole would not be the one configured)."""
    pocket = _pocket(config)
    if pocket is None:
        return
    need = 2 * (float(robot.spec.link_radii[-1]) + config.solvability.clearance_margin)
    if pocket.opening_width[0] <= need:
        raise ConfigError(
            f"{field}[0] must exceed 2 x (last link radius {robot.spec.link_radii[-1]:g} m of {robot.name} "
            f"+ solvability.clearance_margin {config.solvability.clearance_margin:g} m) = {need:g} m, "
            f"got {pocket.opening_width[0]:g}")
