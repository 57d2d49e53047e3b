"""`fem view DIR`: the avalanche of a run folder drawn with matplotlib, off-screen (Agg).

Left: R(x, t) from the space–time record spacetime.h5 (fem.open_cell.spacetime), x across in d,
t up in 1/Γ, one band per recorded row.  Right: R(x) and h̃(x) at the output times, from
fields.xdmf.  A folder without spacetime.h5 (older runs, or output.spacetime_rows = 0)
falls back to the output frames, and the picture's title and a warning say so.  With
`animate`, also an animation of R(x, t) and h̃(x, t) over the rows (.gif, or .mp4 with
ffmpeg).  Lengths are in d and times in 1/Γ, as in the scene.  DOLFINx is not imported.
"""
from __future__ import annotations

import logging
import math
import os
import subprocess
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fem.core import output as io
from fem.open_cell import spacetime
from fem.core.errors import SceneError
from fem.core.fields import read_fields

log = logging.getLogger(__name__)

CMAP = "viridis"
FIGSIZE, DPI = (14.0, 6.5), 100           # view.png: 1400 × 650 pixels
MAX_FRAMES = 200                          # of an animation (rows are subsampled)
PROFILE_ROWS = 6                          # profiles drawn from the record when there are no frames
LABELS = {"x": "x [d]", "t": "t [1/Γ]", "R": "R [d]", "h_tilde": "h̃ [d]"}


@dataclass
class View:
    """What `render` drew: the figure (closed, still readable), its axes and the files."""

    png: Path
    figure: object
    spacetime_axes: object
    profile_axes: tuple                   # (R, h̃)
    source: str                           # "spacetime.h5", or "fields.xdmf" (the fallback)
    animation: Path | None = None


def render(folder: Path, png: Path | None = None, window: bool = False, animate: Path | None = None,
           fps: float = 20.0) -> View:
    """Draw FOLDER into png (default FOLDER/view.png); a bad folder or file is a SceneError."""
    folder = Path(folder)
    if animate is not None:
        _check_animation(Path(animate), fps)
    record, frames = _load(folder)
    source = spacetime.NAME
    if record is None:
        source = "fields.xdmf"
        log.warning("%s has no %s (a run before it existed, or output.spacetime_rows = 0): R(x, t) is drawn "
                    "from the %d output frames only", folder, spacetime.NAME, len(frames["times"]))
        record = _record_from_frames(frames)
    elif frames is None:
        log.warning("%s has no output frames (fields.xdmf): the profiles are rows of %s", folder, spacetime.NAME)
    png = Path(png) if png is not None else folder / "view.png"
    plt = _pyplot(window)
    fig = plt.figure(figsize=FIGSIZE, dpi=DPI, layout="constrained")
    grid = fig.add_gridspec(2, 2, width_ratios=[1.15, 1.0])
    ax_st = fig.add_subplot(grid[:, 0])
    ax_R = fig.add_subplot(grid[0, 1])
    ax_h = fig.add_subplot(grid[1, 1], sharex=ax_R)
    _draw_spacetime(fig, ax_st, record, source, len(frames["times"]) if frames else 0)
    _draw_profiles(ax_R, ax_h, record, frames)
    fig.suptitle(_heading(folder, record))
    view = View(png, fig, ax_st, (ax_R, ax_h), source)
    try:
        import matplotlib

        with matplotlib.rc_context({"savefig.bbox": "standard"}):   # pixel_box relies on the full canvas
            fig.savefig(png, dpi=DPI)
    except (OSError, ValueError) as exc:        # ValueError: a file type matplotlib cannot write
        plt.close(fig)
        raise SceneError(f"cannot write {png}: {getattr(exc, 'strerror', None) or exc}") from None
    if window:
        _show(plt, png)
    plt.close(fig)
    if animate is not None:
        view.animation = write_animation(record, Path(animate), fps)
    return view


def pixel_box(figure, ax) -> tuple[int, int, int, int]:
    """(top, bottom, left, right): the rows and columns of ax's data area in the saved PNG,
    indexed as the image array (row 0 at the top)."""
    box, height = ax.get_window_extent(), figure.bbox.height
    return (int(round(height - box.y1)), int(round(height - box.y0)), int(round(box.x0)), int(round(box.x1)))


