"""`fem view` of a 2-D run: the map, the outflow, and the heaps as 3-D surfaces that fill their panels,
coloured by R with one shared colour bar (checked on the rendered pixels)."""
from __future__ import annotations

import numpy as np
import pytest

from in_process import run_fem

SCENE = """
[model]
theta_n = 0.5
[table]
shape = "disc"
size = [20.0]
cell_size = 2.0
[heap]
h0 = "theta_max * delta"
[output]
times = [1.0, 3.0, 6.0, 10.0]
"""


@pytest.fixture(scope="module")
def cone_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("table_view")
    (folder / "cone.toml").write_text(SCENE)
    proc = run_fem("run", str(folder / "cone.toml"), "--out", str(folder / "run"), "--quiet")
    assert proc.returncode == 0, proc.stderr
    return folder / "run"


def test_the_heaps_fill_their_panels_with_one_colour_bar(cone_run):
    from fem.core.output import pyplot
    from fem.table import view

    plt = pyplot()
    fig, frames, _ = view.figure(cone_run)
    try:
        fig.canvas.draw()
        rgba = np.asarray(fig.canvas.buffer_rgba())
        height = rgba.shape[0]
        surfaces = [ax for ax in fig.axes if ax.name == "3d"]
        assert len(surfaces) == len(frames.times) == 4
        for ax in surfaces:
            box = ax.get_window_extent()
            x0, x1 = int(box.x0), int(box.x1)
            y0, y1 = height - int(box.y1), height - int(box.y0)           # pixel rows from the top
            panel = rgba[y0:y1, x0:x1, :3].astype(float)
            drawn = np.argwhere(np.any(panel < 240, axis=2))               # not the white background
            width = drawn[:, 1].max() - drawn[:, 1].min() + 1
            tall = drawn[:, 0].max() - drawn[:, 0].min() + 1
            assert width >= 0.75 * (x1 - x0), (width, x1 - x0)             # a thumbnail fills ~40%
            assert tall >= 0.45 * (y1 - y0), (tall, y1 - y0)
        bars = [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]
        assert len(bars) == 2                                              # the map's and the heaps'
        Rmax = max(float(np.max(R)) for R in frames.R)
        assert any(np.isclose(bar.get_ylim()[1], Rmax) for bar in bars)
    finally:
        plt.close(fig)


def test_fem_view_writes_the_picture_and_an_animation(cone_run, tmp_path):
    import matplotlib.image
    from PIL import Image

    proc = run_fem("view", str(cone_run), "--png", str(tmp_path / "v.png"), "--animate", str(tmp_path / "a.gif"))
    assert proc.returncode == 0, proc.stderr
    img = matplotlib.image.imread(tmp_path / "v.png")
    assert img.shape[0] > 500 and np.std(img[..., :3]) > 0.05
    with Image.open(tmp_path / "a.gif") as gif:
        assert gif.n_frames == 4


def _has_pyvista() -> bool:
    import importlib.util

    return importlib.util.find_spec("pyvista") is not None


@pytest.mark.slow
@pytest.mark.skipif(not _has_pyvista(), reason="pyvista is not installed (./dev install-pyvista)")
def test_the_heaps_rendered_with_pyvista(cone_run, tmp_path):
    """One picture per output time (h warped, R as colour, one scale) and an animation over them."""
    from PIL import Image

    proc = run_fem("view", str(cone_run), "--png", str(tmp_path / "v.png"), "--heaps", str(tmp_path / "heaps"))
    assert proc.returncode == 0, proc.stderr
    pictures = sorted((tmp_path / "heaps").glob("heap_*.png"))
    assert len(pictures) == 4
    first, last = (np.asarray(Image.open(p).convert("RGB"), float) for p in (pictures[0], pictures[-1]))
    drawn = np.any(first < 235, axis=2)                     # the heap, its labels and its colour bar
    assert 0.1 < drawn.mean() < 0.9                          # a surface, not a blank or a filled window
    assert np.abs(first - last).mean() > 1.0                 # the layer drains: the colours change
    with Image.open(tmp_path / "heaps" / "heaps.gif") as gif:
        assert gif.n_frames == 4


def test_heaps_without_pyvista_or_of_a_1d_run_is_one_error_line(tmp_path, monkeypatch):
    import sys

    from conftest import OPEN_CELL
    from fem.core.errors import SceneError
    from fem.table import view_heaps

    monkeypatch.setitem(sys.modules, "pyvista", None)      # as if it were not installed
    with pytest.raises(SceneError, match=r"\./dev install-pyvista"):
        view_heaps._pyvista()
    one_d = tmp_path / "one_d"
    assert run_fem("run", str(OPEN_CELL), "--quiet", "--out", str(one_d), "--set", "mesh.cells=40",
                   "--set", 'output.times=["0.5*t1"]').returncode == 0
    proc = run_fem("view", str(one_d), "--heaps")
    assert proc.returncode == 2 and "2-D run" in proc.stderr and "Traceback" not in proc.stderr
