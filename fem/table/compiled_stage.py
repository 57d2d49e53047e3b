r"""The layer's transport on triangles in one compiled call: FFCx's kernels in a numba loop.

The R equation of a table (`fem.table.scheme`) is the UFL form

    b(w) = −A(R; w) + ∫ (exchange + source) w,

A the upwind transport of `fem.core.forms.dg_transport`: a cell integral, an interior-facet integral
(the upwind flux) and an exterior-facet integral on each open side.  DOLFINx assembles it into a
vector, and the surface then applies the inverse mass of each triangle (P0: 1/|T|; P1:
|T|⁻¹(12 I − 3·11ᵀ)).  That assembly is four fifths of a 2-D stage
(`benchmarks/table_profile.py`).  Here FFCx's own kernels of the same form are called from one
numba loop, as `fem.open_cell.fused_stage` does on the interval:

1. every interior facet that touches an owned triangle is tabulated once, both sides ("+" the
   first cell of the facet, "−" the second, as DOLFINx orders them), into a buffer;
2. every open-side facet of an owned triangle is tabulated into the same buffer; the sum of its
   entries is minus the outflow through it (Σ w = 1 on a triangle), so the outflow of each side is
   the form's own boundary term at the form's own quadrature, and the mass balance is exact to
   round-off (a separate functional Q(R) max(s·n, 0) ds, whose estimated quadrature degree is one
   less, left 2·10⁻⁸ of the poured mass unbalanced on DG-P1);
3. each owned triangle T then adds its cell integral and the parts of its three facets in its
   local facet order, and applies its inverse mass block: dR_T = M_T⁻¹ b_T.

A triangle's rate so depends on its own and its neighbours' values only, through a fixed sequence
of operations.  A rank tabulates the facets it shares with a ghost triangle itself, so nothing is
scattered back.  The coefficients are gathered from the Functions' arrays (ghosts included) in
the order and layout the kernels read (the interior-facet layout: each coefficient's "+" values,
then its "−" values), the facet quadrature permutations as DOLFINx passes them.

`tests/test_table_stage.py` checks the call against DOLFINx's assembler to 1e-14, on DG-P0 and
DG-P1, with both directions, on one and two ranks; `scheme.assembler = "dolfinx"` keeps the
assembler as the reference path of a run.
"""
from __future__ import annotations

import numba
import numpy as np

from fem.core import compat
from fem.core.kernels import address as _address, kernel_address, tabulate as _tabulate

_CELL, _EXTERIOR, _INTERIOR = 0, 1, 2


class _Packing:
    """Where each kernel input of one form comes from: an index per (local cell, packed entry)
    into the shared value buffer, and each coefficient's range of the packed entries."""

    def __init__(self, compiled, functions, slots: dict, ncells: int):
        columns, offsets = [], [0]
        for values, dofs, bs in compat.form_coefficients(compiled, functions):
            start = slots[values.ctypes.data][0]
            idx = start + (dofs[:ncells, :, None].astype(np.int64) * bs + np.arange(bs)[None, None, :])
            columns.append(idx.reshape(ncells, -1))
            offsets.append(offsets[-1] + columns[-1].shape[1])
        self.index = np.ascontiguousarray(np.concatenate(columns, axis=1) if columns
                                          else np.zeros((ncells, 1), np.int64))
        self.offsets = np.asarray(offsets, dtype=np.int64)


@numba.njit(cache=True, inline="always")
def _pack_cell(values, index, c, w):
    for j in range(index.shape[1]):
        w[j] = values[index[c, j]]


@numba.njit(cache=True, inline="always")
def _pack_pair(values, index, offsets, cp, cm, w2):
    """The interior-facet layout: coefficient k's entries of the "+" cell, then of the "−" cell."""
    for k in range(offsets.shape[0] - 1):
        lo, hi = offsets[k], offsets[k + 1]
        for j in range(lo, hi):
            w2[lo + j] = values[index[cp, j]]
            w2[hi + j] = values[index[cm, j]]