# -- input ----------------------------------------------------------------------------------
def _load(folder: Path) -> tuple[spacetime.SpaceTime | None, dict | None]:
    """(the space–time record or None, the output frames or None); at least one of them."""
    if not folder.is_dir():
        raise SceneError(f"run folder {str(folder)!r} does not exist")
    record = frames = None
    try:
        record = spacetime.read(folder)
    except FileNotFoundError:
        pass
    except (OSError, KeyError, ValueError, TypeError, IndexError) as exc:
        raise SceneError(f"cannot read {folder / spacetime.NAME}: {exc}") from None
    try:
        frames = read_fields(folder)
    except FileNotFoundError:
        pass
    except (OSError, KeyError, ValueError, AttributeError, IndexError, ET.ParseError) as exc:
        raise SceneError(f"cannot read {folder / 'fields.xdmf'}: {exc}") from None
    if frames is not None and not frames.get("times"):
        frames = None                     # a run stopped before its first output time
    if record is None and frames is None:
        raise SceneError(f"{str(folder)!r} holds neither {spacetime.NAME} nor output frames (fields.xdmf); "
                         "is it the output folder of `fem run`?")
    return record, frames


def _record_from_frames(frames: dict) -> spacetime.SpaceTime:
    """The fallback: one row per output frame, the means of each output sub-cell."""
    x = frames["x"]
    return spacetime.SpaceTime(np.asarray(frames["times"], dtype=float), np.append(x[:, 0], x[-1, 1]),
                               np.stack([v.mean(axis=1) for v in frames["R"]]),
                               np.stack([v.mean(axis=1) for v in frames["h_tilde"]]))


def _heading(folder: Path, record: spacetime.SpaceTime) -> str:
    a = record.attrs
    if not a:
        return str(folder)
    return f"{folder}: scene {a.get('scene', '?')}, {a.get('scheme', '?')}, {a.get('cells', '?')} cells" + \
        ("" if a.get("complete", True) else f", incomplete (stopped at t = {record.t[-1]:.6g})")


# -- drawing ---------------------------------------------------------------------------------
def time_edges(t: np.ndarray) -> np.ndarray:
    """Band edges of the rows: half-way between neighbouring rows, the first and last rows
    ending at their own times (a single row gets a band of height 1)."""
    t = np.asarray(t, dtype=float)
    if len(t) == 1:
        return np.array([t[0] - 0.5, t[0] + 0.5])
    return np.concatenate([[t[0]], 0.5 * (t[1:] + t[:-1]), [t[-1]]])


def color_limits(values: np.ndarray) -> tuple[float, float]:
    """0 to the largest value (the colormap's lowest colour is R = 0)."""
    top = float(np.max(values))
    return 0.0, top if top > 0 else 1.0


def _draw_spacetime(fig, ax, record: spacetime.SpaceTime, source: str, nframes: int) -> None:
    vmin, vmax = color_limits(record.R)
    quads = ax.pcolormesh(record.x_edges, time_edges(record.t), record.R, cmap=CMAP, vmin=vmin, vmax=vmax,
                          shading="flat")
    fig.colorbar(quads, ax=ax, label=LABELS["R"])
    ax.set_xlabel(LABELS["x"])
    ax.set_ylabel(LABELS["t"])
    rows, cols = record.R.shape
    if source == spacetime.NAME:
        ax.set_title(f"R(x, t): {spacetime.NAME}, {rows} rows × {cols} columns")
    else:
        ax.set_title(f"R(x, t) from the {nframes} output frames only: no {spacetime.NAME} in this folder",
                     color="firebrick")


def _draw_profiles(ax_R, ax_h, record: spacetime.SpaceTime, frames: dict | None) -> None:
    import matplotlib

    cmap = matplotlib.colormaps[CMAP]
    if frames is not None:
        times = frames["times"]
        colors = cmap(np.linspace(0.0, 0.9, len(times)))
        x = frames["x"].ravel()           # the sub-cells' two ends: jumps between cells stay visible
        for k, t in enumerate(times):
            ax_R.plot(x, frames["R"][k].ravel(), color=colors[k], lw=1.2, label=f"{t:.4g}")
            ax_h.plot(x, frames["h_tilde"][k].ravel(), color=colors[k], lw=1.2)
        where = "at the output times (fields.xdmf)"
    else:
        rows = np.unique(np.linspace(0, len(record.t) - 1, min(PROFILE_ROWS, len(record.t))).round().astype(int))
        colors = cmap(np.linspace(0.0, 0.9, len(rows)))
        for c, k in zip(colors, rows):
            ax_R.stairs(record.R[k], record.x_edges, color=c, lw=1.2, label=f"{record.t[k]:.4g}")
            ax_h.stairs(record.h_tilde[k], record.x_edges, color=c, lw=1.2)
        where = f"cell means, rows of {spacetime.NAME} (no fields.xdmf)"
    ax_R.set_title(f"R(x) {where}")
    ax_h.set_title(f"h̃(x) {where}")
    ax_R.set_ylabel(LABELS["R"])
    ax_h.set_ylabel(LABELS["h_tilde"])
    ax_h.set_xlabel(LABELS["x"])
    ax_R.tick_params(labelbottom=False)
    ax_R.legend(title=LABELS["t"], fontsize=7, title_fontsize=8, ncol=2 if len(colors) > 6 else 1)


