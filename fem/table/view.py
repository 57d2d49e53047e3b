"""`fem view DIR` for a 2-D run: the heap and its rolling layer, from fields.h5 and outflow.csv.

Top left, a map of R over the table at the output time of the thickest layer, with contours
of h; top right, the outflow rate of every open side against time; below, the heap h(x, y) as
a 3-D surface at each output time (up to six, three a row), coloured by R with one colour bar.  With `animate`, the map of R with the
contours of h over the output times.  DOLFINx is not imported.
"""
from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fem.core import output as io
from fem.core.errors import SceneError

MAX_SURFACES = 6


@dataclass
class Frames:
    x: np.ndarray                 # (vertices, 2)
    triangles: np.ndarray         # (triangles, 3)
    times: list
    h: list                       # at the vertices
    R: list                       # on the triangles


def is_table_run(folder: Path) -> bool:
    s = Path(folder) / "summary.json"
    if not s.is_file():
        return False
    try:
        return json.loads(s.read_text()).get("dimension") == 2
    except (OSError, ValueError):
        return False


def read_frames(folder: Path) -> Frames:
    """The frames of a 2-D run's fields.xdmf (fem.core.fields.read_xdmf)."""
    from fem.core.fields import read_xdmf

    path = Path(folder) / "fields.h5"
    if not path.is_file():
        raise SceneError(f"{folder} has no fields.h5 (was output.fields false?)")
    try:
        data = read_xdmf(Path(folder) / "fields.xdmf", names=("h", "R"))       # not |∇h| and Q(R)s
    except (OSError, KeyError, ValueError, AttributeError) as exc:
        raise SceneError(f"{path}: not a readable 2-D field file ({exc})") from None
    return Frames(data.geometry[:, :2], data.topology, data.times, data.values.get("h", []), data.values.get("R", []))


def read_outflow(folder: Path) -> tuple[np.ndarray, dict]:
    """Times and the outflow rate of every open side (the derivative of the cumulative record)."""
    path = Path(folder) / "outflow.csv"
    with open(path) as fh:
        rows = list(csv.reader(fh))
    names = [c.removeprefix("outflow_") for c in rows[0][1:]]
    data = np.array(rows[1:], dtype=float).reshape(-1, len(rows[0]))
    t = data[:, 0]
    rates = {}
    for k, n in enumerate(names):
        q = data[:, k + 1]
        rates[n] = np.gradient(q, t) if len(t) > 1 else np.zeros_like(q)
    return t, rates


def render(folder: Path, png: Path | None = None, animate: Path | None = None, fps: float = 5.0) -> Path:
    """Draw the 2-D run in `folder` into png (default folder/view.png)."""
    folder = Path(folder)
    plt = io.pyplot()
    fig, fr, tri = figure(folder)
    png = Path(png) if png is not None else folder / "view.png"
    try:
        fig.savefig(png)
    except (OSError, ValueError) as exc:
        raise SceneError(f"cannot write {png}: {getattr(exc, 'strerror', None) or exc}") from None
    finally:
        plt.close(fig)
    if animate is not None:
        write_animation(fr, tri, Path(animate), fps)
    return png