@numba.njit(cache=True, error_model="numpy")
def _transport_stage(values, dR, outflow, consts, cell_kernel, interior_kernel, exterior_kernels,
                     m, p1_mass, index, offsets, coords, interior_cells, interior_local,
                     interior_perm, exterior_cell, exterior_local, exterior_perm, exterior_side, slots, inv_area, dofs,
                     buffer, w, w2, c2, A, local, perm):
    """dR ← M⁻¹ b on the owned triangles (module doc), outflow[k] += the outflow of open side k on
    this rank's triangles; `values` holds every coefficient's local values (ghosts too)."""
    g = coords.shape[1]
    pw, pw2, pc2, pA = _address(w), _address(w2), _address(c2), _address(A)
    pconsts, pcoords, plocal, pperm = _address(consts), _address(coords), _address(local), _address(perm)
    pbuffer = _address(buffer)
    ni = interior_cells.shape[0]
    for f in range(ni):
        cp, cm = interior_cells[f, 0], interior_cells[f, 1]
        _pack_pair(values, index, offsets, cp, cm, w2)
        for j in range(g):
            c2[j] = coords[cp, j]
            c2[g + j] = coords[cm, j]
        local[0], local[1] = interior_local[f, 0], interior_local[f, 1]
        perm[0], perm[1] = interior_perm[f, 0], interior_perm[f, 1]
        for j in range(2 * m):
            buffer[2 * f * m + j] = 0.0
        _tabulate(interior_kernel, pbuffer + 16 * m * f, pw2, pconsts, pc2, plocal, pperm)
    for e in range(exterior_cell.shape[0]):
        c = exterior_cell[e]
        _pack_cell(values, index, c, w)
        local[0] = exterior_local[e]
        perm[0] = exterior_perm[e]
        row = 2 * ni + e
        for j in range(m):
            buffer[row * m + j] = 0.0
        _tabulate(exterior_kernels[exterior_side[e]], pbuffer + 8 * m * row, pw, pconsts, pcoords + 8 * g * c,
                  plocal, pperm)
        total = 0.0
        for j in range(m):
            total += buffer[row * m + j]
        outflow[exterior_side[e]] -= total
    local[0], perm[0] = 0, 0
    for c in range(slots.shape[0]):
        _pack_cell(values, index, c, w)
        for j in range(m):
            A[j] = 0.0
        _tabulate(cell_kernel, pA, pw, pconsts, pcoords + 8 * g * c, plocal, pperm)
        for k in range(slots.shape[1]):
            s = slots[c, k]
            if s >= 0:
                for j in range(m):
                    A[j] += buffer[s * m + j]
        if p1_mass:                           # the P1 mass block |T|/12 (I + 11ᵀ), inverted
            total = (A[0] + A[1]) + A[2]
            for j in range(m):
                dR[dofs[c, j]] = (12.0 * A[j] - 3.0 * total) * inv_area[c]
        else:
            for j in range(m):
                dR[dofs[c, j]] = A[j] * inv_area[c]


