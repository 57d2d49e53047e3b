"""Tables: the 2-D domain Ω of a heap, its triangle mesh and the kind of each boundary edge.

A table is a polygon or a disc meshed by gmsh into unstructured triangles, or a
``.msh`` file.  Every boundary edge is either

* **open** (tag 1): the heap ends there, h = 0, and the rolling grains leave with
  the flux Q(R) s·n, which the run counts as outflow;
* a **wall** (tag 2): no rolling flux crosses it, and h has no condition.

The built-in shapes (``TableSpec.shape``):

* ``rectangle``: ``size = [a, b]``, centred on the origin, sides named before the
  rotation ``left`` (x = −a/2), ``right``, ``bottom`` (y = −b/2) and ``top``;
* ``disc``: ``size = [radius]``, centred on the origin (one side, ``rim``);
* ``lshape``: ``size = [s]``, the square [−s/2, s/2]² less its upper right quarter,
  the re-entrant corner at the origin (sides ``side1`` … ``side6`` from (−s/2, −s/2),
  counter-clockwise);
* ``polygon``: ``vertices = [[x, y], ...]``, closed and simple (sides ``side1`` … from
  the first vertex).

``angle`` rotates the shape about the origin (degrees, counter-clockwise);
``walls`` names the wall sides, every other side is open.  A ``.msh`` file names
its boundary kinds by the physical groups ``open`` and ``wall`` of its curves.
"""
from __future__ import annotations

import hashlib
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fem.core.errors import SceneError

log = logging.getLogger(__name__)

OPEN, WALL = 1, 2
SHAPES = ("rectangle", "disc", "lshape", "polygon")


@dataclass(frozen=True)
class TableSpec:
    """The [table] section of a 2-D scene."""

    shape: str = "disc"                                # "rectangle", "disc", "lshape" or "polygon"
    size: tuple[float, ...] = (300.0,)                 # rectangle [a, b]; disc [radius]; lshape [outer side]
    vertices: tuple[tuple[float, float], ...] = ()     # polygon only: [[x, y], ...], counter-clockwise
    angle: float = 0.0                                 # a rotation about the origin (degrees)
    cell_size: float = 10.0                            # the triangles' size (above 4·10⁵ triangles a table is
                                                       # meshed at 2^k × cell and refined k times)
    walls: tuple[str, ...] = ()                        # the wall sides (rim, bottom, side1, ...); the others are open
    file: str | None = None                            # a gmsh .msh file instead of a shape


@dataclass(frozen=True)
class Outline:
    """The boundary of a table: closed polylines (a disc is a fine polygon) with a kind per segment."""

    points: np.ndarray          # (n, 2) segment starts, counter-clockwise; segment k ends at k + 1 (mod n)
    kinds: np.ndarray           # (n,) OPEN or WALL

    def open_segments(self) -> tuple[np.ndarray, np.ndarray]:
        a = self.points
        b = np.roll(a, -1, axis=0)
        m = self.kinds == OPEN
        return a[m], b[m]


