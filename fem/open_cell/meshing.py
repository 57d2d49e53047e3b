"""Interval meshes: uniform or geometrically graded from the scene, or a file read with meshio."""
from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np

from fem.core.errors import SceneError


def graded_vertices(L: float, cells: int, grading: float = 1.0, refine_at: str = "top") -> np.ndarray:
    """Vertices of [0, L] whose cell sizes grow geometrically by a total factor `grading`.

    The smallest cells sit at x = L ("top"), x = 0 ("bottom") or at both ends ("both").
    """
    if grading == 1.0 or cells == 1:
        return np.linspace(0.0, L, cells + 1)
    if refine_at == "both":
        left = cells // 2
        a = graded_vertices(0.5 * L, left, grading, "bottom") if left else np.array([0.0])
        b = graded_vertices(0.5 * L, cells - left, grading, "top") + 0.5 * L
        return np.concatenate([a, b[1:]])
    r = grading ** (1.0 / (cells - 1))
    sizes = r ** np.arange(cells)          # growing with x: small cells at the bottom
    if refine_at == "top":
        sizes = sizes[::-1]
    x = np.concatenate([[0.0], np.cumsum(sizes)])
    x = x * (L / x[-1])
    x[-1] = L                              # exactly: x[-1]·(L/x[-1]) may round off L
    return x


def read_vertices(path: Path, L: float) -> np.ndarray:
    """Sorted vertex coordinates of a 1-D line mesh file (any format meshio reads)."""
    import meshio

    if not path.is_file():
        raise SceneError(f"mesh file {str(path)!r} does not exist")
    fmt = "gmsh" if path.suffix == ".msh" else None      # .msh is ambiguous to meshio (ansys, gmsh)
    said = io.StringIO()
    try:
        with contextlib.redirect_stderr(said), contextlib.redirect_stdout(said):
            m = meshio.read(path, file_format=fmt)
    except (Exception, SystemExit) as exc:  # meshio raises many types (and may exit) on corrupt files
        reason = " ".join((said.getvalue() or str(exc)).split()) or exc.__class__.__name__
        raise SceneError(f"mesh file {str(path)!r} cannot be read ({reason})") from None
    lines = [c.data for c in m.cells if c.type == "line"]
    if not lines:
        raise SceneError(f"mesh file {str(path)!r} has no line cells")
    cells = np.concatenate(lines)
    pts = np.asarray(m.points, dtype=float)
    if pts.ndim != 2 or np.any(np.abs(pts[:, 1:]) > 0):
        raise SceneError(f"mesh file {str(path)!r} is not a 1-D mesh on the x axis")
    x = pts[:, 0]
    if cells.ndim != 2 or cells.shape[1] != 2 or cells.size == 0 or cells.min() < 0 or cells.max() >= len(x):
        raise SceneError(f"mesh file {str(path)!r} has line cells that name no vertex of the file "
                         f"(indices must lie in 0…{len(x) - 1})")
    if not np.all(np.isfinite(x)):
        raise SceneError(f"mesh file {str(path)!r} has a non-finite vertex coordinate")
    used = np.unique(cells)
    xs = np.sort(x[used])
    if len(xs) != len(cells) + 1 or np.any(np.diff(xs) <= 0):
        raise SceneError(f"mesh file {str(path)!r} is not a connected chain of non-degenerate intervals")
    seg = np.sort(np.sort(x[cells], axis=1), axis=0)
    if not np.allclose(np.sort(seg[:, 0]), xs[:-1]) or not np.allclose(np.sort(seg[:, 1]), xs[1:]):
        raise SceneError(f"mesh file {str(path)!r} has overlapping or missing intervals")
    if not (np.isclose(xs[0], 0.0) and np.isclose(xs[-1], L, rtol=1e-12)):
        raise SceneError(f"mesh file {str(path)!r} spans [{xs[0]}, {xs[-1]}], not the cell [0, {L}]")
    xs[0], xs[-1] = 0.0, L
    return xs


def scene_vertices(scene) -> np.ndarray:
    path = scene.mesh_path()
    if path is not None:
        return read_vertices(path, scene.cell.L)
    me = scene.mesh
    return graded_vertices(scene.cell.L, me.cells, me.grading, me.refine_at)
