"""Every call that differs between the DOLFINx releases fem supports lives here.

fem runs on Debian 12's DOLFINx 0.5.2 and on Debian 13's DOLFINx 0.9.0 from one code.
Nothing outside this module asks which one it has.  The differences handled here:

* elements: `ufl.FiniteElement`/`MixedElement`/`VectorElement` (0.5) against
  `basix.ufl.element`/`mixed_element` (0.9), and the mesh's coordinate element;
* spaces: `fem.FunctionSpace(mesh, element)` against `fem.functionspace`;
* the PETSc vector of a Function: `Function.vector` against `Function.x.petsc_vec`;
* the compiled form: `fem.form` is the C++ form (0.5) or wraps it in `_cpp_object` (0.9),
  and its JIT options are `jit_params` (0.5) or `jit_options` (0.9);
* ghosting: `create_mesh(..., ghost_mode=)` against a cell partitioner, and the facet tags'
  `distribute_entity_data`;
* dof maps and geometry maps: an AdjacencyList (0.5) or a 2-D array (0.9).
"""
from __future__ import annotations

import contextlib
import logging
import time

import dolfinx
import numpy as np
import ufl
from dolfinx import fem as _fem
from dolfinx import io as _io
from dolfinx import mesh as _mesh
from dolfinx.fem import petsc as _fem_petsc
from mpi4py import MPI
from petsc4py import PETSc

DOLFINX_VERSION = tuple(int(p) for p in dolfinx.__version__.split(".")[:2])
SUPPORTED = ((0, 5), (0, 9))
if DOLFINX_VERSION not in SUPPORTED:
    from fem.core.errors import SceneError      # one `fem: error:` line from the CLI

    raise SceneError(f"fem supports DOLFINx 0.5 (Debian 12) and 0.9 (Debian 13); this is DOLFINx "
                      f"{dolfinx.__version__}")
# basix.ufl elements, fem.functionspace, x.petsc_vec, wrapped C++ forms, 2-D dof maps (0.8 on)
BASIX_UFL = DOLFINX_VERSION >= (0, 8)
if BASIX_UFL:
    import basix.ufl as _basix_ufl

ScalarType = PETSc.ScalarType


def interval_mesh(comm: MPI.Comm, vertices_x: np.ndarray | None):
    """An interval mesh from sorted vertex coordinates, ghosted across shared facets.

    Rank 0 supplies the cells; DOLFINx partitions them.
    """
    if comm.rank == 0:
        x = np.asarray(vertices_x, dtype=np.float64).reshape(-1, 1)
        n = x.shape[0] - 1
        cells = np.stack([np.arange(n), np.arange(1, n + 1)], axis=1).astype(np.int64)
    else:
        x = np.zeros((0, 1), dtype=np.float64)
        cells = np.zeros((0, 2), dtype=np.int64)
    return _create_mesh(comm, cells, x, _mesh.GhostMode.shared_facet)


def _coordinate_domain() -> ufl.Mesh:
    """The UFL domain of a straight interval mesh: P1 vector coordinates, gdim 1."""
    if BASIX_UFL:
        return ufl.Mesh(_basix_ufl.element("Lagrange", "interval", 1, shape=(1,)))
    return ufl.Mesh(ufl.VectorElement("Lagrange", ufl.interval, 1))


def _create_mesh(comm: MPI.Comm, cells: np.ndarray, x: np.ndarray, ghost_mode):
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    x = np.ascontiguousarray(x, dtype=np.float64)
    if BASIX_UFL:
        partitioner = _mesh.create_cell_partitioner(ghost_mode) if comm.size > 1 else None
        return _mesh.create_mesh(comm, cells, x, _coordinate_domain(), partitioner=partitioner)
    return _mesh.create_mesh(comm, cells, x, _coordinate_domain(), ghost_mode=ghost_mode)


