"""Serial arms built from a standard Denavit-Hartenberg table, run through MJX.

Frame convention (standard D-H): frame ``i`` is reached from frame ``i-1`` by
``Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` with ``theta_i = q_i + theta_offset_i``.
In the generated MJCF, body ``link{i}`` sits at frame ``i-1`` and carries the hinge
of joint ``i`` about its local z axis; the fixed part ``Tz(d_i) Tx(a_i) Rx(alpha_i)``
places the next body. A last body ``ee`` sits at frame ``n`` and holds the site
``ee`` (the end effector).

Collision model: link ``i`` is the capsule from the origin of frame ``i-1`` to the
origin of frame ``i`` with radius ``link_radii[i-1]``. Where both origins coincide
(a zero-length link such as a spherical wrist) the capsule degenerates to a sphere
at the joint. The capsules follow the D-H origins, not the vendor's meshes: for the
UR10 the shoulder and elbow offsets that standard D-H folds into ``d4`` are not
modelled; radii are chosen to cover the real links' cross-sections.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from mjx_picker._validate import ConfigError, check_range, coerce_fields


@dataclasses.dataclass(frozen=True)
class DHArmSpec:
    """A serial revolute arm in standard D-H parameters.

    Attributes:
      name: model name.
      d: link offsets d_i in metres, one per joint.
      a: link lengths a_i in metres.
      alpha_deg: link twists alpha_i in degrees.
      theta_offset_deg: joint angle at q_i = 0, in degrees.
      link_radii: capsule radius of each link in metres (collision and drawing).
      joint_lower_deg: lower joint limits in degrees.
      joint_upper_deg: upper joint limits in degrees.
      home_deg: a collision-free home configuration in degrees (episode starts are
        drawn around it).
    """

    name: str
    d: tuple[float, ...]
    a: tuple[float, ...]
    alpha_deg: tuple[float, ...]
    theta_offset_deg: tuple[float, ...]
    link_radii: tuple[float, ...]
    joint_lower_deg: tuple[float, ...]
    joint_upper_deg: tuple[float, ...]
    home_deg: tuple[float, ...]

    def __post_init__(self):
        coerce_fields(self)
        n = len(self.d)
        if n < 1:
            raise ConfigError("d must list at least one joint")
        for field in ("a", "alpha_deg", "theta_offset_deg", "link_radii",
                      "joint_lower_deg", "joint_upper_deg", "home_deg"):
            if len(getattr(self, field)) != n:
                raise ConfigError(
                    f"{field} must have {n} entries (one per joint), got {len(getattr(self, field))}")
        for i, r in enumerate(self.link_radii):
            check_range(f"link_radii[{i}]", r, 0.0, 0.5, low_inclusive=False)
        for i, (lo, hi, h) in enumerate(zip(self.joint_lower_deg, self.joint_upper_deg, self.home_deg)):
            check_range(f"joint_lower_deg[{i}]", lo, -360.0, 360.0)
            check_range(f"joint_upper_deg[{i}]", hi, lo, 360.0, low_inclusive=False)
            check_range(f"home_deg[{i}]", h, lo, hi)

    @property
    def num_joints(self) -> int:
        return len(self.d)

    @property
    def reach(self) -> float:
        """An upper bound of the distance from frame 1 to the end effector."""
        return float(sum(math.hypot(d, a) for d, a in zip(self.d[1:], self.a[1:])) + abs(self.a[0]))


CITRUS_ARM_SPEC = DHArmSpec(
    # Paper A, Table 1 (standard D-H, 6 revolute joints).
    name="citrus_arm",
    d=(0.22, 0.0, 0.0, 0.42, 0.0, 0.4),
    a=(0.0, 0.38, 0.0, 0.0, 0.0, 0.0),
    alpha_deg=(90.0, 180.0, 90.0, -90.0, 90.0, 0.0),
    theta_offset_deg=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    # [reconstruction] radii: base column, upper arm, elbow housing (sphere),
    # forearm, wrist housing (sphere), gripper.
    link_radii=(0.05, 0.04, 0.045, 0.035, 0.035, 0.03),
    # [reconstruction] the paper gives no limits.
    joint_lower_deg=(-170.0, -10.0, -170.0, -170.0, -120.0, -170.0),
    joint_upper_deg=(170.0, 190.0, 170.0, 170.0, 120.0, 170.0),
    home_deg=(-10.0, 110.0, 150.0, 10.0, 110.0, -140.0),
)

UR10_SPEC = DHArmSpec(
    # Universal Robots' published standard D-H parameters of the UR10.
    name="ur10",
    d=(0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922),
    a=(0.0, -0.612, -0.5723, 0.0, 0.0, 0.0),
    alpha_deg=(90.0, 0.0, 0.0, 90.0, -90.0, 0.0),
    theta_offset_deg=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    # [reconstruction] radii covering the UR10's base, upper arm, forearm and wrists.
    link_radii=(0.075, 0.06, 0.05, 0.045, 0.045, 0.04),
    # The UR10 allows +-360 deg per joint; we plan within +-180 deg.
    joint_lower_deg=(-180.0,) * 6,
    joint_upper_deg=(180.0,) * 6,
    home_deg=(10.0, -90.0, -130.0, 70.0, 140.0, 70.0),
)


def _quat_rx(angle: float) -> np.ndarray:
    return np.array([math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0])


def _quat_rz(angle: float) -> np.ndarray:
    return np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])


def _quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = p
    w2, x2, y2, z2 = q
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def _fmt(v) -> str:
    return " ".join(f"{float(x):.10g}" for x in v)


def dh_to_mjcf(spec: DHArmSpec) -> str:
    """Builds the MJCF of an arm from its D-H table (see the module docstring)."""
    n = spec.num_joints
    alpha = [math.radians(x) for x in spec.alpha_deg]
    offset = [math.radians(x) for x in spec.theta_offset_deg]
    lower = [math.radians(x) for x in spec.joint_lower_deg]
    upper = [math.radians(x) for x in spec.joint_upper_deg]
    lines = [
        f'<mujoco model="{spec.name}">',
        '  <compiler angle="radian" autolimits="true"/>',
        '  <option gravity="0 0 0"/>',
        '  <default><geom contype="0" conaffinity="0" rgba="0.75 0.75 0.8 1"/></default>',
        "  <worldbody>",
    ]
    indent = "    "
    for i in range(n):
        if i == 0:
            pos = np.zeros(3)
            quat = _quat_rz(offset[0])
        else:
            pos = np.array([spec.a[i - 1], 0.0, spec.d[i - 1]])
            quat = _quat_mul(_quat_rx(alpha[i - 1]), _quat_rz(offset[i]))
        lines.append(f'{indent}<body name="link{i + 1}" pos="{_fmt(pos)}" quat="{_fmt(quat)}">')
        lines.append(
            f'{indent}  <joint name="joint{i + 1}" type="hinge" axis="0 0 1" '
            f'range="{lower[i]:.10g} {upper[i]:.10g}"/>')
        end = np.array([spec.a[i], 0.0, spec.d[i]])
        r = spec.link_radii[i]
        if np.linalg.norm(end) > 1e-9:
            lines.append(f'{indent}  <geom name="link{i + 1}" type="capsule" fromto="0 0 0 {_fmt(end)}" size="{r}"/>')
        else:
            lines.append(f'{indent}  <geom name="link{i + 1}" type="sphere" size="{r}"/>')
        indent += "  "
    end_pos = np.array([spec.a[n - 1], 0.0, spec.d[n - 1]])
    lines.append(f'{indent}<body name="ee" pos="{_fmt(end_pos)}" quat="{_fmt(_quat_rx(alpha[n - 1]))}">')
    lines.append(f'{indent}  <site name="ee" size="0.01"/>')
    lines.append(f"{indent}</body>")
    for i in reversed(range(n)):
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    lines += ["  </worldbody>", "</mujoco>"]
    return "\n".join(lines)


@struct.dataclass
class ArmKinematics:
    """World-frame kinematic quantities of one configuration.

    Attributes:
      origins: (n+1, 3) joint-frame origins, base first, end effector last.
      joint_axes: (n, 3) unit rotation axes of the joints.
      joint_anchors: (n, 3) points on the joint axes.
    """

    origins: jax.Array
    joint_axes: jax.Array
    joint_anchors: jax.Array

    @property
    def ee_pos(self) -> jax.Array:
        return self.origins[-1]


@struct.dataclass
class Capsules:
    """A set of capsules: segments ``p0 -> p1`` swept by a sphere of ``radius``."""

    p0: jax.Array
    p1: jax.Array
    radius: jax.Array


class Robot:
    """A D-H arm as an MJX model, with forward kinematics and link capsules.

    All methods take one configuration; ``jax.vmap`` them for batches.
    """

    def __init__(self, spec: DHArmSpec):
        self.spec = spec
        self.mjcf = dh_to_mjcf(spec)
        self.mj_model = mujoco.MjModel.from_xml_string(self.mjcf)
        self.num_joints = spec.num_joints
        self.link_radii = jnp.asarray(spec.link_radii, dtype=jnp.float32)
        self.joint_lower = jnp.asarray(np.radians(spec.joint_lower_deg), dtype=jnp.float32)
        self.joint_upper = jnp.asarray(np.radians(spec.joint_upper_deg), dtype=jnp.float32)
        self.home = jnp.asarray(np.radians(spec.home_deg), dtype=jnp.float32)
        self._body_ids = np.array(
            [mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, f"link{i + 1}")
             for i in range(self.num_joints)]
            + [mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, "ee")])
        # Built eagerly: creating device arrays inside a trace would leak tracers.
        with jax.ensure_compile_time_eval():
            self.mjx_model = mjx.put_model(self.mj_model, impl="jax")
            self._mjx_data = mjx.make_data(self.mjx_model, impl="jax")

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def reach(self) -> float:
        return self.spec.reach

    @property
    def last_link_length(self) -> float:
        """Distance from the origin of frame n-1 to the end effector (fixed by D-H)."""
        return float(math.hypot(self.spec.d[-1], self.spec.a[-1]))

    @property
    def shoulder(self) -> np.ndarray:
        """Origin of frame 1, the centre of the reachable workspace."""
        return np.array([0.0, 0.0, self.spec.d[0]])

    def kinematics(self, q: jax.Array) -> ArmKinematics:
        """Frame origins, joint axes and anchors at configuration ``q`` (via MJX)."""
        q = jnp.asarray(q, dtype=jnp.float32)
        if q.shape != (self.num_joints,):
            raise ValueError(f"q must have shape ({self.num_joints},), got {q.shape}")
        return self._kinematics(q)

    @functools.cached_property
    def _kinematics(self):
        # One jitted function per robot: JAX caches its trace (and its batched trace under
        # vmap), so the many programs that call the kinematics trace MJX once per process.
        def kinematics(q):
            data = mjx.kinematics(self.mjx_model, self._mjx_data.replace(qpos=q))
            return ArmKinematics(origins=data.xpos[self._body_ids], joint_axes=data.xaxis,
                                 joint_anchors=data.xanchor)
        return jax.jit(kinematics)

    def fk(self, q: jax.Array) -> jax.Array:
        """Joint-frame origins at ``q``: shape (n+1, 3), base first, end effector last."""
        return self.kinematics(q).origins

    def link_capsules(self, origins: jax.Array) -> Capsules:
        """The link capsules for frame origins from ``fk``."""
        return Capsules(p0=origins[:-1], p1=origins[1:], radius=self.link_radii)

    def point_jacobian(self, kin: ArmKinematics, point: jax.Array, link: jax.Array) -> jax.Array:
        """Positional Jacobian (3, n) of a point rigidly attached to link ``link``.

        Link ``l`` (0-based) is moved by joints ``0..l``; for a revolute joint j the
        column is ``axis_j x (point - anchor_j)``.
        """
        cols = jnp.cross(kin.joint_axes, point[None, :] - kin.joint_anchors)  # (n, 3)
        moves = jnp.arange(self.num_joints) <= link
        return jnp.where(moves[:, None], cols, 0.0).T

    def ee_jacobian(self, kin: ArmKinematics) -> jax.Array:
        """Positional Jacobian (3, n) of the end effector."""
        return self.point_jacobian(kin, kin.ee_pos, self.num_joints - 1)

    def clip_to_limits(self, q: jax.Array) -> jax.Array:
        return jnp.clip(q, self.joint_lower, self.joint_upper)


_ROBOTS = {"citrus_arm": CITRUS_ARM_SPEC, "ur10": UR10_SPEC}
_CACHE: dict[str, Robot] = {}


def get_robot(name: str) -> Robot:
    """Returns the arm called ``name`` (``citrus_arm`` or ``ur10``)."""
    if name not in _ROBOTS:
        raise ConfigError(f"robot must be one of {tuple(_ROBOTS)}, got {name!r}")
    if name not in _CACHE:
        _CACHE[name] = Robot(_ROBOTS[name])
    return _CACHE[name]


def citrus_arm() -> Robot:
    """Paper A's 6-joint citrus-picking arm (Table 1)."""
    return get_robot("citrus_arm")


def ur10() -> Robot:
    """The UR10 of paper B, from Universal Robots' D-H table."""
    return get_robot("ur10")
