"""`fem view DIR --heaps`: the heap of a 2-D run as a 3-D surface, rendered with pyvista (VTK).

The plotting path of DOLFINx's own demos: a VTK unstructured grid of the triangles (here read from
fields.h5, so DOLFINx is not imported), h warped into the third dimension and R as the colour of
each triangle, one colour scale 0…max R over the run.  Off-screen (EGL where there is no display):
one picture per output time, `heap_K.png`, and an animation over them, `heaps.gif`.

pyvista is optional (PyPI, with its VTK wheel; `./dev install-pyvista`): without it `--heaps` stops
with one error line.  The maps and the curves of `fem view` stay matplotlib's (fem.table.view).

VTK's wheel does not render in a process that has imported DOLFINx (its OpenGL renderer aborts with
std::bad_alloc, seen with DOLFINx 0.5.2): such a process renders in a fresh interpreter of its own.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from fem.core.errors import SceneError

WINDOW = (960, 720)


def _pyvista():
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")   # no X server: EGL
    try:
        import pyvista
    except ImportError:
        raise SceneError("fem view --heaps renders with pyvista, which is not installed here: run "
                         "`./dev install-pyvista` (or `.venv/bin/pip install pyvista`)") from None
    pyvista.OFF_SCREEN = True
    return pyvista


def grid(pyvista, geometry: np.ndarray, triangles: np.ndarray):
    """A VTK unstructured grid of the triangles (points in the plane z = 0)."""
    points = np.zeros((len(geometry), 3))
    points[:, :2] = geometry[:, :2]
    cells = np.hstack([np.full((len(triangles), 1), 3), triangles]).astype(np.int64).ravel()
    return pyvista.UnstructuredGrid(cells, np.full(len(triangles), pyvista.CellType.TRIANGLE, np.uint8), points)


def render_heaps(folder: Path, out: Path | None = None, fps: float = 2.0) -> list[Path]:
    """heap_K.png for each output time K and heaps.gif in `out` (default folder/heaps)."""
    if "dolfinx" in sys.modules:                   # render where DOLFINx's libraries are not loaded
        proc = subprocess.run([sys.executable, "-m", "fem.table.view_heaps", str(folder), str(out or ""), repr(fps)],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("fem: error: ")]
            raise SceneError(lines[-1].removeprefix("fem: error: ") if lines else
                             f"rendering the heaps failed (exit {proc.returncode}): {proc.stderr.strip()[-300:]}")
        return [Path(p) for p in proc.stdout.split()]
    from PIL import Image

    from fem.table.view import read_frames

    pv = _pyvista()
    folder = Path(folder)
    fr = read_frames(folder)
    if not fr.times:
        raise SceneError(f"{folder} holds no output frame to draw")
    out = Path(out) if out is not None else folder / "heaps"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SceneError(f"cannot write {out}: {exc.strerror or exc}") from None
    base = grid(pv, fr.x, fr.triangles)
    Rmax = max(float(np.max(R)) for R in fr.R) or 1.0
    hmax = max(float(np.max(h)) for h in fr.h) or 1.0
    span = max(float(np.ptp(fr.x[:, 0])), float(np.ptp(fr.x[:, 1])), 1e-300)
    lift = max(1.0, span / (3.0 * hmax))            # flatter heaps raised to a third of the table's width
    paths, images = [], []
    for k, t in enumerate(fr.times):
        mesh = base.copy()
        mesh.point_data["h"] = np.asarray(fr.h[k], float)
        mesh.cell_data["R"] = np.asarray(fr.R[k], float)
        heap = mesh.warp_by_scalar("h", factor=lift)
        plotter = pv.Plotter(off_screen=True, window_size=WINDOW)
        plotter.set_background("white")
        plotter.add_mesh(heap, scalars="R", preference="cell", cmap="viridis", clim=(0.0, Rmax),
                         scalar_bar_args={"title": "R [d]", "color": "black", "vertical": True})
        plotter.add_text(f"{folder.name}: h at t = {t:.4g} (x{lift:.3g} in height), coloured by R",
                         font_size=11, color="black")
        plotter.camera_position = "iso"
        plotter.camera.zoom(1.5)
        path = out / f"heap_{k}.png"
        try:
            image = plotter.screenshot(str(path), return_img=True)
        except (OSError, ValueError) as exc:
            raise SceneError(f"cannot write {path}: {exc}") from None
        finally:
            plotter.close()
        paths.append(path)
        images.append(Image.fromarray(np.asarray(image, np.uint8)))
    gif = out / "heaps.gif"
    images[0].save(gif, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return paths + [gif]


if __name__ == "__main__":            # python -m fem.table.view_heaps FOLDER [OUT [FPS]]: what render_heaps writes
    try:
        args = sys.argv[1:]
        written = render_heaps(Path(args[0]), Path(args[1]) if len(args) > 1 and args[1] else None,
                               float(args[2]) if len(args) > 2 else 2.0)
    except SceneError as exc:
        sys.stderr.write(f"fem: error: {exc}\n")
        raise SystemExit(2)
    print("\n".join(str(p) for p in written))
