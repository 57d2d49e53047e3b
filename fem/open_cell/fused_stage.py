r"""One compiled call per Runge–Kutta stage: u̇ = M⁻¹ b(u) for explicit DG.

The UFL forms of `fem.core.forms` stay the single source of truth.  FFCx compiles them, and
its kernels (`tabulate_tensor`, one per integral type) are called here from one numba
loop instead of DOLFINx's assembler.  In one dimension the right-hand side of a cell
K = [x_l, x_r] gathers three parts,

    b_K = (cell integral over K) + (facet at x_l) + (facet at x_r),

where a facet is interior (its kernel returns the parts of both neighbours: the left cell
is "+", the right cell "−") or a boundary facet (the exterior kernel).  Each facet is
tabulated once; each cell then adds its cell, left and right parts in that fixed order
and applies its own block of the inverse mass matrix, u̇_K = M_K⁻¹ b_K.  A cell's rate so
depends only on its own and its neighbours' values, through a fixed sequence of
floating-point operations: the same on any number of ranks.  A rank tabulates the facets
it shares with a ghost cell itself, so no reverse scatter is needed.  M_K is the mass
form's own cell kernel, inverted once.

The outflow rate Q(R(0)), the extra entry of the explicit state, is a functional
∫ Q(R) ds tabulated on the facet at x = 0 in the same call, so every stage is one call.

DOLFINx's assembler stays the reference path (`scheme.assembler = "dolfinx"`);
`tests/test_fused.py` checks the two against each other to 1e-14.
"""
from __future__ import annotations

import logging

import numba
import numpy as np
import ufl

from fem.core import compat
from fem.core.kernels import address as _address, kernel_address, tabulate as _tabulate  # noqa: F401
from fem.open_cell.discretisation import R_FIELD, Discretisation

log = logging.getLogger(__name__)

_PLUS, _MINUS = 0, 1


@numba.njit(cache=True)
def _tabulate_cells(kernel, coords, size):
    """The kernel of a coefficient-free form on each cell of coords: (cells, size)."""
    out = np.zeros((coords.shape[0], size))
    w = np.zeros(1)
    local = np.zeros(2, dtype=np.int32)
    perm = np.zeros(2, dtype=np.uint8)
    for i in range(coords.shape[0]):
        _tabulate(kernel, _address(out) + 8 * size * i, _address(w), _address(w),
                  _address(coords) + 8 * coords.shape[1] * i, _address(local), _address(perm))
    return out