def _rotation(angle_deg: float) -> np.ndarray:
    a = math.radians(angle_deg)
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def _polygon_sides(spec: TableSpec) -> tuple[np.ndarray, list[str]]:
    """Corners (counter-clockwise, before rotation) and the names of the sides that start at them."""
    if spec.shape == "rectangle":
        if len(spec.size) != 2:
            raise SceneError("table.size: a rectangle takes its two sides, [a, b]")
        a, b = (0.5 * float(s) for s in spec.size)
        pts = np.array([[-a, -b], [a, -b], [a, b], [-a, b]])
        return pts, ["bottom", "right", "top", "left"]
    if spec.shape == "lshape":
        if len(spec.size) != 1:
            raise SceneError("table.size: an L-shaped table takes its outer side, [s]")
        s = 0.5 * float(spec.size[0])
        pts = np.array([[-s, -s], [s, -s], [s, 0.0], [0.0, 0.0], [0.0, s], [-s, s]])
        return pts, [f"side{k + 1}" for k in range(6)]
    if spec.shape == "polygon":
        pts = np.asarray(spec.vertices, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
            raise SceneError("table.vertices: a polygon takes at least three [x, y] vertices")
        if np.allclose(pts[0], pts[-1]):
            pts = pts[:-1]                       # a closing vertex repeated is accepted
        _check_simple(pts)
        if _signed_area(pts) < 0:
            raise SceneError("table.vertices: list the polygon's vertices counter-clockwise")
        return pts, [f"side{k + 1}" for k in range(len(pts))]
    raise SceneError(f"table.shape: {spec.shape!r} is not a polygonal shape")


def _signed_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _check_simple(p: np.ndarray) -> None:
    """A polygon whose sides cross, touch or have zero length is refused."""
    n = len(p)
    if not np.all(np.isfinite(p)):
        raise SceneError("table.vertices: every coordinate must be a finite number")
    seg = [(p[k], p[(k + 1) % n]) for k in range(n)]
    if any(np.allclose(a, b) for a, b in seg):
        raise SceneError("table.vertices: two consecutive vertices coincide (a side of zero length)")

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue                          # neighbours share a vertex
            (a, b), (c, d) = seg[i], seg[j]
            d1, d2, d3, d4 = cross(c, d, a), cross(c, d, b), cross(a, b, c), cross(a, b, d)
            if (d1 * d2 <= 0) and (d3 * d4 <= 0):
                raise SceneError(f"table.vertices: the polygon is not simple (side {i + 1} meets side {j + 1})")


def outline(spec: TableSpec) -> Outline:
    """The boundary polyline of a built-in shape, rotated, with the kind of every segment."""
    rot = _rotation(spec.angle)
    if spec.shape == "disc":
        if len(spec.size) != 1 or not spec.size[0] > 0:
            raise SceneError("table.size: a disc takes its radius, [radius] > 0")
        bad = set(spec.walls) - {"rim"}
        if bad:
            raise SceneError(f"table.walls: a disc has one side, 'rim'; not {sorted(bad)}")
        n = max(64, int(math.ceil(2 * math.pi * spec.size[0] / spec.cell_size)) * 4)
        a = np.linspace(0, 2 * math.pi, n, endpoint=False)
        pts = spec.size[0] * np.stack([np.cos(a), np.sin(a)], axis=1)
        kind = WALL if "rim" in spec.walls else OPEN
        return Outline(pts @ rot.T, np.full(n, kind))
    pts, names = _polygon_sides(spec)
    bad = set(spec.walls) - set(names)
    if bad:
        raise SceneError(f"table.walls: {sorted(bad)} name no side of the {spec.shape} (its sides: {', '.join(names)})")
    kinds = np.array([WALL if nm in spec.walls else OPEN for nm in names])
    return Outline(pts @ rot.T, kinds)


LARGE = 4e5        # a built-in table estimated to have more triangles than this is meshed coarser and refined
COARSE = 1e5       # ... to about this many triangles before its refinements


def refinements(spec: TableSpec) -> int:
    """How many times a large built-in table is refined after gmsh meshes it at 2^k × the cell.

    gmsh's Frontal-Delaunay meshes about 3·10⁴ triangles a second on one rank (10⁶ in 34 s); a uniform
    refinement splits each triangle into four similar ones and puts the new boundary nodes on the
    curve (a disc's rim to 1e-13), in about 1.5 s per 10⁶.  Above LARGE estimated triangles
    (2.31 |Ω| / cell², an equilateral mesh) the table is meshed at the coarsest 2^k × cell that keeps
    at least COARSE / 4 triangles and refined k times: a disc of 10⁶ triangles in 4.2 s (k = 2), its
    smallest radius ratio 0.775 against 0.754 meshed directly, its smallest inscribed radius 0.168
    against 0.163 (the step's bound)."""
    area = math.pi * spec.size[0] ** 2 if spec.shape == "disc" else abs(_signed_area(outline(spec).points))
    estimate = 2.31 * area / spec.cell_size ** 2
    if estimate <= LARGE:
        return 0
    return int(math.ceil(math.log(estimate / COARSE) / math.log(4.0)))


def _gmsh_model(spec: TableSpec, gmsh):
    """Build the table in gmsh's OCC-free geo kernel; physical curve groups 1 (open) and 2 (wall).  A
    large table is meshed at 2^k × its cell and refined k times (`refinements`)."""
    geo = gmsh.model.geo
    steps = refinements(spec)
    size = spec.cell_size * 2 ** steps
    if spec.shape == "disc":
        R = float(spec.size[0])
        rot = _rotation(spec.angle)
        c = geo.addPoint(0, 0, 0, size)
        corners = [geo.addPoint(*(rot @ (R * np.array([math.cos(a), math.sin(a)]))), 0, size)
                   for a in (0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi)]
        arcs = [geo.addCircleArc(corners[k], c, corners[(k + 1) % 4]) for k in range(4)]
        kinds = [WALL if "rim" in spec.walls else OPEN] * 4
        loop = geo.addCurveLoop(arcs)
        curves = arcs
    else:
        pts = outline(spec).points
        kinds = list(outline(spec).kinds)
        tags = [geo.addPoint(x, y, 0, size) for x, y in pts]
        curves = [geo.addLine(tags[k], tags[(k + 1) % len(tags)]) for k in range(len(tags))]
        loop = geo.addCurveLoop(curves)
    surf = geo.addPlaneSurface([loop])
    geo.synchronize()
    if spec.shape == "disc":
        gmsh.model.addPhysicalGroup(1, curves, 1)            # one side, the rim
    else:
        for k, cv in enumerate(curves):                      # side k + 1
            gmsh.model.addPhysicalGroup(1, [cv], k + 1)
    gmsh.model.addPhysicalGroup(2, [surf], 1)
    gmsh.option.setNumber("Mesh.Algorithm", 6)           # Frontal-Delaunay: well-shaped triangles
    gmsh.model.mesh.generate(2)
    for _ in range(steps):
        gmsh.model.mesh.refine()
    if steps:
        log.info("table: meshed at %g d and refined %d time(s) to the cell of %g d", size, steps, spec.cell_size)


def _validate(spec: TableSpec) -> None:
    if spec.file is None and spec.shape not in SHAPES:
        raise SceneError(f"table.shape: {spec.shape!r} is not one of {', '.join(SHAPES)} (or give table.file)")
    if not (math.isfinite(spec.cell_size) and spec.cell_size > 0):
        raise SceneError("table.cell_size must be a positive number")
    if spec.file is None and spec.shape != "polygon":
        if not all(math.isfinite(s) and s > 0 for s in spec.size):
            raise SceneError("table.size: every size must be a positive number")
        if spec.shape != "disc" and spec.cell_size > 0.5 * min(spec.size):
            raise SceneError("table.cell_size: larger than half the table; the table would have no interior")
    if spec.shape == "disc" and spec.file is None and spec.cell_size > 0.5 * spec.size[0]:
        raise SceneError("table.cell_size: larger than half the radius; the table would have no interior")


_GMSH_STARTED = False


def _gmsh():
    """gmsh, imported and initialised once per process (gmsh 4.8 has no isInitialized), with the
    caller's SIGINT handler kept: gmsh sets SIGINT to its default on import (4.8) or in initialize
    (4.13), and Ctrl-C would then kill a run instead of stopping it after a step (fem.run)."""
    import signal
    import threading

    global _GMSH_STARTED
    main = threading.current_thread() is threading.main_thread()
    handler = signal.getsignal(signal.SIGINT) if main else None
    try:
        import gmsh

        if not _GMSH_STARTED:
            gmsh.initialize([], readConfigFiles=False)
            _GMSH_STARTED = True
    finally:
        if main and handler is not None:
            signal.signal(signal.SIGINT, handler)
    return gmsh


def build(spec: TableSpec, comm):
    """(mesh, facet_tags) of the table: triangles partitioned over `comm`; a built-in shape's facets are
    tagged with their side's number (1, 2, …; a disc's rim 1), a file's with OPEN or WALL.  Rank 0
    meshes the table with gmsh, or reads a built-in shape's mesh from the cache
    (fem.table.mesh_cache), and DOLFINx distributes it."""
    from fem.core import compat
    from fem.table.mesh_cache import MeshArrays

    _validate(spec)
    if spec.file is None:
        outline(spec)                              # every error of the shape before gmsh starts
    arrays, outcome, failure = MeshArrays.empty(), None, None
    if comm.rank == 0:
        try:
            arrays = _mesh_arrays(spec)
        except SceneError as exc:
            outcome = ("bad input", str(exc))
        except Exception as exc:                 # any other failure ends every rank, not rank 0 alone
            failure = exc
            outcome = ("failure", f"table: rank 0 could not build the mesh ({type(exc).__name__}: {exc})")
    outcome = comm.bcast(outcome, root=0)
    if failure is not None:
        raise failure
    if outcome is not None:
        kind, message = outcome
        raise SceneError(message) if kind == "bad input" else RuntimeError(message)
    mesh, facets = compat.triangle_mesh(comm, arrays.cells, arrays.x, arrays.facets, arrays.facet_values)
    del arrays
    _check_mesh(mesh, facets, comm)
    return mesh, facets


def _mesh_arrays(spec: TableSpec):
    """Rank 0: the table's mesh from the cache, or from gmsh (then cached).  The gmsh model is
    removed before DOLFINx builds the mesh, so the two are never held at once."""
    from fem.table import mesh_cache

    gmsh = _gmsh()
    # what else the mesh depends on: the mesher's release (not its API's version), and this module
    # (the shapes' drawing, the options fem sets)
    meshing = (f"gmsh {gmsh.option.getString('General.Version')}, "
               f"{hashlib.sha256(Path(__file__).read_bytes()).hexdigest()}")
    cached = mesh_cache.path_of(spec, meshing) if spec.file is None else None
    if cached is not None:
        arrays = mesh_cache.load(cached, spec, meshing)
        if arrays is not None:
            return arrays
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.model.add("table")
    try:
        try:
            if spec.file is not None:
                gmsh.merge(str(spec.file))
                err = _check_msh(gmsh)
                if err:
                    raise SceneError(err)
            else:
                _gmsh_model(spec, gmsh)
        except SceneError:
            raise
        except Exception as exc:                 # gmsh raises plain Exceptions with its log line
            raise SceneError(f"table: gmsh could not build the mesh: {exc}") from exc
        arrays = _gmsh_arrays(gmsh)
    finally:
        gmsh.model.remove()
    if cached is not None:
        mesh_cache.store(cached, spec, meshing, arrays)
    return arrays


def _gmsh_arrays(gmsh):
    """The triangles of the 2-D physical groups and the edges of the 1-D ones, tagged with their group,
    over gmsh's nodes renumbered from 0 (what dolfinx.io.gmshio.model_to_mesh extracts)."""
    from fem.table.mesh_cache import MeshArrays

    tags, coords, _ = gmsh.model.mesh.getNodes()
    order = np.argsort(tags)
    if not np.array_equal(tags[order], np.arange(1, len(tags) + 1)):
        raise SceneError("table: gmsh's nodes are not numbered 1, 2, …, n; renumber the mesh")
    x = np.ascontiguousarray(np.asarray(coords, dtype=np.float64).reshape(-1, 3)[order, :2])
    cells, facets, values = [], [], []
    for dim, group in gmsh.model.getPhysicalGroups():
        if dim not in (1, 2):
            continue
        for entity in gmsh.model.getEntitiesForPhysicalGroup(dim, group):
            types, _, nodes = gmsh.model.mesh.getElements(dim, entity)
            for kind, nd in zip(types, nodes):
                if dim == 2 and kind == 2:                       # 3-node triangles
                    cells.append(np.asarray(nd, dtype=np.int64).reshape(-1, 3) - 1)
                elif dim == 1 and kind == 1:                     # 2-node lines
                    facets.append(np.asarray(nd, dtype=np.int64).reshape(-1, 2) - 1)
                    values.append(np.full(len(nd) // 2, group, dtype=np.int32))
                else:
                    raise SceneError(f"table: the mesh holds gmsh elements of type {kind} in dimension {dim}; "
                                     "fem tables are 3-node triangles with 2-node boundary edges")

    def joined(parts, width, dtype):
        return np.concatenate(parts) if parts else np.zeros((0, width) if width else 0, dtype=dtype)

    return MeshArrays(x, joined(cells, 3, np.int64), joined(facets, 2, np.int64), joined(values, 0, np.int32))


def _check_msh(gmsh) -> str | None:
    """A .msh file must hold triangles only, with its curves in physical groups 'open'/'wall'."""
    types = set()
    for dim, tag in gmsh.model.getEntities(2):
        types.update(gmsh.model.mesh.getElementTypes(dim, tag))
    if not types:
        return "table.file: the mesh has no 2-D cells"
    if types != {2}:
        names = sorted(gmsh.model.mesh.getElementProperties(t)[0] for t in types)
        return f"table.file: fem tables are made of triangles; this mesh has {', '.join(names)}"
    groups = {gmsh.model.getPhysicalName(d, t).lower(): (d, t) for d, t in gmsh.model.getPhysicalGroups(1)}
    if "open" not in groups and "wall" not in groups:
        return "table.file: name the boundary curves' physical groups 'open' and 'wall'"
    # renumber the groups to fem's tags (1 open, 2 wall) and one surface group
    groups = [(d, t, gmsh.model.getPhysicalName(d, t).lower(), list(gmsh.model.getEntitiesForPhysicalGroup(d, t)))
              for d, t in gmsh.model.getPhysicalGroups()]
    gmsh.model.removePhysicalGroups()
    surfaces = []
    for d, t, name, ents in groups:
        if d == 1 and name in ("open", "wall"):
            gmsh.model.addPhysicalGroup(1, ents, OPEN if name == "open" else WALL)
        elif d == 2:
            surfaces += ents
    gmsh.model.addPhysicalGroup(2, surfaces or [t for _, t in gmsh.model.getEntities(2)], 1)
    return None


def _check_mesh(mesh, facets, comm) -> None:
    """Refuse cells of zero area and boundary facets of no kind."""
    from fem.core import compat

    areas = compat.cell_areas(mesh)
    bad = int(np.sum(~(areas > 1e-12 * max(float(np.max(areas, initial=0.0)), 1e-300))))
    bad = comm.allreduce(bad)
    if bad:
        raise SceneError(f"table: {bad} triangle(s) of zero area; remesh the table")
    mesh.topology.create_connectivity(1, 2)
    bfacets = compat.exterior_facets(mesh)
    tagged = np.isin(bfacets, facets.indices)
    if comm.allreduce(int(np.sum(~tagged))):
        raise SceneError("table: some boundary edges are in neither the 'open' nor the 'wall' group")


def quality(mesh) -> dict:
    """Mesh quality that sets the explicit step: inscribed radii and the radius ratio 2r/R (all ranks)."""
    from mpi4py import MPI

    from fem.core import compat

    x = compat.cell_vertex_coordinates(mesh)[: compat.owned_cells(mesh)]      # (cells, 3, 2)
    a = np.linalg.norm(x[:, 1] - x[:, 2], axis=1)
    b = np.linalg.norm(x[:, 2] - x[:, 0], axis=1)
    c = np.linalg.norm(x[:, 0] - x[:, 1], axis=1)
    area = 0.5 * np.abs((x[:, 1, 0] - x[:, 0, 0]) * (x[:, 2, 1] - x[:, 0, 1])
                        - (x[:, 2, 0] - x[:, 0, 0]) * (x[:, 1, 1] - x[:, 0, 1]))
    r_in = 2 * area / (a + b + c)
    r_out = a * b * c / (4 * area)
    ratio = 2 * r_in / r_out
    comm = mesh.comm
    n = comm.allreduce(len(area))
    return {"triangles": int(n),
            "r_in_min": comm.allreduce(float(r_in.min(initial=np.inf)), op=MPI.MIN),
            "r_in_mean": comm.allreduce(float(r_in.sum())) / n,
            "radius_ratio_min": comm.allreduce(float(ratio.min(initial=np.inf)), op=MPI.MIN),
            "radius_ratio_mean": comm.allreduce(float(ratio.sum())) / n}


def distance_to_open_edges(points: np.ndarray, table: Outline | None, open_segments=None) -> np.ndarray:
    """δ: the Euclidean distance of each point to the nearest open boundary segment."""
    if open_segments is None:
        a, b = table.open_segments()
    else:
        a, b = open_segments
    out = np.full(len(points), np.inf)
    if len(a) == 0:
        return out
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    for start in range(0, len(points), 4096):
        p = points[start:start + 4096, None, :2]
        t = np.clip(np.einsum("pij,ij->pi", p - a[None], ab) / L2, 0.0, 1.0)
        q = a[None] + t[..., None] * ab[None]
        out[start:start + 4096] = np.sqrt(np.min(np.sum((p - q) ** 2, axis=2), axis=1))
    return out


def facet_segments(mesh, tags, tag: int, comm) -> tuple[np.ndarray, np.ndarray]:
    """The end points (a, b) of every facet with `tag`, gathered on every rank."""
    from fem.core import compat

    seg = compat.facet_vertices(mesh, tags.find(tag))
    allseg = np.concatenate(comm.allgather(seg)) if comm.size > 1 else seg
    return allseg[:, 0].copy(), allseg[:, 1].copy()