def triangle_mesh(comm: MPI.Comm, cells: np.ndarray, x: np.ndarray, facets: np.ndarray,
                  facet_values: np.ndarray):
    """(mesh, facet tags) from rank 0's arrays in gmsh's numbering (0-based): straight triangles
    `cells` (m, 3), vertex coordinates `x` (n, 2), tagged boundary edges `facets` (k, 2) with their
    `facet_values`; partitioned with ghosts across shared facets (the interior-facet integrals of DG
    need the neighbour across a partition edge).  The other ranks pass empty arrays.  What
    `gmshio.model_to_mesh` does, without its cell tags (a table has one surface)."""
    from dolfinx.io import gmshio

    cells = np.ascontiguousarray(cells, dtype=np.int64)[:, gmshio.cell_perm_array(_mesh.CellType.triangle, 3)]
    facets = np.ascontiguousarray(facets, dtype=np.int64)[:, gmshio.cell_perm_array(_mesh.CellType.interval, 2)]
    x = np.ascontiguousarray(x, dtype=np.float64)
    if BASIX_UFL:
        from dolfinx.io.utils import distribute_entity_data

        partitioner = _mesh.create_cell_partitioner(_mesh.GhostMode.shared_facet) if comm.size > 1 else None
        mesh = _mesh.create_mesh(comm, cells, x, gmshio.ufl_mesh(2, 2, dtype=np.float64), partitioner)
        entities, values = distribute_entity_data(mesh, 1, facets, facet_values.astype(np.int32))
    else:                                          # 0.5: create_mesh ghosts shared facets by default
        mesh = _mesh.create_mesh(comm, cells, x, gmshio.ufl_mesh(2, 2))
        entities, values = dolfinx.cpp.io.distribute_entity_data(mesh._mesh, 1, facets, facet_values.astype(np.int32))
    mesh.topology.create_connectivity(1, 2)
    tags = _mesh.meshtags_from_entities(mesh, 1, dolfinx.cpp.graph.AdjacencyList_int32(entities),
                                        values.astype(np.int32, copy=False))
    tags.name = "Facet tags"
    return mesh, tags


def ghost_reduce(f, op: str) -> None:
    """f's owned entries ← the sum ("add") or maximum ("max") of every rank's local entry of that
    dof, and its ghosts ← the result (nothing to do on one rank)."""
    modes = {"add": PETSc.InsertMode.ADD_VALUES, "max": PETSc.InsertMode.MAX_VALUES}
    mode = modes[op]
    if f.function_space.mesh.comm.size == 1:
        return
    vec = petsc_vector(f)
    vec.ghostUpdate(addv=mode, mode=PETSc.ScatterMode.REVERSE)
    vec.ghostUpdate(addv=PETSc.InsertMode.INSERT_VALUES, mode=PETSc.ScatterMode.FORWARD)


def uniform_interval_mesh(comm: MPI.Comm, n: int, length: float):
    return _mesh.create_interval(comm, n, [0.0, length], ghost_mode=_mesh.GhostMode.shared_facet)


@contextlib.contextmanager
def jit(timer: dict | None = None):
    """Time a block that may JIT-compile (into timer['jit']) and keep the C build quiet:
    the setuptools build behind the JIT configures the root logger at INFO."""
    t0 = time.perf_counter()
    previous = logging.root.manager.disable
    logging.disable(logging.INFO)
    try:
        yield
    finally:
        logging.disable(previous)
        if timer is not None:
            timer["jit"] = timer.get("jit", 0.0) + time.perf_counter() - t0


def _scalar_element(family: str, degree: int):
    """A scalar Lagrange element on the interval: family "CG" (continuous) or "DG"."""
    if family not in ("CG", "DG"):
        raise ValueError(f"family must be 'CG' or 'DG', got {family!r}")
    if BASIX_UFL:
        return _basix_ufl.element("Lagrange", "interval", degree, discontinuous=family == "DG")
    return ufl.FiniteElement(family, ufl.interval, degree)


