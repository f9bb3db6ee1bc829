"""Pictures of a planned path: MuJoCo's renderer where a GL back end exists, else matplotlib 3-D.

``render_path(robot, scene, path, out_dir)`` writes PNG frames of the arm moving along a
joint-space path through the scene, and an animation (MP4 when ``ffmpeg`` is on the
PATH, else an animated GIF through Pillow). The MuJoCo back end builds one MJCF of the
arm plus the scene's obstacles (``scene_mjcf``) and renders it off-screen; it needs a GL
platform (``MUJOCO_GL=egl`` on a GPU machine, ``osmesa`` or ``egl`` through Mesa on a
CPU). Without one, ``backend="auto"`` falls back to matplotlib's 3-D drawing
(``plotting.plot_scene``), which needs no GL at all.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

from mjx_picker import scenes as scenes_lib
from mjx_picker.robots import Robot

BACKENDS = ("auto", "mujoco", "matplotlib")
_RGBA = {scenes_lib.KIND_FRUIT: "1 0.55 0.15 1", scenes_lib.KIND_INSULATOR: "0.23 0.48 0.84 1",
         scenes_lib.KIND_CLAMP: "0.67 0.2 0.2 1", scenes_lib.KIND_LEAF: "0.2 0.5 0.2 0.9",
         scenes_lib.KIND_COVER: "0.95 0.8 0.1 0.9"}
_WOOD = "0.45 0.3 0.16 1"


def _f(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.atleast_1d(v))


def scene_mjcf(robot: Robot, scene: scenes_lib.Scene) -> str:
    """The arm's MJCF with the scene's obstacles, the ground and the target added (one scene)."""
    ob = scene.obstacles
    geoms = [f'    <geom type="plane" size="3 3 0.01" pos="0 0 {float(ob.ground_z):.6g}" rgba="0.35 0.45 0.3 1"/>',
             f'    <geom type="sphere" size="{max(float(scene.target_radius), 0.015):.6g}" pos="{_f(scene.target)}" '
             f'rgba="0.17 0.63 0.17 0.8"/>',
             '    <light pos="0.5 -1.5 3" dir="0 0.4 -1" diffuse="0.8 0.8 0.8"/>']
    for i in np.flatnonzero(np.asarray(ob.capsule_mask)):
        rgba = _RGBA.get(int(scene.capsule_kind[i]), _WOOD)
        geoms.append(f'    <geom type="capsule" fromto="{_f(ob.capsule_p0[i])} {_f(ob.capsule_p1[i])}" '
                     f'size="{float(ob.capsule_radius[i]):.6g}" rgba="{rgba}"/>')
    for i in np.flatnonzero(np.asarray(ob.sphere_mask)):
        rgba = _RGBA.get(int(scene.sphere_kind[i]), "1 0.55 0.15 1")
        geoms.append(f'    <geom type="sphere" pos="{_f(ob.sphere_center[i])}" size="{float(ob.sphere_radius[i]):.6g}" '
                     f'rgba="{rgba}"/>')
    xml = robot.mjcf
    head = ('  <visual><global offwidth="1280" offheight="960"/>'
            '<headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6"/></visual>\n'
            '  <asset><texture type="skybox" builtin="gradient" rgb1="0.75 0.85 1" rgb2="1 1 1" width="64" '
            'height="64"/></asset>\n  <worldbody>')
    return xml.replace("  <worldbody>", head + "\n" + "\n".join(geoms), 1)


def _frames_mujoco(robot, scene, path, width, height) -> list[np.ndarray]:
    import mujoco

    model = mujoco.MjModel.from_xml_string(scene_mjcf(robot, scene))
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, height, width)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = (0.55, 0.0, 0.75)
    camera.distance, camera.azimuth, camera.elevation = 3.2, -90.0, -15.0
    frames = []
    try:
        for q in path:
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            renderer.update_scene(data, camera=camera)
            frames.append(renderer.render().copy())
    finally:
        renderer.close()
    return frames


def _frames_matplotlib(robot, scene, path, width, height) -> list[np.ndarray]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjx_picker.plotting import plot_scene

    ee = np.asarray([np.asarray(robot.fk(q))[-1] for q in path])
    frames = []
    for i, q in enumerate(path):
        fig = plt.figure(figsize=(width / 100, height / 100), dpi=100)
        ax = fig.add_subplot(projection="3d")
        plot_scene(scene, robot, q=q, path=ee[:i + 1], ax=ax)
        fig.canvas.draw()
        frames.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
        plt.close(fig)
    return frames


def mujoco_available() -> bool:
    """Whether MuJoCo can open an off-screen GL context here.

    Without a display and without ``MUJOCO_GL`` set, EGL is tried (GPU drivers or Mesa).
    """
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"
    try:
        import mujoco
        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
        mujoco.Renderer(model, 8, 8).close()
        return True
    except Exception:  # noqa: BLE001 - any GL failure means "not here"
        return False


def render_path(robot: Robot, scene: scenes_lib.Scene, path, out_dir: str | os.PathLike, *,
                backend: str = "auto", width: int = 640, height: int = 480, max_frames: int = 40,
                animation: bool = True, fps: int = 10) -> dict:
    """Renders the arm along ``path`` ((T, n) joint angles) in ``scene``.

    Returns ``{"backend", "frames": [png paths], "animation": path or None}``.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    path = np.asarray(path, np.float64).reshape(-1, robot.num_joints)
    if len(path) == 0:
        raise ValueError("path is empty")
    if len(path) > max_frames:
        path = path[np.unique(np.linspace(0, len(path) - 1, max_frames).round().astype(int))]
    scene = _host(scene)
    used = backend
    if backend != "matplotlib" and not mujoco_available():
        if backend == "mujoco":
            raise RuntimeError("MuJoCo cannot open a GL context here (set MUJOCO_GL=egl or osmesa); "
                               "use backend='matplotlib' or 'auto'")
        used = "matplotlib"
    elif backend == "auto":
        used = "mujoco"
    frames = (_frames_mujoco if used == "mujoco" else _frames_matplotlib)(robot, scene, path, width, height)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    from PIL import Image

    files = []
    for i, frame in enumerate(frames):
        f = out / f"frame_{i:03d}.png"
        Image.fromarray(frame).save(f)
        files.append(str(f))
    anim = None
    if animation:
        anim = _animate(files, frames, out, fps)
    return {"backend": used, "frames": files, "animation": anim}


def _animate(files, frames, out: Path, fps: int) -> str:
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg:
        target = out / "path.mp4"
        cmd = [ffmpeg, "-y", "-loglevel", "error", "-framerate", str(fps), "-i", str(out / "frame_%03d.png"),
               "-pix_fmt", "yuv420p", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", str(target)]
        if subprocess.run(cmd, check=False).returncode == 0:
            return str(target)
    from PIL import Image

    target = out / "path.gif"
    images = [Image.fromarray(f) for f in frames]
    images[0].save(target, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return str(target)


def _host(scene):
    import jax
    return jax.tree.map(np.asarray, scene)
