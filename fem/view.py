"""`fem view DIR`: the avalanche of a run rendered with pyvista, for users without ParaView.

Left: the space–time picture of R(x, t) (x across, t up), from the XDMF frames.
Right: the profiles R(x) at every output time.  Off-screen to PNG; with
--window also on screen when there is a display.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .fields import read_fields


def plt_colors(n: int) -> list:
    import matplotlib

    return [matplotlib.colormaps["viridis"](v)[:3] for v in np.linspace(0.0, 0.9, max(n, 1))]


def render(folder: Path, png: Path | None = None, window: bool = False) -> Path:
    from .errors import SceneError

    try:
        data = read_fields(folder)
    except FileNotFoundError as exc:
        raise SceneError(str(exc)) from None
    import pyvista as pv

    png = png or Path(folder) / "view.png"
    x = data["x"].reshape(-1)                        # 2 points per output cell
    t = np.asarray(data["times"])
    R = np.stack([r.reshape(-1) for r in data["R"]])  # (ntimes, npoints)
    L, tmax = float(x.max()), float(t.max()) or 1.0
    scale = L / tmax                                 # square picture
    X, T = np.meshgrid(x, t * scale)
    grid = pv.StructuredGrid(X, T, np.zeros_like(X))
    grid.point_data["R"] = R.ravel(order="F")  # VTK orders points x-fastest

    plotter = pv.Plotter(shape=(1, 2), off_screen=not window or not os.environ.get("DISPLAY"),
                         window_size=(1400, 650))
    plotter.subplot(0, 0)
    plotter.add_text("R(x, t): x across, t up", font_size=10)
    plotter.add_mesh(grid, scalars="R", cmap="viridis")
    plotter.view_xy()
    plotter.subplot(0, 1)
    rscale = L / max(float(R.max()), 1e-30) * 0.6     # profiles drawn with a readable aspect
    order = np.argsort(x, kind="stable")
    colors = plt_colors(len(t))
    for k in range(len(t)):
        pts = np.column_stack([x[order], R[k][order] * rscale, np.zeros(len(x))])
        plotter.add_mesh(pv.lines_from_points(pts), color=colors[k], line_width=2)
    plotter.view_xy()
    plotter.add_text(f"R(x) at {len(t)} output times (R stretched x{rscale:.3g})", font_size=10)
    plotter.screenshot(str(png))
    if window and os.environ.get("DISPLAY"):
        plotter.show()
    plotter.close()
    return png