def _space(mesh, element):
    if BASIX_UFL:
        return _fem.functionspace(mesh, element)
    return _fem.FunctionSpace(mesh, element)


def mixed_space(mesh, family: str, degree: int, count: int = 2, timer: dict | None = None):
    """A mixed space of `count` equal scalar Lagrange (CG or DG) fields."""
    el = _scalar_element(family, degree)
    mixed = _basix_ufl.mixed_element([el] * count) if BASIX_UFL else ufl.MixedElement([el] * count)
    with jit(timer):
        return _space(mesh, mixed)


def scalar_space(mesh, family: str, degree: int, timer: dict | None = None):
    """A scalar Lagrange space: family "CG" or "DG"."""
    with jit(timer):
        return _space(mesh, _scalar_element(family, degree))


def sub_space(W, i: int):
    """(collapsed sub-space, map from its dofs to W's dofs)."""
    with jit():
        V, dofs = W.sub(i).collapse()
    return V, np.asarray(dofs, dtype=np.int32)


def constant(mesh, value: float):
    return _fem.Constant(mesh, ScalarType(value))


def function(V, name: str | None = None):
    f = _fem.Function(V)
    if name:
        f.name = name
    return f


def petsc_vector(f) -> PETSc.Vec:
    """The PETSc vector that shares f's memory (owned entries, then ghosts)."""
    return f.x.petsc_vec if BASIX_UFL else f.vector


def scatter_forward(f) -> None:
    f.x.scatter_forward()


# -O2 (-O3 -march=native measured no faster on the interval's kernels); the -W flags silence
# FFCx's unused tables
JIT_FLAGS = ["-O2", "-Wno-unused-variable", "-Wno-unused-const-variable"]
# the tables' R forms: kernels of 15 cell and 5 facet quadrature points, which the fused
# multiply-adds of -march=native make 1.4× faster (benchmarks/table_stage_cost.py); their
# results differ from -O2's by round-off (2e-15 of the rate)
NATIVE_JIT_FLAGS = ["-O3", "-march=native", "-Wno-unused-variable", "-Wno-unused-const-variable"]


def compile_form(ufl_form, timer: dict | None = None, flags: list | None = None):
    """JIT-compile a UFL form once (with `flags`, JIT_FLAGS by default); accumulate the time in
    timer['jit']."""
    with jit(timer):
        options = {"cffi_extra_compile_args": JIT_FLAGS if flags is None else flags}
        if BASIX_UFL:
            return _fem.form(ufl_form, jit_options=options)
        return _fem.form(ufl_form, jit_params=options)


def cpp_form(compiled):
    """The C++ form behind a compiled form (0.5: the form itself; 0.9: its _cpp_object)."""
    return compiled._cpp_object if BASIX_UFL else compiled


def create_vector(compiled):
    return _fem_petsc.create_vector(compiled)


def create_matrix(compiled):
    return _fem_petsc.create_matrix(compiled)


def assemble_vector_into(b: PETSc.Vec, compiled) -> None:
    """b ← assembled form, owned entries complete (ghost contributions added)."""
    with b.localForm() as loc:
        loc.set(0.0)
    _fem_petsc.assemble_vector(b, compiled)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)