@numba.njit(cache=True, error_model="numpy")
def _stage(u, f, consts, cell_kernel, exterior_kernel, interior_kernel, outflow_kernel, has_cell, block,
           dofs, coords, order, neighbours, vertex_local, contiguous, minv_ref, inv_size, is_R, outflow_cell,
           outflow_slot, work, iwork):
    """f[dofs of K] = M_K⁻¹ b_K(u) for every owned cell K, swept along x; returns the largest
    rate of R.

    order: the owned cells sorted by x; neighbours[K] = (left cell, right cell), −1 at a
    boundary; vertex_local[K] = (local index of K's left vertex, of its right vertex);
    contiguous[K]: K's dofs are consecutive, its right neighbour's follow them and its
    coordinates are the next row (then the facet kernel reads u and coords in place);
    M_K⁻¹ = minv_ref / |K| (inv_size[K] = 1/|K|).  `block` is a tuple of m entries: its length,
    the dofs per cell, is a compile-time constant, so the small loops are unrolled (2× faster
    than with m a run-time number).  The kernels are called through data addresses, so that
    the loop holds no array views (no reference counting per cell).  work (≥ 9m + 2g + 1
    doubles) and iwork (4 int32, the last two zero: the quadrature permutations) are
    preallocated work space."""
    m = len(block)
    g = coords.shape[1]
    w = work[:m]
    b = work[m:2 * m]
    w2 = work[2 * m:4 * m]
    facets = work[4 * m:8 * m].reshape((2, 2 * m))   # the facets at x_l and x_r of the cell
    c2 = work[8 * m:8 * m + 2 * g]
    Q = work[8 * m + 2 * g:8 * m + 2 * g + 1]
    local = iwork[:2]
    perm = iwork[2:4]
    # data addresses as signed integers (uintp + int would be a float in numba)
    pw, pb, pw2, pc2 = _address(w), _address(b), _address(w2), _address(c2)
    pconsts, pcoords, pperm, plocal = _address(consts), _address(coords), _address(perm), _address(local)
    pfacets, pQ, pu = _address(facets), _address(Q), _address(u)
    rate = -np.inf
    previous = -1
    at_left, at_right = 0, 1                     # the rows of `facets` that hold the facets at x_l and x_r
    for i in range(order.shape[0]):
        K = order[i]
        reuse = previous >= 0 and neighbours[K, 0] == previous
        if reuse:                                # the facet at x_l was the last cell's facet at x_r
            at_left, at_right = at_right, at_left
        for side in range(1 if reuse else 0, 2):
            row = at_left if side == 0 else at_right
            left = neighbours[K, 0] if side == 0 else K
            right = K if side == 0 else neighbours[K, 1]
            for j in range(2 * m):
                facets[row, j] = 0.0
            if side == 1 and contiguous[K]:      # K and its right neighbour are consecutive in u and coords
                local[0] = vertex_local[K, 1]
                local[1] = vertex_local[right, 0]
                _tabulate(interior_kernel, pfacets + 16 * m * row, pu + 8 * dofs[K, 0], pconsts,
                          pcoords + 8 * g * K, plocal, pperm)
            elif left >= 0 and right >= 0:       # interior: left cell "+", right cell "−"
                for j in range(m):
                    w2[j] = u[dofs[left, j]]
                    w2[m + j] = u[dofs[right, j]]
                for j in range(g):
                    c2[j] = coords[left, j]
                    c2[g + j] = coords[right, j]
                local[0] = vertex_local[left, 1]
                local[1] = vertex_local[right, 0]
                _tabulate(interior_kernel, pfacets + 16 * m * row, pw2, pconsts, pc2, plocal, pperm)
            else:                                # a boundary facet of the cell alone
                cell = left if left >= 0 else right
                local[0] = vertex_local[cell, 1] if left >= 0 else vertex_local[cell, 0]
                for j in range(m):
                    w2[j] = u[dofs[cell, j]]
                _tabulate(exterior_kernel, pfacets + 16 * m * row + (0 if left >= 0 else 8 * m), pw2, pconsts,
                          pcoords + 8 * g * cell, plocal, pperm)
        if contiguous[K]:                        # K's own values, read in place
            pK = pu + 8 * dofs[K, 0]
        else:
            for j in range(m):
                w[j] = u[dofs[K, j]]
            pK = pw
        for j in range(m):
            b[j] = 0.0
        if has_cell:
            _tabulate(cell_kernel, pb, pK, pconsts, pcoords + 8 * g * K, plocal, pperm)
        for j in range(m):                       # K is "−" at its facet x_l and "+" at x_r
            b[j] = (b[j] + facets[at_left, m + j]) + facets[at_right, j]
        for r in range(m):
            s = 0.0
            for j in range(m):
                s += minv_ref[r, j] * b[j]
            s *= inv_size[K]
            f[dofs[K, r]] = s
            if is_R[r] and s > rate:
                rate = s
        if K == outflow_cell:
            local[0] = vertex_local[K, 0]
            Q[0] = 0.0
            _tabulate(outflow_kernel, pQ, pK, pconsts, pcoords + 8 * g * K, plocal, pperm)
            f[outflow_slot] = Q[0]
        previous = K
    return rate


