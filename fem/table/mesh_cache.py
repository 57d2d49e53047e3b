"""A cache of the built-in tables' meshes: gmsh meshes a table once, later runs read it back.

gmsh meshes on one rank, and a table of 10⁶ triangles takes it most of a minute.  The mesh
of a built-in shape depends only on the ``[table]`` keys that draw it (shape, size,
vertices, angle, cell size; not the walls: its sides are tagged by number), on gmsh's
release and on fem's meshing code (``fem/table/geometry.py``, by its hash, with the gmsh
options it sets), so rank 0 keeps the arrays that gmsh returned — vertex
coordinates, triangles, tagged boundary edges, in gmsh's numbering — in one ``.npz``
file named by a hash of those three.  The mesh is then built from the arrays in the same
way whether they came from gmsh or from the cache, so a cached run equals a meshed one
bit for bit (``tests/table/test_mesh_cache.py``).

Where: ``$FEM_MESH_CACHE``, else ``$XDG_CACHE_HOME/fem/meshes``, else
``~/.cache/fem/meshes``.  ``FEM_MESH_CACHE=off`` meshes every time.  A cache file that
cannot be read (truncated, changed, from another key) is reported on the log and the
table is meshed again; a folder that cannot be written is reported and the run goes on.
A ``.msh`` table (``table.file``) is read by gmsh directly and never cached.  A gmsh option
that other code changes in the same process before fem meshes (a script that drives gmsh
itself) is not in the key: such a script sets ``FEM_MESH_CACHE=off``.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

FORMAT = 1                          # the layout of a cache file; a change makes every old file a miss
ENV = "FEM_MESH_CACHE"


@dataclass(frozen=True)
class MeshArrays:
    """A table's mesh as gmsh numbers it (0-based): what rank 0 hands to DOLFINx."""

    x: np.ndarray                   # (n, 2) vertex coordinates
    cells: np.ndarray               # (m, 3) triangles, int64
    facets: np.ndarray              # (k, 2) tagged boundary edges, int64
    facet_values: np.ndarray        # (k,) their tags, int32

    @classmethod
    def empty(cls) -> "MeshArrays":
        return cls(np.zeros((0, 2)), np.zeros((0, 3), np.int64), np.zeros((0, 2), np.int64),
                   np.zeros(0, np.int32))


def folder() -> Path | None:
    """The cache folder, or None when ``FEM_MESH_CACHE=off``."""
    where = os.environ.get(ENV)
    if where is not None:
        return None if where.strip().lower() in ("off", "0", "no", "") else Path(where)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "fem" / "meshes"


def key(spec, meshing: str) -> str:
    """What a built-in table's mesh depends on, as one canonical string: the table's keys that draw it
    and `meshing`, the mesher's version and a hash of the code that drives it."""
    drawn = {"shape": spec.shape, "size": [float(s) for s in spec.size],
             "vertices": [[float(a), float(b)] for a, b in spec.vertices], "angle": float(spec.angle),
             "cell_size": float(spec.cell_size)}
    return json.dumps({"format": FORMAT, "table": drawn, "meshing": meshing}, sort_keys=True)


def path_of(spec, meshing: str) -> Path | None:
    where = folder()
    if where is None:
        return None
    digest = hashlib.sha256(key(spec, meshing).encode()).hexdigest()[:24]
    return where / f"{spec.shape}-{digest}.npz"


def load(path: Path, spec, meshing: str) -> MeshArrays | None:
    """The cached arrays at `path`, or None (a miss; an unreadable file is reported)."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["key"]) != key(spec, meshing):
                raise ValueError("it was written for another table")
            arrays = MeshArrays(data["x"], data["cells"], data["facets"], data["facet_values"])
        _check(arrays)
    except MemoryError:
        raise                      # meshing again would need more
    except Exception as exc:       # a truncated zip, a bad CRC, a missing array, a wrong shape
        log.warning("table: the mesh cache %s cannot be read (%s); meshing the table again", path, exc)
        return None
    log.info("table: mesh read from the cache %s (%d triangles)", path, len(arrays.cells))
    return arrays


def store(path: Path, spec, meshing: str, arrays: MeshArrays) -> None:
    """Write `arrays` to `path` atomically (another run may read the same file meanwhile)."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            np.savez(f, key=np.array(key(spec, meshing)), x=arrays.x, cells=arrays.cells,
                     facets=arrays.facets, facet_values=arrays.facet_values)
        os.replace(tmp, path)
    except OSError as exc:
        log.warning("table: the mesh could not be cached in %s (%s); the run goes on", path.parent, exc)
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        return
    log.info("table: mesh cached in %s", path)


def _check(a: MeshArrays) -> None:
    n = len(a.x)
    if a.x.ndim != 2 or a.x.shape[1] != 2 or a.x.dtype != np.float64 or not np.all(np.isfinite(a.x)):
        raise ValueError("bad vertex coordinates")
    for name, arr, width in (("triangles", a.cells, 3), ("edges", a.facets, 2)):
        if arr.ndim != 2 or arr.shape[1] != width or arr.dtype != np.int64:
            raise ValueError(f"bad {name}")
        if arr.size and (arr.min() < 0 or arr.max() >= n):
            raise ValueError(f"{name} name vertices that do not exist")
    if a.facet_values.shape != (len(a.facets),) or a.facet_values.dtype != np.int32:
        raise ValueError("bad edge tags")
    if not len(a.cells):
        raise ValueError("no triangles")