class LinearFormAssembler:
    """Repeated assembly of a linear form whose only coefficient is the Function u, into b.

    DOLFINx's `assemble_vector` re-packs the coefficients and enters and leaves the
    ghosted local form at every call.  Here the packing is a single `np.take` from
    u.x.array, with index arrays found once by packing u = (0, 1, 2, ...) (valid where
    packing is a pure gather: no dof transformations, as for Lagrange on intervals; this
    is checked against DOLFINx's own packing at set-up), and the C++ kernel writes
    straight into b's local array.  Constants are re-packed at each call.
    """

    def __init__(self, compiled, u, b: PETSc.Vec):
        from dolfinx.cpp import fem as cpp_fem

        form = cpp_form(compiled)
        if len(form.coefficients) != 1 or not same_function(form.coefficients[0], u):
            raise ValueError("LinearFormAssembler needs a form whose only coefficient is u")
        self._cpp, self.form, self.u, self.b = cpp_fem, form, u, b
        saved = u.x.array.copy()
        u.x.array[:] = np.arange(len(saved), dtype=saved.dtype)
        packed = cpp_fem.pack_coefficients(form)
        # one gather for all integral types: a flat index, the packed arrays are views of one buffer
        self.index = np.concatenate([np.rint(v).astype(np.intp).ravel() for v in packed.values()])
        self.buffer = np.empty(len(self.index), dtype=saved.dtype)
        self.coeffs, start = {}, 0
        for k, v in packed.items():
            self.coeffs[k] = self.buffer[start:start + v.size].reshape(v.shape)
            start += v.size
        u.x.array[:] = np.random.default_rng(0).standard_normal(len(saved))
        reference = cpp_fem.pack_coefficients(form)
        self._gather()
        if any(not np.array_equal(self.coeffs[k], reference[k]) for k in reference):
            raise RuntimeError("LinearFormAssembler: coefficient packing is not a plain gather for this form")
        u.x.array[:] = saved
        with b.localForm() as loc:
            self.local = loc.array_w                  # b's memory, owned entries then ghosts
        self.ghosted = b.comm.size > 1

    def _gather(self) -> None:
        np.take(self.u.x.array, self.index, out=self.buffer)

    def assemble(self) -> None:
        """b ← the form at the current u (owned entries complete)."""
        self._gather()
        self.local.fill(0.0)
        self._cpp.assemble_vector(self.local, self.form, self._cpp.pack_constants(self.form), self.coeffs)
        if self.ghosted:
            self.b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        else:
            self.b.stateIncrease()


def integral_kernels(compiled) -> dict:
    """FFCx's `tabulate_tensor_float64` function pointers (cffi) of a compiled form, by integral
    type: 0 cell, 1 exterior facet, 2 interior facet (the ufcx enum, the same on 0.5 and 0.9).
    Only forms with at most one integral of each type, over the whole domain, are accepted."""
    uf = compiled.ufcx_form
    if BASIX_UFL:       # 0.9: one list, cut by offsets
        off = uf.form_integral_offsets
        found = {t: [(uf.form_integral_ids[j], uf.form_integrals[j]) for j in range(off[t], off[t + 1])]
                 for t in range(3)}
    else:               # 0.5: a function per integral type
        found = {t: [(uf.integral_ids(t)[j], uf.integrals(t)[j]) for j in range(uf.num_integrals(t))]
                 for t in range(3)}
    if any(len(v) > 1 or any(i != -1 for i, _ in v) for v in found.values()):
        raise ValueError("integral_kernels: a form with subdomain integrals is not supported")
    return {t: v[0][1].tabulate_tensor_float64 for t, v in found.items() if v}


def integral_kernels_by_id(compiled) -> dict:
    """FFCx's `tabulate_tensor_float64` function pointers (cffi) of a compiled form: {integral type:
    {subdomain id: kernel}}, the types as in `integral_kernels` (id −1: the whole domain)."""
    uf = compiled.ufcx_form
    if BASIX_UFL:
        off = uf.form_integral_offsets
        return {t: {uf.form_integral_ids[j]: uf.form_integrals[j].tabulate_tensor_float64
                    for j in range(off[t], off[t + 1])} for t in range(3) if off[t + 1] > off[t]}
    return {t: {uf.integral_ids(t)[j]: uf.integrals(t)[j].tabulate_tensor_float64 for j in range(uf.num_integrals(t))}
            for t in range(3) if uf.num_integrals(t)}


