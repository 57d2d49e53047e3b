"""PETSc time stepping (petsc4py TS) of a `Discretisation`.

* Explicit DG (TS "ssp", SSP Runge–Kutta): u̇ = M⁻¹ b(u), with the block-diagonal
  mass matrix inverted cell by cell once.  By default a stage is one compiled call
  (`fem.open_cell.fused_stage`: FFCx's kernels, the inverse mass blocks and Q(R(0)) in one numba loop);
  `scheme.assembler = "dolfinx"` assembles b with DOLFINx and applies M⁻¹ by MatMult.  The state
  vector carries one extra entry, the cumulative outflow ∫Q(R(0,t))dt, integrated
  by the very same Runge–Kutta stages, so the mass balance closes to round-off.
* Implicit (TS "cn", "beuler", "theta", "bdf", ...): IFunction F(u, u̇) and its
  Jacobian from ufl.derivative, Newton (SNES) with PETSc's own LU.  The outflow
  integral is a TS quadrature (exact for the θ family; for other types a
  trapezoid of the per-step values, which the summary says).
* Δt follows a CFL number against the maximal characteristic speed, reset after
  every step, and lands exactly on every output time.
* PETSc options (`-ts_type`, `-snes_monitor`, ...) reach the solvers.

The stepping itself is `fem.core.stepping.Stepper`, which the 2-D tables share; this module gives it the
open cell's TS set-up and its post-step objects: the dead zone, the subnormal flush, the positivity
limiter, the CFL control (`CellCFL`) and the records (`CellRecorder`), composed in `OpenCellControl`.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from fem.core import compat, stepping
from fem.open_cell import dead_zone, fused_stage as fused, native_rhs as native, scan
from fem.open_cell.discretisation import R_FIELD, Discretisation
from fem.core.errors import SolverError
from fem.core.stepping import MAX_STEPS, Interrupted, StepFailure, ssp_coefficient  # noqa: F401 (re-exported)

log = logging.getLogger(__name__)

QUADRATURE_TS = {"theta", "cn", "beuler"}
# Values below the smallest normal double are set to 0 after each step.  Ahead of and behind
# the avalanche the upwind schemes let h̃ and R decay geometrically towards their exact value
# 0; once they become subnormal, every kernel that touches them runs several times slower
# (stage III of the paper's case: 0.7 ms against 0.3 ms per step at 500 cells).
SUBNORMAL = np.finfo(float).tiny


@dataclass
class StepRecord:
    """What the post-step control keeps for the outputs and the diagnostics."""

    t: list = field(default_factory=list)
    Q0: list = field(default_factory=list)
    dt: list = field(default_factory=list)
    R_integral: list = field(default_factory=list)
    R_max: float = 0.0
    t_R_max: float = 0.0
    x_R_max: float = 0.0
    R_min: float = 0.0
    cfl_max: float = 0.0
    limited_cells: int = 0


def _block_inverse_mass(disc: Discretisation) -> PETSc.Mat:
    """M⁻¹ of a DG mass matrix, inverted cell block by cell block."""
    M = compat.assemble_matrix(disc.mass_form)
    offset = compat.global_offset(disc.W)
    dofs = compat.cell_dofs(disc.W, disc.ncells)             # (ncells, k) local, all owned for DG
    ncell, k = dofs.shape
    cell_of = np.empty(disc.n_owned, dtype=np.int64)
    pos = np.empty(disc.n_owned, dtype=np.int64)
    cell_of[dofs.ravel()] = np.repeat(np.arange(ncell), k)
    pos[dofs.ravel()] = np.tile(np.arange(k), ncell)
    indptr, indices, data = M.getValuesCSR()
    rows = np.repeat(np.arange(disc.n_owned), np.diff(indptr))
    cols = indices - offset
    blocks = np.zeros((ncell, k, k))
    blocks[cell_of[rows], pos[rows], pos[cols]] = data
    inv = np.linalg.inv(blocks)
    # CSR of the block-diagonal inverse, rows in local order
    csr_cols = (dofs[cell_of] + offset).astype(PETSc.IntType)              # (n, k): the row's cell block
    csr_vals = inv[cell_of, pos, :]                                         # (n, k)
    nglob = disc.W.dofmap.index_map.size_global * disc.W.dofmap.index_map_bs
    Minv = PETSc.Mat().createAIJ(size=((disc.n_owned, nglob), (disc.n_owned, nglob)),
                                 csr=(np.arange(0, k * disc.n_owned + 1, k, dtype=PETSc.IntType),
                                      csr_cols.ravel(), csr_vals.ravel()), comm=disc.mesh.comm)
    Minv.assemble()
    M.destroy()
    return Minv


class PositivityLimiter:
    """Keeps R ≥ 0 without changing the mass.

    DG: the Zhang–Shu scaling limiter, R ← R̄ + θ(R − R̄) in each cell with
    θ = min(1, R̄/(R̄ − min R)), which keeps every cell mean R̄ (and so the mass)
    exactly.  For P2 the minimum includes the parabola's interior extremum.
    CG: negative nodal values are set to 0 and the positive ones rescaled so that
    ∫R dx is unchanged (a global, exactly conservative redistribution).
    A cell whose own mean is negative (this happens where R ≈ 0 and the DG h̃
    undershoots at its kink, e.g. when the uphill front leaves at x = L) is set to
    0 and its negative mass is taken from all positive cells in proportion: ∫R dx
    is unchanged, and the count and the mass moved are reported in the summary.
    """

    def __init__(self, disc: Discretisation):
        self.disc = disc
        self.dg = disc.scheme.family == "dg"
        if self.dg:
            self.cell_R = disc.R_cell_dofs()                           # W dofs sorted by x
            wts = disc.weights[self.cell_R]
            self.mean_w = wts / wts.sum(axis=1, keepdims=True)
        self.p2_view = self._p2_columns(disc) if self.dg and disc.scheme.degree == 2 else None
        self.negative_means = 0      # cells whose mean was negative (count over all steps)
        self.redistributed = 0.0     # mass moved to make those cells zero
        self.unfixable = 0           # steps where ∫R dx itself was negative

    @staticmethod
    def _p2_columns(disc):
        """For DG-P2 with R a strided view: the columns (vertex, vertex, midpoint) of each cell's
        R values in that view, or None (then every step runs the full test)."""
        probe = disc.R_values(np.arange(disc.n_owned, dtype=float))
        columns = None
        if probe.ndim == 2 and probe.shape[1] == 3:
            VR, to_W = disc.sub[R_FIELD]
            x = np.full(disc.n_owned, np.nan)
            owned = to_W < disc.n_owned
            x[to_W[owned]] = compat.dof_x(VR)[owned]
            xc = disc.R_values(x)
            mid = np.argmin(np.abs(xc - xc.mean(axis=1, keepdims=True)), axis=1)
            if len(mid) == 0:
                columns = (0, 1, 2)              # no cells on this rank: any order will do
            elif np.all(mid == mid[0]) and np.allclose(xc[:, mid[0]], 0.5 * (xc.sum(axis=1) - xc[:, mid[0]])):
                ends = [j for j in range(3) if j != mid[0]]
                columns = (ends[0], ends[1], int(mid[0]))
        # the same choice on every rank (may_be_negative is collective only when it is used)
        agreed = disc.mesh.comm.allgather(columns)
        return columns if all(c == agreed[0] for c in agreed) and columns is not None else None

    def may_be_negative(self, a: np.ndarray, R_bottom: float) -> bool:
        """False only if R ≥ 0 everywhere in every cell (collective).  For DG-P2,
        p(s) = a(1−s) + bs + 4β s(1−s) with β = m − (a+b)/2, so p ≥ min(a, b) + min(β, 0)."""
        if R_bottom < 0.0:
            return True
        if not (self.dg and self.disc.scheme.degree == 2):
            return False
        if self.p2_view is None:
            return True
        i, j, k = self.p2_view
        local = bool(scan.p2_lower_bound(self.disc.R_values(a), i, j, k) < 0.0)
        return self.disc.mesh.comm.allreduce(local, op=MPI.LOR) if self.disc.mesh.comm.size > 1 else local

    def apply(self, a: np.ndarray) -> int:
        """Limit the owned array in place; return the number of limited cells."""
        if self.dg:
            return self._apply_dg(a)
        return self._apply_cg(a)

    def _apply_dg(self, a: np.ndarray) -> int:
        vals = a[self.cell_R]
        vmin = vals.min(axis=1)
        if vals.shape[1] == 3:  # P2 interior extremum of a + B s + C s² on s ∈ (0, 1)
            A0, B, C = vals[:, 0], -3 * vals[:, 0] + 4 * vals[:, 1] - vals[:, 2], 2 * vals[:, 0] - 4 * vals[:, 1] + 2 * vals[:, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                s = np.where(C > 0, -B / (2 * C), -1.0)
            inside = (s > 0) & (s < 1)
            vmin = np.where(inside, np.minimum(vmin, A0 + B * s + C * s * s), vmin)
        bad = vmin < 0.0
        comm = self.disc.mesh.comm
        if not comm.allreduce(bool(bad.any()), op=MPI.LOR):
            return 0
        mean = np.sum(vals * self.mean_w, axis=1)
        fix = bad & (mean >= 0.0)
        theta = mean[fix] / (mean[fix] - vmin[fix])
        vals[fix] = mean[fix, None] + theta[:, None] * (vals[fix] - mean[fix, None])
        negative = mean < 0.0
        if comm.allreduce(bool(negative.any()), op=MPI.LOR):
            # cells whose mean is itself negative: zero them and take their (negative)
            # mass from all positive cells proportionally, so ∫R dx is unchanged
            cell_mass = np.sum(vals * self.disc.weights[self.cell_R], axis=1)
            deficit = comm.allreduce(float(cell_mass[negative].sum()), op=MPI.SUM)
            positive = comm.allreduce(float(cell_mass[~negative].sum()), op=MPI.SUM)
            self.negative_means += comm.allreduce(int(np.count_nonzero(negative)), op=MPI.SUM)
            self.redistributed += -deficit
            vals[negative] = 0.0
            if positive > 0.0:
                vals[~negative] *= max(positive + deficit, 0.0) / positive
            if positive + deficit < 0.0:
                self.unfixable += 1      # ∫R < 0 overall: not conservable, reported
            a[self.cell_R] = vals
        else:
            a[self.cell_R[fix]] = vals[fix]
        return comm.allreduce(int(np.count_nonzero(fix | negative)), op=MPI.SUM)

    def _apply_cg(self, a: np.ndarray) -> int:
        comm = self.disc.mesh.comm
        idx = self.disc.R_dofs
        R = a[idx]
        w = self.disc.weights[idx]
        neg = R < 0.0
        nneg = comm.allreduce(int(np.count_nonzero(neg)), op=MPI.SUM)
        if nneg == 0:
            return 0
        total = comm.allreduce(float(np.dot(w, R)), op=MPI.SUM)
        pos_mass = comm.allreduce(float(np.dot(w[~neg], R[~neg])), op=MPI.SUM)
        R[neg] = 0.0
        if pos_mass > 0.0 and total >= 0.0:
            R *= total / pos_mass
        a[idx] = R
        return nneg


class CellCFL:
    """The open cell's step control: Δt = CFL · h_min / v, with v the speed expected at the end of the
    step, and the guard that rejects a step whose CFL number grew past twice the stability limit."""

    def __init__(self, disc: Discretisation, record: StepRecord):
        self.disc, self.scheme, self.record = disc, disc.scheme, record
        self.limit = self.scheme.cfl_limit()
        self.R_rate = 0.0                        # largest ∂R/∂t seen in the stages of a step

    def dt(self, R_top: float, rate: float, v_top: float | None = None) -> float:
        """R may grow by r Δt during the step, r = max(η v_uh, the largest ∂R/∂t of the last step's
        stages) (one fixed-point iteration of the predictor)."""
        c = self.scheme.cfl * self.disc.h_min
        rate = max(self.disc.growth_rate, rate)
        self.R_rate = 0.0
        dt = c / (self.disc.speed_bound(R_top) if v_top is None else v_top)
        return c / self.disc.speed_bound(R_top, dR=rate * dt)

    def check(self, step: stepping.Step, R_top: float) -> float:
        """The CFL number of the step just taken (StepFailure past twice the limit); v(max R)."""
        v_top = self.disc.speed_bound(R_top)
        cfl = step.dt * v_top / self.disc.h_min
        limit = self.limit
        if limit is not None and cfl > 2.0 * limit:
            raise StepFailure(f"explicit CFL {cfl:.3g} at step {step.number}, t = {step.t:.6g}, dt = {step.dt:.3g} "
                              f"is more than twice the stability limit {limit:.3g} of {self.scheme.label} "
                              f"{self.scheme.ts}: R grew faster than the step could follow (a stiff exchange or "
                              f"an unresolved boundary layer); refine the mesh or use an implicit ts")
        if limit is not None and cfl > limit and self.record.cfl_max <= limit:
            log.warning("explicit CFL %.3g exceeded the stability limit %.3g of %s at step %d, t = %.6g "
                        "(R grew faster than predicted); the next steps are cut to CFL %.3g",
                        cfl, limit, self.scheme.label, step.number, step.t, self.scheme.cfl)
        self.record.cfl_max = max(self.record.cfl_max, cfl)
        return v_top


class CellRecorder:
    """The per-step records of the open cell: the outflow Q(R(0)), ∫R dx, Δt and the extremes of R."""

    def __init__(self, disc: Discretisation):
        self.disc, self.comm = disc, disc.mesh.comm
        self.record = StepRecord()
        VR, to_W = disc.sub[R_FIELD]
        self.R_x = compat.dof_x(VR)[to_W < disc.n_owned]       # x of each owned R dof, as disc.R_dofs
        self.scan = scan.StateScan(disc.R_dofs, disc.weights[disc.R_dofs], SUBNORMAL)

    def _reduce(self, values, op=MPI.MAX):
        return stepping.reduce(self.comm, values, op)

    def extremes(self, a: np.ndarray) -> tuple[float, float]:
        """(max R, min R) over all ranks."""
        R = self.disc.R_values(a)
        local = np.array([R.max(), -R.min()]) if R.size else np.array([-np.inf, -np.inf])
        top, neg_bottom = self._reduce(local)
        return float(top), float(-neg_bottom)

    def observe(self, t: float, a: np.ndarray, R_top: float, R_bottom: float, scanned=None) -> None:
        """Record a step: scanned = (index of max R in R_dofs, Σ wⱼRⱼ) of `a`, if known."""
        rec = self.record
        if scanned is None:
            _, _, where, _, R_local = self.scan(a)
        else:
            where, R_local = scanned
        q, R_integral = self._reduce((self.disc.outflow_rate_local(a), R_local), MPI.SUM)
        rec.t.append(t)
        rec.Q0.append(float(q))
        rec.R_integral.append(float(R_integral))
        if R_top > rec.R_max:
            local = self.R_x[where] if where >= 0 and a[self.disc.R_dofs[where]] == R_top else -np.inf
            rec.R_max, rec.t_R_max = R_top, t
            rec.x_R_max = float(self._reduce((local,))[0])
        rec.R_min = min(rec.R_min, R_bottom)


class OpenCellControl(stepping.StepControl):
    """The open cell's post-step objects, in their order: the dead zone (R ≡ 0 above the exact edge),
    the subnormal flush and scan, then the positivity limiter, the CFL guard, the records and Δt.
    (They are bound once: this runs after every step.)"""

    def __init__(self, st: "OpenCellStepper"):
        self.st, self.n, self.explicit = st, st.n, st.scheme.explicit
        self.native, self.dead_zone, self.limiter = st.native, st.dead_zone, st.limiter
        self.cfl, self.recorder, self.record = st.cfl, st.recorder, st.recorder.record
        self.state_scan = st.recorder.scan
        self._scanned = None

    def scan(self, step: stepping.Step) -> tuple[bool, tuple]:
        a = step.state
        cfl = self.cfl
        if self.native is not None:
            cfl.R_rate = max(cfl.R_rate, self.native.take_rate())
        dz = self.dead_zone
        if dz is not None:                       # R ≡ 0 above the exact edge (collective)
            st = self.st
            self.state_scan.flush(a[: self.n])
            gone = dz.apply(a, step.t, every_step=not self.explicit)
            if dz.changed and not self.explicit:
                step.ts.restartStep()            # the state changed: no stale u̇ or history
            if gone and self.explicit:
                if st.owns_outflow:
                    a[self.n] += gone
            elif gone and st.quadrature:
                st.outflow_offset += gone
            scanned = self.state_scan(a)
        else:                                    # without a dead zone, the flush and the scan are one call
            scanned = self.state_scan.flush_and_scan(a, self.n)
        finite, R_top, where, R_bottom, R_local = scanned
        self._scanned = (where, R_local)
        return finite, (R_top, -R_bottom, cfl.R_rate)

    def after_step(self, step: stepping.Step, maxima) -> float:
        R_top, neg_bottom, rate = maxima
        R_bottom = -neg_bottom
        own = step.state[: self.n]
        scanned = self._scanned
        # DG-P0/P1 are non-negative iff their nodal values are, and the CG device only looks at
        # nodal values; DG-P2 may dip between nodes (may_be_negative tests a bound)
        limiter = self.limiter
        if limiter is not None and limiter.may_be_negative(own, R_bottom):
            limited = limiter.apply(own)
            self.record.limited_cells += limited
            if limited:
                R_top, R_bottom = self.recorder.extremes(own)
                scanned = None
        v_top = self.cfl.check(step, R_top)
        self.record.dt.append(step.dt)
        self.recorder.observe(step.t, own, R_top, R_bottom, scanned)
        return self.cfl.dt(R_top, rate, v_top)


class OpenCellStepper(stepping.Stepper):
    """The open cell's TS (explicit DG or implicit) on `fem.core.stepping.Stepper`, advanced from output
    time to output time."""

    def __init__(self, disc: Discretisation, progress=None, stop_flag=None):
        super().__init__(disc.mesh.comm, progress, stop_flag)
        self.disc = disc
        self.scheme = disc.scheme
        self.recorder = CellRecorder(disc)
        self.cfl = CellCFL(disc, self.recorder.record)
        self.limiter = PositivityLimiter(disc) if self.scheme.limiter else None
        self.outflow_offset = 0.0                # outflow before a restart (TS quadrature)
        self.n = disc.n_owned
        self.native = None
        if self.scheme.explicit:
            self._setup_explicit()
        else:
            self._setup_implicit()
        self.dead_zone = None
        if self.scheme.dead_zone and self.scheme.family == "dg" and dead_zone.applies(disc.cell.model, disc.R_in):
            self.dead_zone = dead_zone.DeadZone(disc, self.X.getArray(readonly=True)[: self.n])
        with stepping.ssp_method():
            self.start(OpenCellControl(self), stepping.FiniteGuard(
                {"h_tilde": disc.h_dofs, "R": disc.R_dofs}, self.comm))
        chosen = self.ts.getType()
        if (chosen in ("ssp", "euler", "rk")) != self.scheme.explicit:
            raise SolverError(f"PETSc option -ts_type {chosen} does not match the scene's scheme.ts = "
                              f"{self.scheme.ts!r}; set the method with --set scheme.ts={chosen}")
        if chosen != self.scheme.ts:
            raise SolverError(f"PETSc option -ts_type {chosen} overrides the scene's scheme.ts = "
                              f"{self.scheme.ts!r}; set the method with --set scheme.ts={chosen} instead")
        if chosen == "ssp":
            coefficient = ssp_coefficient()
            limit = coefficient / (2 * self.scheme.degree + 1)
            if self.scheme.cfl > limit:
                raise SolverError(f"the SSP method chosen by the PETSc options has the coefficient {coefficient:g}: "
                                  f"CFL {self.scheme.cfl} exceeds its stability limit {limit:.4g} with "
                                  f"DG-P{self.scheme.degree}")
        a = self.X.getArray(readonly=True)[: self.n]
        R_top, R_bottom = self.recorder.extremes(a)
        self.dt_next = self.cfl.dt(R_top, 0.0)
        self.ts.setTimeStep(self.dt_next)
        self.recorder.observe(0.0, a, R_top, R_bottom)

    @property
    def record(self) -> StepRecord:
        return self.recorder.record

    @property
    def dt_cfl(self) -> float:
        """The step the CFL control chose for the next step (saved in checkpoints)."""
        return self.dt_next

    # -- set-up -------------------------------------------------------------------
    def _setup_explicit(self) -> None:
        disc = self.disc
        self.owns_outflow = len(disc.outflow_dof) > 0
        if self.scheme.fused:
            self.fused = fused.FusedRHS(disc, self.n if self.owns_outflow else None)
        else:
            self.fused = None
            self.Minv = _block_inverse_mass(disc)
            self.b = compat.create_vector(disc.rhs_form)
            self.dolfinx_assembler = compat.LinearFormAssembler(disc.rhs_form, disc.u, self.b)
            self.work = self.b.duplicate()
        nloc = self.n + (1 if self.owns_outflow else 0)
        self.X = PETSc.Vec().createMPI((nloc, PETSc.DECIDE), comm=self.comm)
        x = self.X.getArray()
        x[: self.n] = compat.petsc_vector(disc.u).getArray(readonly=True)[: self.n]
        if self.owns_outflow:
            x[self.n] = 0.0
        self.F = self.X.duplicate()
        self.ts.setType(self.scheme.ts)
        if self.fused and self.comm.size == 1:    # TS calls the compiled stage itself (fem.open_cell.native_rhs)
            self.native = native.NativeRHS(self.fused, self.ts, self.F, self.X.getLocalSize())
        else:
            self.ts.setRHSFunction(self._rhs_fused if self.fused else self._rhs, self.F)

    def _setup_implicit(self) -> None:
        disc = self.disc
        self.Fvec = compat.create_vector(disc.residual_form)
        self.J = compat.create_matrix(disc.jacobian_form)
        self.X = PETSc.Vec().createMPI((self.n, PETSc.DECIDE), comm=self.comm)
        self.X.getArray()[:] = compat.petsc_vector(disc.u).getArray(readonly=True)[: self.n]
        self.ts.setType(self.scheme.ts)
        if self.scheme.ts == "theta":
            self.ts.setTheta(0.5)
        self.ts.setIFunction(self._ifunction, self.X.duplicate())
        self.ts.setIJacobian(self._ijacobian, self.J, self.J)
        snes = self.ts.getSNES()
        snes.setType("newtonls")
        snes.setTolerances(rtol=1e-10, atol=1e-12, max_it=25)
        ksp = snes.getKSP()
        ksp.setType("preonly")
        pc = ksp.getPC()
        pc.setType("lu")
        # PETSc's own LU is ~10x faster than MUMPS on these banded 1-D systems, but serial only
        pc.setFactorSolverType("petsc" if self.comm.size == 1 else "mumps")
        self.quadrature = self.scheme.ts in QUADRATURE_TS
        if self.quadrature:
            self.cost = PETSc.Vec().createMPI((1 if self.comm.rank == 0 else 0, 1), comm=self.comm)
            q = self.ts.createQuadratureTS(forward=True)
            q.setRHSFunction(self._cost, self.cost)
        else:
            log.warning("TS type %r has no forward quadrature in PETSc: the outflow integral "
                        "is the trapezoid rule of the per-step values", self.scheme.ts)

    # -- callbacks ------------------------------------------------------------------
    def _load(self, X: PETSc.Vec, f) -> np.ndarray:
        a = X.getArray(readonly=True)
        f.x.array[: self.n] = a[: self.n]
        compat.scatter_forward(f)
        return a

    def _rhs(self, ts, t, X, F) -> None:
        a = self._load(X, self.disc.u)
        self.dolfinx_assembler.assemble()
        self.Minv.mult(self.b, self.work)
        f = F.getArray()
        rates = self.work.getArray(readonly=True)
        f[: self.n] = rates
        R_rates = self.disc.R_values(rates)
        if R_rates.size:
            self.cfl.R_rate = max(self.cfl.R_rate, float(R_rates.max()))
        if self.owns_outflow:
            f[self.n] = self.disc.outflow_rate_local(a)

    def _rhs_fused(self, ts, t, X, F) -> None:
        a = X.getArray(readonly=True)
        if self.comm.size > 1:                   # the stage reads the ghost cells' values too
            u = self.disc.u.x.array
            u[: self.n] = a[: self.n]
            compat.scatter_forward(self.disc.u)
            a = u
        rate = self.fused(a, F.getArray())
        if rate > self.cfl.R_rate:
            self.cfl.R_rate = rate

    def _ifunction(self, ts, t, X, Xdot, F) -> None:
        self._load(X, self.disc.u)
        self._load(Xdot, self.disc.u_dot)
        self.disc.dt.value = ts.getTimeStep()
        compat.assemble_vector_into(self.Fvec, self.disc.residual_form)
        if self.disc.bcs:
            compat.set_bc_residual(self.Fvec, self.disc.bcs, compat.petsc_vector(self.disc.u))
        F.getArray()[:] = self.Fvec.getArray(readonly=True)[: self.n]

    def _ijacobian(self, ts, t, X, Xdot, shift, J, P) -> None:
        self._load(X, self.disc.u)
        self._load(Xdot, self.disc.u_dot)
        self.disc.shift.value = shift
        compat.assemble_matrix_into(P, self.disc.jacobian_form, self.disc.bcs)
        if J != P:
            J.assemble()

    def _cost(self, ts, t, X, F) -> None:
        q = self.comm.allreduce(self.disc.outflow_rate_local(X.getArray(readonly=True)), op=MPI.SUM)
        if self.comm.rank == 0:
            F.getArray()[0] = q

    # -- checkpoints and interrupts ---------------------------------------------------
    def device_counters(self) -> dict:
        """What the positivity limiter and the dead zone did (kept through restarts)."""
        out = {} if self.limiter is None else {"negative_means": self.limiter.negative_means,
                                               "redistributed": self.limiter.redistributed}
        if self.dead_zone is not None:
            out.update(self.dead_zone.counters())
        return out

    def resume(self, t, step, dt_cfl, outflow, record_lists, record_scalars, counters) -> None:
        """Continue from a checkpoint: the dolfinx function already holds the state."""
        compat.scatter_forward(self.disc.u)
        x = self.X.getArray()
        x[: self.n] = self.disc.u.x.array[: self.n]
        if self.scheme.explicit and self.owns_outflow:
            x[self.n] = outflow
        elif not self.scheme.explicit and self.quadrature:
            self.outflow_offset = outflow        # a fresh TS quadrature starts from 0
        self.resume_at(t, step, dt_cfl)
        for k, v in record_lists.items():
            setattr(self.record, k, list(map(float, v)))
        for k, v in record_scalars.items():
            setattr(self.record, k, type(getattr(self.record, k))(v))
        if self.limiter is not None:
            self.limiter.negative_means = int(counters.get("negative_means", 0))
            self.limiter.redistributed = float(counters.get("redistributed", 0.0))
        if self.dead_zone is not None:
            self.dead_zone.restart_at(t)
            self.dead_zone.restore(counters)

    # -- outputs -------------------------------------------------------------------
    def state(self) -> np.ndarray:
        """The owned dof values (h̃ and R), written back into the dolfinx function."""
        a = self._load(self.X, self.disc.u)
        return a[: self.n].copy()

    def outflow_integral(self) -> float:
        """∫₀ᵗ Q(R(0,s)) ds, integrated consistently with the time scheme where possible."""
        if self.scheme.explicit:
            local = self.X.getArray(readonly=True)[self.n] if self.owns_outflow else 0.0
            return self.comm.allreduce(float(local), op=MPI.SUM)
        if self.quadrature:
            c = self.ts.getCostIntegral()
            local = float(c.getArray(readonly=True)[0]) if self.comm.rank == 0 and self._solved else 0.0
            return self.outflow_offset + self.comm.allreduce(local, op=MPI.SUM)
        t, q = np.asarray(self.record.t), np.asarray(self.record.Q0)
        gone = self.dead_zone.to_outflow if self.dead_zone is not None else 0.0
        return float(np.sum(0.5 * (q[1:] + q[:-1]) * np.diff(t))) + gone

    @property
    def assembler(self) -> str:
        """What assembles the right-hand side: "fused" (fem.open_cell.fused_stage) or "dolfinx"."""
        return "fused" if self.scheme.explicit and self.fused is not None else "dolfinx"

    @property
    def outflow_method(self) -> str:
        if self.scheme.explicit:
            return "runge-kutta stages"
        return "ts-quadrature" if self.quadrature else "trapezoid"
