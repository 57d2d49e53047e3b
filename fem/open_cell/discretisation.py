"""Spaces, unknowns and compiled forms of one scheme on one mesh.

A scene builds exactly one `Discretisation`: the mixed space (h̃, R), the forms
its time stepper needs (explicit: the right-hand side and the mass matrix;
implicit: the residual and its Jacobian), and nothing else.
"""
from __future__ import annotations

import logging
import numpy as np
import ufl
from mpi4py import MPI

from fem.core import compat, forms
from fem.model import OpenCell
from fem.open_cell.scene import Scheme

log = logging.getLogger(__name__)

H_TILDE, R_FIELD = 0, 1
FIELD_NAMES = {H_TILDE: "h_tilde", R_FIELD: "R"}


class Discretisation:
    """The mixed FE space of (h̃, R) and the forms of one scheme."""

    def __init__(self, cell: OpenCell, mesh, scheme: Scheme, timer: dict, R_in: float = 0.0):
        self.cell, self.mesh, self.scheme, self.timer = cell, mesh, scheme, timer
        self.R_in = float(R_in)             # the inflow layer R(L, t)
        family = "DG" if scheme.family == "dg" else "CG"
        self.W = compat.mixed_space(mesh, family, scheme.degree, timer=timer)
        self.u = compat.function(self.W, "u")
        self.n_owned = compat.owned_size(self.W)
        self.ncells = compat.owned_cells(mesh)
        self.h_min = self._h_min()
        self.dt = compat.constant(mesh, 1.0)
        self.shift = compat.constant(mesh, 1.0)
        self.sub = {i: compat.sub_space(self.W, i) for i in (H_TILDE, R_FIELD)}
        self.R_dofs = self.sub[R_FIELD][1][self.sub[R_FIELD][1] < self.n_owned]
        self._R_block = self._regular_block(self.R_dofs)
        self.h_dofs = self.sub[H_TILDE][1][self.sub[H_TILDE][1] < self.n_owned]
        self.outflow_dof = self._outflow_dof()  # empty except on the rank that owns x = 0
        self.bcs = []
        if scheme.family == "supg":
            L, tol = cell.L, 1e-6 * self.h_min   # only the boundary node, on any graded mesh
            self.bcs = [compat.dirichlet_constant(self.W, H_TILDE, lambda x: np.abs(x[0]) < tol),
                        compat.dirichlet_constant(self.W, R_FIELD, lambda x: np.abs(x[0] - L) < tol, self.R_in)]
        w = ufl.TestFunction(self.W)
        # ∫φ_j dx of every owned dof: exact integrals and cell means of both fields
        self.weights = self._vector_array((ufl.split(w)[H_TILDE] + ufl.split(w)[R_FIELD]) * ufl.dx)
        if self._R_block is not None:
            self._w_cells = self.weights.reshape(-1, self._R_block[0])
        self._build_forms(w)

    # -- geometry -----------------------------------------------------------------
    def _h_min(self) -> float:
        xv = compat.cell_vertex_x(self.mesh, self.ncells)
        local = float(np.min(xv[:, 1] - xv[:, 0])) if len(xv) else np.inf
        return self.mesh.comm.allreduce(local, op=MPI.MIN)

    def _outflow_dof(self) -> np.ndarray:
        """The R dof whose value is the trace at x = 0: the leftmost node of the cell at x = 0
        (the vertex node for degree ≥ 1, the cell value for DG-P0)."""
        VR, to_W = self.sub[R_FIELD]
        xv = compat.cell_vertex_x(self.mesh, self.ncells)
        first = np.flatnonzero(xv[:, 0] == 0.0)
        if len(first) == 0:
            return np.zeros(0, dtype=np.int32)
        dofs = compat.cell_dofs(VR, self.ncells)[first[0]]
        dof = to_W[dofs[np.argmin(compat.dof_x(VR)[dofs])]]
        return np.array([dof], dtype=np.int32) if dof < self.n_owned else np.zeros(0, dtype=np.int32)

    # -- forms --------------------------------------------------------------------
    def _build_forms(self, w) -> None:
        model, s = self.cell.model, self.scheme
        if s.family == "dg" and s.explicit:
            self.rhs_form = compat.compile_form(-forms.dg_residual(model, self.u, None, w, self.mesh, self.R_in),
                                                self.timer)
            trial = ufl.TrialFunction(self.W)
            self.mass_form = compat.compile_form(forms.mass_form(trial, w), self.timer)
            return
        self.u_dot = compat.function(self.W, "u_dot")
        if s.family == "dg":
            F = forms.dg_residual(model, self.u, self.u_dot, w, self.mesh, self.R_in)
        else:
            F = forms.supg_residual(model, self.u, self.u_dot, w, self.mesh, self.dt, s.degree)
        self.residual_form = compat.compile_form(F, self.timer)
        self.jacobian_form = compat.compile_form(forms.jacobian(F, self.u, self.u_dot, self.shift), self.timer)

    def _vector_array(self, linear_form) -> np.ndarray:
        compiled = compat.compile_form(linear_form, self.timer)
        b = compat.create_vector(compiled)
        compat.assemble_vector_into(b, compiled)
        return b.getArray(readonly=True)[: self.n_owned].copy()

    # -- state --------------------------------------------------------------------
    def set_initial(self, R0=0.0) -> None:
        """h̃(x, 0) = ηx and R(x, 0) = R0 (a number, or a function of an array of x), field by
        field through the collapsed sub-spaces (nodal interpolation)."""
        R0_of = R0 if callable(R0) else (lambda x, c=float(R0): np.full(np.shape(x), c))
        initial = {H_TILDE: lambda x: self.cell.model.h_tilde_initial(x[0]),
                   R_FIELD: lambda x: R0_of(x[0])}
        for i, expr in initial.items():
            V, dofs = self.sub[i]
            f = compat.function(V)
            compat.interpolate(f, expr)
            self.u.x.array[dofs] = f.x.array
        if self.bcs:                     # strong inflow values (R0 meets R(L) = R_in)
            compat.apply_bc_values(self.u, self.bcs)
        compat.scatter_forward(self.u)

    def _regular_block(self, R_dofs: np.ndarray):
        """(block, offset, k) if the owned dofs come cell by cell as [h̃ dofs, R dofs] (DG),
        so that R is a strided view of the state; None otherwise."""
        k = self.scheme.degree + 1
        block = 2 * k
        ok = self.scheme.family == "dg" and self.n_owned % block == 0 and len(R_dofs) * 2 == self.n_owned
        if ok:
            expected = (np.arange(self.n_owned // block)[:, None] * block + k + np.arange(k)).ravel()
            ok = bool(np.array_equal(R_dofs, expected))
        # the same choice on every rank: the collective calls of the stepper depend on it
        ok = self.mesh.comm.allreduce(ok, op=MPI.LAND)
        return (block, k, k) if ok else None

    def R_cell_dofs(self) -> np.ndarray:
        """(owned cells, k) the W dofs of R in each owned cell, sorted by x (DG)."""
        VR, mR = self.sub[R_FIELD]
        cd = compat.cell_dofs(VR, self.ncells)
        order = np.argsort(compat.dof_x(VR)[cd], axis=1)
        return mR[np.take_along_axis(cd, order, axis=1)]

    def R_values(self, owned_array: np.ndarray) -> np.ndarray:
        """The owned R values, in the order of R_dofs (a view, without copy, where possible)."""
        if self._R_block is not None:
            block, off, k = self._R_block
            return owned_array[: self.n_owned].reshape(-1, block)[:, off:off + k]
        return owned_array[self.R_dofs]

    def speed_bound(self, R_top: float, dR: float = 0.0) -> float:
        """Largest characteristic speed max(E, v(R_top + dR)) (v grows with R)."""
        vmax = float(self.cell.model.speed(max(R_top, 0.0) + dR))
        return max(vmax, self.cell.model.exchange.max_rate())

    def max_speed(self, owned_array: np.ndarray, dR: float = 0.0) -> float:
        """Largest characteristic speed over the cell, from the state (collective)."""
        R = self.R_values(owned_array)
        local = float(np.max(R)) if R.size else -np.inf
        return self.speed_bound(self.mesh.comm.allreduce(local, op=MPI.MAX), dR)

    @property
    def growth_rate(self) -> float:
        """dR/dt from the erosion of a heap at θ_max: η v_uh (the predictor of the CFL control)."""
        return self.cell.eta * self.cell.model.exchange.max_rate()

    def outflow_rate_local(self, owned_array: np.ndarray) -> float:
        """Q(R(0)) on the rank that owns the outflow dof, 0 elsewhere."""
        if len(self.outflow_dof) == 0:
            return 0.0
        return float(self.cell.model.flux(owned_array[self.outflow_dof[0]]))

    def integrals(self, owned_array: np.ndarray) -> tuple[float, float]:
        """(∫h̃ dx, ∫R dx) of a state, exact for Lagrange elements."""
        loc = self.local_integrals(owned_array)
        return tuple(self.mesh.comm.allreduce(loc, op=MPI.SUM)) if self.mesh.comm.size > 1 else tuple(loc)

    def local_integrals(self, owned_array: np.ndarray) -> np.ndarray:
        a = owned_array[: self.n_owned]
        if self._R_block is not None:
            block, off, k = self._R_block
            cells = a.reshape(-1, block)
            return np.array([np.sum(cells[:, :off] * self._w_cells[:, :off]),
                             np.sum(cells[:, off:off + k] * self._w_cells[:, off:off + k])])
        return np.array([np.dot(self.weights[self.h_dofs], a[self.h_dofs]),
                         np.dot(self.weights[self.R_dofs], a[self.R_dofs])])