def form_coefficients(compiled, functions) -> list:
    """The coefficients of a compiled form in the order its kernels read them, as (values, cell dofs of
    every local cell, block size) each, the values a live view of the Function's array.  `functions`
    are the Functions the form may hold (the C++ coefficients are matched to them by their array)."""
    by_array = {f.x.array.ctypes.data: f for f in functions}
    out = []
    for c in cpp_form(compiled).coefficients:
        f = by_array.get(c.x.array.ctypes.data)
        if f is None:
            raise ValueError(f"form_coefficients: the coefficient {c.name!r} is none of the given Functions")
        V = f.function_space
        out.append((f.x.array, cell_dofs(V), V.dofmap.index_map_bs))
    return out


def needs_facet_permutations(compiled) -> bool:
    return bool(cpp_form(compiled).needs_facet_permutations)


def facet_permutations(mesh) -> np.ndarray:
    """The quadrature permutation of each (cell, local facet), cell·(facets per cell) + local facet."""
    mesh.topology.create_entity_permutations()
    return np.asarray(mesh.topology.get_facet_permutations(), dtype=np.uint8)


def cell_facet_topology(mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cells, facets per cell) the local facets of each local cell, and the facet → cell adjacency
    (offsets, cells)."""
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim, tdim - 1)
    mesh.topology.create_connectivity(tdim - 1, tdim)
    c2f = mesh.topology.connectivity(tdim, tdim - 1)
    f2c = mesh.topology.connectivity(tdim - 1, tdim)
    return (np.asarray(c2f.array, dtype=np.int64).reshape(-1, tdim + 1), np.asarray(f2c.offsets, dtype=np.int64),
            np.asarray(f2c.array, dtype=np.int64))


def form_constants(compiled) -> np.ndarray:
    """The packed constants of a compiled form (empty when it has none)."""
    from dolfinx.cpp import fem as cpp_fem

    return np.ascontiguousarray(cpp_fem.pack_constants(cpp_form(compiled)), dtype=np.float64)


def geometry_nodes(mesh) -> tuple[np.ndarray, np.ndarray]:
    """(cells incl. ghosts, vertices per cell) geometry node indices of each cell (a P1 simplex mesh),
    and the (nodes, 3) coordinates."""
    g = np.asarray(_adjacency_array(mesh.geometry.dofmap), dtype=np.int64).reshape(-1, mesh.topology.dim + 1)
    return g, np.ascontiguousarray(mesh.geometry.x, dtype=np.float64)


def same_function(cpp_coefficient, u) -> bool:
    return cpp_coefficient is u._cpp_object


def assemble_matrix_into(A: PETSc.Mat, compiled, bcs=()) -> None:
    A.zeroEntries()
    _fem_petsc.assemble_matrix(A, compiled, bcs=list(bcs))
    A.assemble()


def assemble_matrix(compiled, bcs=()) -> PETSc.Mat:
    A = _fem_petsc.assemble_matrix(compiled, bcs=list(bcs))
    A.assemble()
    return A


def set_bc_residual(F: PETSc.Vec, bcs, x: PETSc.Vec) -> None:
    """Rows of Dirichlet dofs of a nonlinear residual become x − g."""
    _fem_petsc.set_bc(F, list(bcs), x, -1.0)


def apply_bc_values(f, bcs) -> None:
    """Set the Dirichlet dofs of a function to their prescribed values."""
    _fem_petsc.set_bc(petsc_vector(f), list(bcs))


def dirichlet_constant(W, i: int, marker, value: float = 0.0):
    """Dirichlet condition field_i = value on field i of the mixed space W where marker(x)."""
    V, _ = W.sub(i).collapse()
    dofs = _fem.locate_dofs_geometrical((W.sub(i), V), marker)
    g = _fem.Function(V)
    g.x.array[:] = value
    return _fem.dirichletbc(g, dofs, W.sub(i))


def owned_size(V) -> int:
    im = V.dofmap.index_map
    return im.size_local * V.dofmap.index_map_bs


def global_offset(V) -> int:
    im = V.dofmap.index_map
    return im.local_range[0] * V.dofmap.index_map_bs


def local_to_global(V, n: int) -> np.ndarray:
    """The global indices of the first n local dofs of the scalar space V (owned, then ghosts)."""
    return np.asarray(V.dofmap.index_map.local_to_global(np.arange(n, dtype=np.int32)), dtype=np.int64)


def owned_cells(mesh) -> int:
    return mesh.topology.index_map(mesh.topology.dim).size_local


def cell_dofs(V, ncells: int | None = None) -> np.ndarray:
    """(ncells, dofs per cell) local dof indices of the first ncells cells (all, ghosts too, if None)."""
    dofs = np.asarray(_adjacency_array(V.dofmap.list), dtype=np.int32).reshape(-1, V.dofmap.dof_layout.num_dofs)
    return dofs if ncells is None else dofs[:ncells]


def _adjacency_array(adjacency) -> np.ndarray:
    """The flat array of a dof map or geometry map (0.5: AdjacencyList; 0.9: a 2-D array)."""
    return np.asarray(adjacency if BASIX_UFL else adjacency.array).ravel()


def dof_x(V) -> np.ndarray:
    return V.tabulate_dof_coordinates()[:, 0]


def cell_vertex_x(mesh, ncells: int) -> np.ndarray:
    """(ncells, 2) sorted vertex coordinates of the first ncells cells."""
    g = np.asarray(_adjacency_array(mesh.geometry.dofmap), dtype=np.int64).reshape(-1, 2)[:ncells]
    xv = mesh.geometry.x[:, 0][g]
    return np.sort(xv, axis=1)


def interpolate(f, expression) -> None:
    """f ← interpolation of a NumPy callable of x (shape (3, n))."""
    f.interpolate(expression)


class SerialXDMF:
    """XDMF time series written by one process (rank 0) on COMM_SELF."""

    def __init__(self, path: str, vertices_x: np.ndarray, cells: np.ndarray):
        self._file = _io.XDMFFile(MPI.COMM_SELF, path, "w")
        self.mesh = _create_mesh(MPI.COMM_SELF, cells, vertices_x.reshape(-1, 1), _mesh.GhostMode.none)
        self._file.write_mesh(self.mesh)
        self.space = scalar_space(self.mesh, "CG", 1)
        # map: P1 dof -> input vertex index
        gidx = np.asarray(self.mesh.geometry.input_global_indices, dtype=np.int64)
        # geometry nodes and P1 dofs coincide for a P1 mesh; match dofs to nodes per cell
        gd = _adjacency_array(self.mesh.geometry.dofmap).reshape(-1, 2)
        dd = _adjacency_array(self.space.dofmap.list).reshape(-1, 2)
        self._dof_to_input = np.empty(len(gidx), dtype=np.int64)
        self._dof_to_input[dd.ravel()] = gidx[gd.ravel()]
        self._functions: dict[str, _fem.Function] = {}

    def write(self, name: str, values_at_input_vertices: np.ndarray, t: float) -> None:
        f = self._functions.get(name)
        if f is None:
            f = _fem.Function(self.space)
            f.name = name
            self._functions[name] = f
        f.x.array[:] = values_at_input_vertices[self._dof_to_input]
        self._file.write_function(f, t)

    def close(self) -> None:
        self._file.close()


# -- 2-D tables (triangles) ---------------------------------------------------------------
def _cell_name(mesh) -> str:
    return mesh.topology.cell_name() if hasattr(mesh.topology, "cell_name") else \
        dolfinx.cpp.mesh.to_string(mesh.topology.cell_type)


def space_on(mesh, family: str, degree: int, shape: tuple = ()):
    """A Lagrange space ("CG" or "DG") on any mesh's cell; `shape` (2,) for a vector field."""
    cell = _cell_name(mesh)
    with jit():
        if BASIX_UFL:
            el = _basix_ufl.element("Lagrange", cell, degree, discontinuous=family == "DG",
                                    shape=shape or None)
        elif shape:
            el = ufl.VectorElement(family, cell, degree, dim=shape[0])
        else:
            el = ufl.FiniteElement(family, cell, degree)
        return _space(mesh, el)