@numba.njit(cache=True)
def _packed_stage(u, f, ints, floats, meta, block, work, iwork):
    """`_stage` on arrays packed into one int32 and one float64 array, meta an int64 array:
    a call with eight arguments costs microseconds less to dispatch than one with twenty."""
    m = len(block)
    cell_k, exterior_k, interior_k, outflow_k = meta[0], meta[1], meta[2], meta[3]
    has_cell, outflow_cell, outflow_slot, owned, cells, nconsts = meta[4], meta[5], meta[6], meta[7], meta[8], meta[9]
    i0 = cells * m
    i1 = i0 + owned
    i2 = i1 + 2 * owned
    i3 = i2 + 2 * cells
    i4 = i3 + m
    dofs = ints[:i0].reshape((cells, m))
    order = ints[i0:i1]
    neighbours = ints[i1:i2].reshape((owned, 2))
    vertex_local = ints[i2:i3].reshape((cells, 2))
    is_R = ints[i3:i4]
    contiguous = ints[i4:i4 + owned]
    f0 = 6 * cells
    f1 = f0 + m * m
    f2 = f1 + owned
    coords = floats[:f0].reshape((cells, 6))
    minv_ref = floats[f0:f1].reshape((m, m))
    inv_size = floats[f1:f2]
    consts = floats[f2:f2 + nconsts]
    return _stage(u, f, consts, cell_k, exterior_k, interior_k, outflow_k, has_cell != 0, block, dofs, coords,
                  order, neighbours, vertex_local, contiguous, minv_ref, inv_size, is_R, outflow_cell, outflow_slot,
                  work, iwork)