def _display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _pyplot(window: bool):
    if window and _display():
        import matplotlib.pyplot as plt   # matplotlib's own choice: an interactive backend where one works

        return plt
    return io.pyplot()


def _show(plt, png: Path) -> None:
    if not _display():
        log.warning("--window: there is no display (DISPLAY is not set); wrote %s only", png)
    elif plt.get_backend().lower() in ("agg", "pdf", "ps", "svg", "pgf", "cairo", "template"):
        log.warning("--window: matplotlib has no interactive backend here (e.g. install python3-tk); "
                    "wrote %s only", png)
    else:
        plt.show()


# -- animation -------------------------------------------------------------------------------
def _check_animation(path: Path, fps: float) -> None:
    """Refuse what cannot be written before anything is drawn."""
    if not (math.isfinite(fps) and 0 < fps <= 100):
        raise SceneError(f"--fps must lie in (0, 100], got {fps:g}")
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise SceneError(f"--animate writes a .gif or an .mp4 file, got {str(path)!r}")
    if suffix == ".mp4":
        from matplotlib import animation

        if not animation.writers.is_available("ffmpeg"):
            raise SceneError(f"--animate {path}: an .mp4 needs ffmpeg, which is not installed "
                             "(apt-get install ffmpeg); write a .gif instead")


def frame_rows(rows: int, max_frames: int = MAX_FRAMES) -> np.ndarray:
    """The rows an animation shows: all of them, or max_frames evenly spaced, first and last included."""
    return np.unique(np.linspace(0, rows - 1, min(rows, max_frames)).round().astype(int))


def write_animation(record: spacetime.SpaceTime, path: Path, fps: float = 20.0) -> Path:
    """R(x) and h̃(x) over the rows of the record (at most MAX_FRAMES frames), as .gif or .mp4."""
    _check_animation(path, fps)
    from matplotlib import animation

    plt = io.pyplot()
    rows = frame_rows(len(record.t))
    # a fixed layout (no layout engine) and one draw per frame: a frame costs tens of milliseconds
    fig, (ax_R, ax_h) = plt.subplots(2, 1, figsize=(8.0, 6.0), dpi=80, sharex=True)
    fig.subplots_adjust(left=0.1, right=0.97, bottom=0.09, top=0.92, hspace=0.08)
    steps = {}
    for ax, name in ((ax_R, "R"), (ax_h, "h_tilde")):
        values = getattr(record, name)
        steps[name] = ax.stairs(values[rows[0]], record.x_edges, color="tab:blue", lw=1.5)
        lo, hi = min(0.0, float(values.min())), float(values.max())
        ax.set_ylim(lo, hi + 0.05 * (hi - lo) if hi > lo else lo + 1.0)
        ax.set_xlim(record.x_edges[0], record.x_edges[-1])
        ax.set_ylabel(LABELS[name])
    ax_h.set_xlabel(LABELS["x"])
    title = fig.suptitle("")
    writer = animation.PillowWriter(fps=fps) if path.suffix.lower() == ".gif" else animation.FFMpegWriter(fps=fps)
    try:
        with writer.saving(fig, str(path), dpi=80):
            for k in rows:
                steps["R"].set_data(record.R[k])
                steps["h_tilde"].set_data(record.h_tilde[k])
                title.set_text(f"t = {record.t[k]:.5g} [1/Γ]   (row {k + 1} of {len(record.t)})")
                writer.grab_frame()
    except (OSError, subprocess.CalledProcessError) as exc:     # the latter: ffmpeg failed
        raise SceneError(f"cannot write {path}: {getattr(exc, 'strerror', None) or exc}") from None
    finally:
        plt.close(fig)
    return path
