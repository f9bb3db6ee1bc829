import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from conftest import batch_reset, compiled  # noqa: E402

from mjx_picker.plotting import plot_scene  # noqa: E402


def test_plot_scene_writes_a_png(tmp_path):
    env, _, _ = compiled("citrus_a")
    scene = jax.tree.map(lambda x: x[0], batch_reset("citrus_a").info["scene"])
    ax = plot_scene(scene, env.robot, path=[[0, 0, 1], [0.3, 0, 0.9]], title="citrus_a")
    out = tmp_path / "scene.png"
    ax.figure.savefig(out)
    plt.close(ax.figure)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