def cell_vertex_coordinates(mesh) -> np.ndarray:
    """(cells, 3, 2) the vertex coordinates of every local triangle (ghosts too), in dofmap order."""
    g = np.asarray(_adjacency_array(mesh.geometry.dofmap), dtype=np.int64).reshape(-1, 3)
    return mesh.geometry.x[:, :2][g]


def cell_areas(mesh) -> np.ndarray:
    x = cell_vertex_coordinates(mesh)
    return 0.5 * np.abs((x[:, 1, 0] - x[:, 0, 0]) * (x[:, 2, 1] - x[:, 0, 1])
                        - (x[:, 2, 0] - x[:, 0, 0]) * (x[:, 1, 1] - x[:, 0, 1]))


def exterior_facets(mesh) -> np.ndarray:
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim - 1, tdim)
    return np.asarray(_mesh.exterior_facet_indices(mesh.topology), dtype=np.int32)


def vertex_to_node(mesh) -> np.ndarray:
    """Topology vertex → geometry node of a P1 mesh (a cell's vertices and nodes come in the same order)."""
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim, 0)
    c2v = _adjacency_array(mesh.topology.connectivity(tdim, 0)) if not BASIX_UFL else \
        mesh.topology.connectivity(tdim, 0).array
    nodes = _adjacency_array(mesh.geometry.dofmap)
    out = np.full(mesh.topology.index_map(0).size_local + mesh.topology.index_map(0).num_ghosts, -1, np.int64)
    out[np.asarray(c2v, dtype=np.int64)] = nodes
    return out


