"""Write the graded interval meshes of meshes/ (Gmsh 2.2 format, read back through meshio).

    /usr/bin/python3 meshes/make_graded.py        # or: .venv/bin/python meshes/make_graded.py

Each mesh covers the paper's cell [0, 1000] (lengths in d).  The cell sizes grow
geometrically; `grading` is the ratio of the largest to the smallest cell.
A scene uses one with ``[mesh] file = "../meshes/NAME.msh"`` (relative to the scene file).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fem.open_cell.meshing import graded_vertices  # noqa: E402

MESHES = {  # name: (cells, grading, refine_at)
    "graded_top_400": (400, 10.0, "top"),      # small cells at x = L, where R → 0 and bends most
    "graded_both_400": (400, 10.0, "both"),    # small cells at both ends
}


def write(path: Path, x: np.ndarray) -> None:
    import meshio

    points = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    cells = np.column_stack([np.arange(len(x) - 1), np.arange(1, len(x))])
    meshio.write(path, meshio.Mesh(points, [("line", cells)]), file_format="gmsh22", binary=False)


def main() -> None:
    here = Path(__file__).resolve().parent
    for name, (cells, grading, where) in MESHES.items():
        write(here / f"{name}.msh", graded_vertices(1000.0, cells, grading, where))
        print(f"wrote meshes/{name}.msh ({cells} cells, grading {grading}, refined at {where})")


if __name__ == "__main__":
    main()