class FusedRHS:
    """The explicit DG right-hand side u̇ = M⁻¹ b(u), and Q(R(0)), in one compiled call."""

    def __init__(self, disc: Discretisation, outflow_slot: int | None):
        form = compat.cpp_form(disc.rhs_form)
        if len(form.coefficients) != 1 or not compat.same_function(form.coefficients[0], disc.u):
            raise ValueError("FusedRHS needs a right-hand side whose only coefficient is u")
        kernels = compat.integral_kernels(disc.rhs_form)
        if 1 not in kernels and 2 not in kernels:
            raise ValueError("FusedRHS needs the facet integrals of an upwind DG form")
        self.consts = compat.form_constants(disc.rhs_form)
        if self.consts.size == 0:
            self.consts = np.zeros(1)
        mesh = disc.mesh
        self.dofs = np.ascontiguousarray(compat.cell_dofs(disc.W), dtype=np.int32)    # owned cells, then ghosts
        nodes, x = compat.geometry_nodes(mesh)
        nodes = nodes[: len(self.dofs)]
        self.coords = np.ascontiguousarray(x[nodes].reshape(len(nodes), -1))           # (cells, 2·3)
        if self.coords.shape[1] != 6:
            raise ValueError("FusedRHS: expected 2 geometry nodes of 3 coordinates per cell")
        owned = disc.ncells
        self.order, self.neighbours, self.vertex_local, at_zero = self._chain(nodes, x[:, 0], owned, disc.cell.L)
        m = self.dofs.shape[1]
        mass = compat.integral_kernels(disc.mass_form)[0]
        blocks = _tabulate_cells(kernel_address(mass), self.coords[:owned], m * m).reshape(owned, m, m)
        # M_K = |K| M_ref, M_ref the mass kernel on the unit cell [0, 1] (the same on every rank, so
        # that a cell's rate does not depend on the partition); checked on every cell
        size = np.abs(np.diff(x[nodes[:owned], 0], axis=1))[:, 0]
        unit = np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0]])
        reference = _tabulate_cells(kernel_address(mass), unit, m * m).reshape(m, m)
        if owned and not np.allclose(blocks, size[:, None, None] * reference, rtol=1e-13, atol=0.0):
            raise ValueError("FusedRHS: the cell mass matrices are not multiples of one reference block")
        self.minv_ref = np.ascontiguousarray(np.linalg.inv(reference))
        self.inv_size = np.ascontiguousarray(1.0 / size)
        R_mask = np.zeros(len(disc.u.x.array), dtype=np.bool_)
        R_mask[disc.sub[R_FIELD][1]] = True
        layout = R_mask[self.dofs[:owned]]
        if owned and not np.all(layout == layout[0]):
            raise ValueError("FusedRHS: the cells do not share one dof layout")
        self.is_R = np.ascontiguousarray(layout[0] if owned else np.zeros(m, dtype=np.bool_))
        self.outflow_cell = at_zero if outflow_slot is not None else -1
        self.outflow_slot = -1 if outflow_slot is None else int(outflow_slot)
        R = ufl.split(disc.u)[R_FIELD]
        self.outflow_form = compat.compile_form(disc.cell.model.flux(R) * ufl.ds(domain=mesh), disc.timer)
        any_kernel = next(iter(kernels.values()))         # a stand-in where a form has no such integral
        self.kernels = tuple(kernel_address(k) for k in (
            kernels.get(0, any_kernel), kernels.get(1, any_kernel), kernels.get(2, any_kernel),
            compat.integral_kernels(self.outflow_form)[1]))
        self.has_cell = 0 in kernels
        self.block = (0,) * m
        right = self.neighbours[:, 1]
        consecutive = np.all(np.diff(self.dofs, axis=1) == 1, axis=1)
        self.contiguous = ((right == np.arange(owned) + 1) & consecutive[:owned]
                           & (self.dofs[np.maximum(right, 0), 0] == self.dofs[:owned, 0] + m))
        self.contiguous &= consecutive[np.maximum(right, 0)]
        self.ints = np.concatenate([a.ravel() for a in (self.dofs, self.order, self.neighbours, self.vertex_local,
                                                          self.is_R.astype(np.int32),
                                                          self.contiguous.astype(np.int32))]).astype(np.int32)
        self.floats = np.concatenate([a.ravel() for a in (self.coords, self.minv_ref, self.inv_size, self.consts)])
        self.meta = np.array([*self.kernels, int(self.has_cell), self.outflow_cell, self.outflow_slot, owned,
                              len(self.dofs), len(self.consts)], dtype=np.int64)
        self.work = np.zeros(9 * m + 2 * 6 + 1)
        self.iwork = np.zeros(4, dtype=np.int32)

    def reference_layout(self, disc: Discretisation) -> np.ndarray:
        """The reference position r ∈ [0, 1] of each element dof (the cell's geometry node 0 at
        r = 0), read off an owned cell; with `is_R`, the element layout `on_vertices` uses."""
        to_field = np.full(len(disc.u.x.array), -1.0)
        for i in disc.sub:
            V, to_W = disc.sub[i]
            to_field[to_W] = compat.dof_x(V)
        x0, x1 = self.coords[0, 0], self.coords[0, 3]
        return (to_field[self.dofs[0]] - x0) / (x1 - x0)

    def on_vertices(self, vertices: np.ndarray, outflow: bool = True) -> "FusedRHS":
        """The same stage (the same FFCx kernels) on another mesh of the cell, given by its
        sorted vertices, in the canonical layout: cell c = [x_c, x_c+1] holds the dofs
        c·m … c·m + m − 1 in element order, its geometry node 0 at x_c, and the outflow
        entry (if any) follows the last cell.  Serial: no ghosts.  An adaptive mesh
        (`fem.open_cell.refine`) builds one per regrid; the forms stay compiled once."""
        x = np.asarray(vertices, dtype=float)
        cells = len(x) - 1
        if cells < 1 or not np.all(np.diff(x) > 0.0):
            raise ValueError("FusedRHS.on_vertices: the vertices must increase")
        m = self.dofs.shape[1]
        new = object.__new__(FusedRHS)
        new.template = self                       # keeps the forms (and so the kernels) alive
        new.consts, new.minv_ref, new.is_R = self.consts, self.minv_ref, self.is_R
        new.kernels, new.has_cell, new.block, new.outflow_form = self.kernels, self.has_cell, self.block, self.outflow_form
        new.dofs = np.arange(cells * m, dtype=np.int32).reshape(cells, m)
        new.coords = np.zeros((cells, 6))
        new.coords[:, 0], new.coords[:, 3] = x[:-1], x[1:]
        new.order = np.arange(cells, dtype=np.int32)
        c = np.arange(cells, dtype=np.int32)
        new.neighbours = np.stack([c - 1, np.where(c + 1 < cells, c + 1, -1)], axis=1).astype(np.int32)
        new.vertex_local = np.tile(np.array([0, 1], dtype=np.int32), (cells, 1))
        new.inv_size = 1.0 / np.diff(x)
        new.outflow_cell = 0 if outflow else -1
        new.outflow_slot = cells * m if outflow else -1
        new.contiguous = new.neighbours[:, 1] >= 0
        new.ints = np.concatenate([a.ravel() for a in (new.dofs, new.order, new.neighbours, new.vertex_local,
                                                         new.is_R.astype(np.int32),
                                                         new.contiguous.astype(np.int32))]).astype(np.int32)
        new.floats = np.concatenate([a.ravel() for a in (new.coords, new.minv_ref, new.inv_size, new.consts)])
        new.meta = np.array([*new.kernels, int(new.has_cell), new.outflow_cell, new.outflow_slot, cells, cells,
                             len(new.consts)], dtype=np.int64)
        new.work = np.zeros(9 * m + 2 * 6 + 1)
        new.iwork = np.zeros(4, dtype=np.int32)
        return new

    @staticmethod
    def _chain(nodes, node_x, owned, length):
        """The owned cells sorted by x, each cell's (left, right) neighbour among the local
        cells (−1 at x = 0 or x = L), the local index of each cell's (left, right) vertex, and
        the owned cell at x = 0 (−1 if none)."""
        cx = node_x[nodes]                                   # (cells, 2)
        left_pos = np.argmin(cx, axis=1)
        cells = np.arange(len(nodes))
        left_node, right_node = nodes[cells, left_pos], nodes[cells, 1 - left_pos]
        cell_left_of = np.full(len(node_x), -1, dtype=np.int64)     # the cell whose right vertex is the node
        cell_right_of = np.full(len(node_x), -1, dtype=np.int64)    # the cell whose left vertex is the node
        cell_left_of[right_node] = cells
        cell_right_of[left_node] = cells
        neighbours = np.stack([cell_left_of[left_node], cell_right_of[right_node]], axis=1)[:owned]
        ends = np.concatenate([cx[:owned].min(axis=1)[neighbours[:, 0] < 0], cx[:owned].max(axis=1)[neighbours[:, 1] < 0]])
        if not np.all((ends == 0.0) | (ends == length)):
            raise ValueError("FusedRHS: an owned cell has no neighbour inside the cell (ghost cells missing)")
        vertex_local = np.stack([left_pos, 1 - left_pos], axis=1).astype(np.int32)
        order = np.argsort(cx[:owned].min(axis=1), kind="stable").astype(np.int32)
        zero = np.flatnonzero(cx[:owned].min(axis=1) == 0.0)
        return (order, np.ascontiguousarray(neighbours, dtype=np.int32), np.ascontiguousarray(vertex_local),
                int(zero[0]) if len(zero) else -1)

    def __call__(self, u: np.ndarray, f: np.ndarray) -> float:
        """f ← M⁻¹ b(u) on the owned dofs (and Q(R(0)) in its slot); u holds the owned values, then
        the ghosts.  Returns the largest rate of R (−inf without cells)."""
        return _packed_stage(u, f, self.ints, self.floats, self.meta, self.block, self.work, self.iwork)