def figure(folder: Path):
    """(the matplotlib figure of a 2-D run, its frames, their triangulation)."""
    fr = read_frames(folder)
    plt = io.pyplot()
    import matplotlib.tri as mtri

    tri = mtri.Triangulation(fr.x[:, 0], fr.x[:, 1], fr.triangles)
    k_show = np.unique(np.linspace(0, len(fr.times) - 1, min(MAX_SURFACES, len(fr.times))).round().astype(int))
    rows = 1 + (len(k_show) + 2) // 3                # the map and the outflow, then the surfaces, three a row
    fig = plt.figure(figsize=(15, 5.5 + 4.2 * (rows - 1)), dpi=90, layout="constrained")
    grid = fig.add_gridspec(rows, 3, height_ratios=[1.3] + [1.0] * (rows - 1))
    top = grid[0, :].subgridspec(1, 2, width_ratios=[1.0, 1.2])
    ax_map = fig.add_subplot(top[0, 0])
    busiest = int(np.argmax([float(np.max(R, initial=0.0)) for R in fr.R]))   # the frame of the thickest layer
    _draw_map(fig, ax_map, tri, fr, busiest)
    summary = json.loads((folder / "summary.json").read_text())
    steady = bool(summary["table"].get("steady"))        # a steady solve: its time is pseudo-time
    ax_q = fig.add_subplot(top[0, 1])
    t, rates = read_outflow(folder)
    for name, q in rates.items():
        ax_q.plot(t, q, label=name)
    ax_q.set_xlabel("pseudo-time τ (a steady solve: not time)" if steady else "t [1/Γ]")
    ax_q.set_ylabel("outflow rate ∮ Q(R) s·n [d²Γ]")
    ax_q.set_title("outflow through each open side, settling to the equilibrium" if steady
                   else "outflow through each open side")
    if rates:
        ax_q.legend()
    hmax = max(float(np.max(h)) for h in fr.h) or 1.0
    Rmax = max(float(np.max(R)) for R in fr.R) or 1.0
    import matplotlib.cm as cm
    from matplotlib.colors import Normalize

    span = max(float(np.ptp(fr.x[:, 0])), float(np.ptp(fr.x[:, 1])), 1e-300)
    # the heap at its true slope, raised to a third of the table's width where it is flatter
    height = min(max(hmax / span, 1.0 / 3.0), 1.0)
    surfaces = []
    for col, k in enumerate(k_show):
        ax = fig.add_subplot(grid[1 + col // 3, col % 3], projection="3d")
        colours = cm.viridis(np.clip(fr.R[k] / Rmax, 0, 1))
        surf = ax.plot_trisurf(tri, fr.h[k], linewidth=0.0, antialiased=False, shade=False)
        surf.set_facecolor(colours)
        ax.set_zlim(0, hmax)
        ax.set_box_aspect((np.ptp(fr.x[:, 0]) / span, np.ptp(fr.x[:, 1]) / span, height), zoom=1.6)
        ax.view_init(elev=28, azim=-60)
        ax.set_title(f"t = {fr.times[k]:.4g}", fontsize=10, y=0.92)
        ax.set_axis_off()
        surfaces.append(ax)
    bar = cm.ScalarMappable(norm=Normalize(0.0, Rmax), cmap="viridis")
    fig.colorbar(bar, ax=surfaces, label="R [d] (the colour of the heaps h)", shrink=0.8, pad=0.01)
    balance = "outflow / source − 1 at the equilibrium" if steady else "mass balance"
    fig.suptitle(f"{summary.get('scene', folder.name)}: {summary['table']['triangles']} triangles, "
                 f"{balance} {summary['mass_balance']:.1e}   (below: the heap h at the output times, coloured by R)")
    return fig, fr, tri


def _draw_map(fig, ax, tri, fr: Frames, k: int) -> None:
    Rmax = max(float(np.max(R)) for R in fr.R) or 1.0
    pc = ax.tripcolor(tri, facecolors=fr.R[k], cmap="viridis", vmin=0.0, vmax=Rmax)
    hmax = max(float(np.max(h)) for h in fr.h) or 1.0
    ax.tricontour(tri, fr.h[k], levels=np.linspace(0, hmax, 12)[1:], colors="w", linewidths=0.6)
    ax.set_aspect("equal")
    ax.set_xlabel("x [d]")
    ax.set_ylabel("y [d]")
    ax.set_title(f"R at t = {fr.times[k]:.4g}, contours of h")
    fig.colorbar(pc, ax=ax, label="R [d]", shrink=0.8)


def write_animation(fr: Frames, tri, path: Path, fps: float) -> Path:
    if path.suffix.lower() != ".gif":
        raise SceneError(f"--animate of a 2-D run writes a .gif, got {str(path)!r}")
    from matplotlib import animation

    plt = io.pyplot()
    fig, ax = plt.subplots(figsize=(7, 6), dpi=80)
    writer = animation.PillowWriter(fps=fps)
    try:
        with writer.saving(fig, str(path), dpi=80):
            for k in range(len(fr.times)):
                fig.clear()
                ax = fig.add_subplot(1, 1, 1)
                _draw_map(fig, ax, tri, fr, k)
                writer.grab_frame()
    except OSError as exc:
        raise SceneError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
    return path