def facet_vertices(mesh, facets: np.ndarray) -> np.ndarray:
    """(facets, 2, 2) the end points of the given facets of a triangle mesh."""
    mesh.topology.create_connectivity(1, 0)
    f2v = mesh.topology.connectivity(1, 0)
    v = np.array([f2v.links(int(f)) for f in facets], dtype=np.int64).reshape(-1, 2)
    return mesh.geometry.x[vertex_to_node(mesh)[v.ravel()], :2].reshape(-1, 2, 2)


def ds_measure(mesh, facet_tags):
    return ufl.Measure("ds", domain=mesh, subdomain_data=facet_tags)


def write_xdmf_mesh_tags(path: str, mesh, tags) -> None:
    """The mesh and its facet tags in one XDMF file (beside the fields)."""
    with _io.XDMFFile(mesh.comm, path, "w") as f:
        f.write_mesh(mesh)
        mesh.topology.create_connectivity(1, 2)
        f.write_meshtags(tags, mesh.geometry) if BASIX_UFL else f.write_meshtags(tags)


_VECTORS: dict = {}


def assemble_vector_array(compiled) -> np.ndarray:
    """The assembled linear form as the local array of a cached PETSc vector (owned entries complete)."""
    b = _VECTORS.get(id(compiled))
    if b is None:
        b = _VECTORS[id(compiled)] = (create_vector(compiled), compiled)
    assemble_vector_into(b[0], compiled)
    return b[0].getArray(readonly=True)


def assemble_scalar(compiled) -> float:
    """A functional summed over the ranks."""
    value = _fem.assemble_scalar(compiled)
    mesh = compiled.mesh
    return float(mesh.comm.allreduce(value, op=MPI.SUM))


def interpolate_expression(f, expr) -> None:
    """f ← the UFL expression at f's interpolation points."""
    ip = f.function_space.element.interpolation_points
    ip = ip() if callable(ip) else ip
    with jit():
        f.interpolate(_fem.Expression(expr, ip))


def trapezoid(y, x) -> float:
    """∫ y dx by the trapezoidal rule: numpy.trapezoid (numpy 2, Debian 13; numpy.trapz is deprecated
    there) or numpy.trapz (numpy 1.24, Debian 12)."""
    rule = getattr(np, "trapezoid", None) or np.trapz
    return float(rule(y, x))