class FusedTransport:
    """dR/dt of a table's layer from the compiled R form, in one numba call (module doc).

    `surface` is a `fem.table.scheme.TableScheme`; its Functions (R, the direction, the exchange, the source)
    must hold the stage's state, ghosts updated, when the call is made."""

    def __init__(self, surface):
        form = surface.rhs_R
        kernels = compat.integral_kernels_by_id(form)
        open_tags = list(surface.sides.open_tags)
        if set(kernels) - {_CELL, _EXTERIOR, _INTERIOR} or _CELL not in kernels or _INTERIOR not in kernels:
            raise ValueError("FusedTransport needs the cell and interior-facet integrals of the upwind form")
        if set(kernels[_CELL]) != {-1} or set(kernels[_INTERIOR]) != {-1}:
            raise ValueError("FusedTransport: cell and interior-facet integrals over subdomains are not supported")
        if set(kernels.get(_EXTERIOR, {})) != set(open_tags):
            raise ValueError("FusedTransport: the exterior-facet integrals must be the open sides")
        mesh = surface.mesh
        self.forms = [form]                                        # keep the kernels alive
        owned = surface.ncells
        nodes, x = compat.geometry_nodes(mesh)
        ncells = len(nodes)
        self.coords = np.ascontiguousarray(x[nodes].reshape(ncells, -1))        # (local cells, 3·3)
        # one buffer for every coefficient of both forms
        functions = [getattr(surface, a) for a in ("R", "exch", "f", "h", "grad_h") if hasattr(surface, a)]
        arrays = {}
        for compiled in self.forms:
            for values, _, _ in compat.form_coefficients(compiled, functions):
                arrays.setdefault(values.ctypes.data, values)
        slots, start = {}, 0
        for key, values in arrays.items():
            slots[key] = (start, values)
            start += len(values)
        self._sources = [(lo, lo + len(v), v) for lo, v in slots.values()]
        self.values = np.zeros(max(start, 1))
        pack = _Packing(form, functions, slots, ncells)
        self.index, self.offsets = pack.index, pack.offsets
        consts = [compat.form_constants(f) for f in self.forms]
        if any(c.size for c in consts):
            raise ValueError("FusedTransport: forms with constants are not supported")
        self.consts = np.zeros(1)
        # the facets: interior ones touching an owned triangle, open-side ones of owned triangles
        c2f, f2c_off, f2c = compat.cell_facet_topology(mesh)
        needs = [compat.needs_facet_permutations(f) for f in self.forms]
        perms = compat.facet_permutations(mesh) if any(needs) else np.zeros(c2f.size, np.uint8)
        nf = c2f.shape[1]
        count = np.diff(f2c_off)
        interior = np.flatnonzero(count == 2)
        pair = np.stack([f2c[f2c_off[interior]], f2c[f2c_off[interior] + 1]], axis=1)
        keep = (pair < owned).any(axis=1)
        interior, pair = interior[keep], pair[keep]
        local = np.stack([self._local_facet(c2f, pair[:, k], interior) for k in range(2)], axis=1)
        self.interior_cells = np.ascontiguousarray(pair, dtype=np.int64)
        self.interior_local = np.ascontiguousarray(local, dtype=np.int32)
        self.interior_perm = np.ascontiguousarray(perms[pair * nf + local], dtype=np.uint8)
        ext_facets, ext_side = [], []
        for k, t in enumerate(open_tags):
            fs = np.asarray(surface.facet_tags.find(t), dtype=np.int64)
            fs = fs[count[fs] == 1]
            fs = fs[f2c[f2c_off[fs]] < owned]
            ext_facets.append(fs)
            ext_side.append(np.full(len(fs), k, np.int64))
        ext_facets = np.concatenate(ext_facets) if ext_facets else np.zeros(0, np.int64)
        self.exterior_side = np.concatenate(ext_side) if ext_side else np.zeros(0, np.int64)
        self.exterior_cell = f2c[f2c_off[ext_facets]].astype(np.int64)
        self.exterior_local = self._local_facet(c2f, self.exterior_cell, ext_facets).astype(np.int32)
        self.exterior_perm = perms[self.exterior_cell * nf + self.exterior_local].astype(np.uint8)
        # each owned triangle's facet parts in its local facet order: buffer rows, −1 for none (walls)
        ni = len(interior)
        slots_ = np.full((owned, nf), -1, np.int64)
        for side in range(2):
            cells_ = self.interior_cells[:, side]
            mine = cells_ < owned
            slots_[cells_[mine], self.interior_local[mine, side]] = 2 * np.arange(ni)[mine] + side
        rows = 2 * ni + np.arange(len(self.exterior_cell))
        slots_[self.exterior_cell, self.exterior_local] = rows
        self.slots = slots_
        self.m = surface.cells_R.shape[1]
        self.p1_mass = surface.degree == 1
        self.dofs = surface.cells_R
        self.inv_area = 1.0 / surface.areas_cell
        tag_kernels = kernels.get(_EXTERIOR, {})
        any_kernel = kernels[_CELL][-1]
        self.cell_kernel = kernel_address(kernels[_CELL][-1])
        self.interior_kernel = kernel_address(kernels[_INTERIOR][-1])
        self.exterior_kernels = np.array([kernel_address(tag_kernels[t]) for t in open_tags]
                                         or [kernel_address(any_kernel)], dtype=np.int64)
        self.outflow_local = np.zeros(max(len(open_tags), 1))
        m, W = self.m, self.index.shape[1]
        self.buffer = np.zeros(max((2 * ni + len(self.exterior_cell)) * m, 1))
        self.w, self.w2 = np.zeros(W), np.zeros(2 * W)
        self.c2 = np.zeros(2 * self.coords.shape[1])
        self.A = np.zeros(max(2 * m, 1))
        self.local = np.zeros(2, np.int32)
        self.perm = np.zeros(2, np.uint8)

    @staticmethod
    def _local_facet(c2f, cells, facets) -> np.ndarray:
        """The local index of each facet in its cell."""
        hit = c2f[cells] == facets[:, None]
        if len(cells) and not np.all(hit.sum(axis=1) == 1):
            raise ValueError("FusedTransport: a facet is not a facet of its cell")
        return np.argmax(hit, axis=1)

    def __call__(self, dR: np.ndarray) -> np.ndarray:
        """dR ← the layer's rate on the owned triangles; returns this rank's outflow of each open side
        (to be summed over the ranks)."""
        for lo, hi, v in self._sources:
            self.values[lo:hi] = v
        self.outflow_local[:] = 0.0
        _transport_stage(self.values, dR, self.outflow_local, self.consts, self.cell_kernel, self.interior_kernel,
                         self.exterior_kernels, self.m, self.p1_mass, self.index, self.offsets,
                         self.coords, self.interior_cells, self.interior_local,
                         self.interior_perm, self.exterior_cell, self.exterior_local, self.exterior_perm,
                         self.exterior_side, self.slots, self.inv_area, self.dofs, self.buffer, self.w, self.w2,
                         self.c2, self.A, self.local, self.perm)
        return self.outflow_local
