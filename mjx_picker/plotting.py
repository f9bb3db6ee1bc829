"""Matplotlib 3-D drawings of scenes, arms and paths (``pip install mjx_picker[plot]``)."""

from __future__ import annotations

import numpy as np

from mjx_picker import scenes as scenes_lib
from mjx_picker.robots import Robot

_KIND_COLOURS = {
    scenes_lib.KIND_TRUNK: "#6b4423", scenes_lib.KIND_BRANCH: "#8b5a2b", scenes_lib.KIND_TWIG: "#a0522d",
    scenes_lib.KIND_FRUIT: "#f28c28", scenes_lib.KIND_POLE: "#777777", scenes_lib.KIND_CROSSARM: "#555555",
    scenes_lib.KIND_INSULATOR: "#3a7bd5", scenes_lib.KIND_LINE: "#222222", scenes_lib.KIND_DROPPER: "#444444",
    scenes_lib.KIND_CLAMP: "#aa3333", scenes_lib.KIND_LEAF: "#2e7d32", scenes_lib.KIND_COVER: "#e6c619",
}


def _pyplot():
    try:
        import matplotlib.pyplot as plt
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ImportError("plotting needs matplotlib: pip install 'mjx_picker[plot]'") from err
    return plt


def _sphere_mesh(center, radius, n=10):
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n), np.linspace(0, np.pi, n // 2 + 1))
    return (center[0] + radius * np.cos(u) * np.sin(v), center[1] + radius * np.sin(u) * np.sin(v),
            center[2] + radius * np.cos(v))


def _capsule(ax, p0, p1, radius, colour, alpha=1.0):
    # A capsule drawn as a thick line; the width follows the radius on screen roughly.
    ax.plot(*np.stack([p0, p1]).T, color=colour, linewidth=max(1.0, 120 * radius), alpha=alpha,
            solid_capstyle="round")


def plot_scene(scene: scenes_lib.Scene, robot: Robot | None = None, q=None, path=None, ax=None,
               title: str | None = None):
    """Draws one (unbatched) scene; optionally the arm at ``q`` and an end-effector path.

    Args:
      scene: a single scene (index a batch first: ``jax.tree.map(lambda x: x[i], batch)``).
      robot: the arm, to draw it at ``q`` (default: the scene's start) and at its goal.
      q: joint configuration to draw the arm at.
      path: (T, 3) end-effector positions to draw as a line.
      ax: a 3-D matplotlib axis; a new figure is made if None.
      title: axis title.

    Returns:
      The matplotlib axis.
    """
    plt = _pyplot()
    if ax is None:
        fig = plt.figure(figsize=(7, 6))
        ax = fig.add_subplot(projection="3d")
    ob = scene.obstacles
    for i in np.flatnonzero(np.asarray(ob.capsule_mask)):
        _capsule(ax, np.asarray(ob.capsule_p0[i]), np.asarray(ob.capsule_p1[i]), float(ob.capsule_radius[i]),
                 _KIND_COLOURS.get(int(scene.capsule_kind[i]), "k"))
    for i in np.flatnonzero(np.asarray(ob.sphere_mask)):
        ax.plot_surface(*_sphere_mesh(np.asarray(ob.sphere_center[i]), float(ob.sphere_radius[i])),
                        color=_KIND_COLOURS.get(int(scene.sphere_kind[i]), "k"), linewidth=0, shade=True)
    target = np.asarray(scene.target)
    ax.plot_surface(*_sphere_mesh(target, float(scene.target_radius)), color="#2ca02c", linewidth=0)
    ax.scatter(*target, color="#2ca02c", s=30, label="target")
    if robot is not None:
        for config, colour, label in ((scene.start_q if q is None else q, "#1f77b4", "arm"),
                                      (scene.goal_q, "#9467bd", "goal pose")):
            origins = np.asarray(robot.fk(config))
            ax.plot(*origins.T, "-o", color=colour, linewidth=3, markersize=3, label=label,
                    alpha=1.0 if label == "arm" else 0.35)
    if path is not None:
        path = np.asarray(path)
        ax.plot(*path.T, color="#d62728", linewidth=2, label="end-effector path")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    lo = np.array([-0.4, -0.8, 0.0])
    hi = np.array([1.6, 0.8, 1.8])
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(hi - lo)
    ax.legend(loc="upper left", fontsize=8)
    if title:
        ax.set_title(title)
    return ax
