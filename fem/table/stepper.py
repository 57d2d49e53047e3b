"""The table's stepper: fem.core.stepping.Stepper over the state (h, R, the cumulative outflow of each
open side), with its post-step control (the DG-P1 limiter, the records, the step bound)."""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from fem.core import stepping
from fem.core.errors import SolverError
from fem.table import native_rhs


class TableControl:
    """The table's post-step objects (fem.core.stepping): the vertex-based limiter of a DG-P1 layer (a
    device: it runs before the scan), the record of min R and of the outflow rows, and the step
    Δt = step_fraction × (the SSP coefficient) × the forward-Euler bound of both monotone parts."""

    def __init__(self, st: "TableStepper"):
        self.st = st

    def scan(self, step) -> tuple[bool, tuple]:
        st = self.st
        nh, nR = st.nh, st.nR
        R = step.state[nh:nh + nR]
        st.surf.limit(R)
        if st.drained is not None:              # a device too: the drained set's layer moves downhill
            st.drained_moved += st.drained.apply(step.t, step.state[:nh], R, step.state[nh + nR:])
        # a flag, not the minimum: a NaN on one rank would drop out of a MIN reduction
        finite = bool(np.isfinite(float(step.state[:nh].sum())) and np.isfinite(float(R.sum())))
        return finite, (-float(R.min(initial=0.0)), max(float(np.max(R, initial=0.0)), 0.0))

    def after_step(self, step, maxima: tuple) -> float:
        st = self.st
        neg_min, R_top = maxima
        st.min_R = min(st.min_R, -float(neg_min))
        for record in st.records:
            record(st)
        dt = self.dt(float(R_top))
        local = st.local
        if local is not None:                  # a steady solve: settled, or out of steps
            if local.settled:
                st.settle()
            elif st.steps >= local.spec.max_steps:
                raise stepping.StepFailure(
                    f"the steady solve has not settled after steady.max_steps = {local.spec.max_steps} steps "
                    f"(flux balance {local.balance:.3g} against steady.tolerance = {local.spec.tolerance:g}, "
                    f"residual {local.residual:.3g} against steady.residual = {local.spec.residual:g}): "
                    "raise steady.max_steps, or the tolerances if the residual has stopped falling")
        return dt

    def dt(self, R_top: float) -> float:
        st = self.st
        if st.local is not None:               # a steady solve: the smallest of every unknown's own bound
            return st.step_fraction * st.ssp * st.rate_bound()
        if st.surf.fv is not None:             # each triangle's own bound, from the state's rates
            return st.step_fraction * st.ssp * st.rate_bound()
        return st.step_fraction * st.ssp * st.surf.stable_dt_at(R_top)


class TableStepper(stepping.Stepper):
    """The table's TS (SSP Runge–Kutta unless the PETSc options name another: rks3 with 4 stages for the
    DG layers, rks2 with 10 stages, coefficient 9, for the finite volume) on `fem.core.stepping.Stepper`,
    over the state (h, R, cumulative outflow of each open side): the owned vertices and triangles of
    each rank, the outflow on rank 0.  `records` are called after every accepted step with the stepper.

    The finite volume's step comes from the rates of the accepted state (each triangle's bound,
    fem.table.finite_volume); that evaluation is kept, and the next step's first stage, at the same
    state, reuses it.  `stage_evaluations` counts the triangle-stage evaluations (over every rank).
    On one rank the default scheme's stages are TS's compiled C callback (fem.table.native_rhs), which
    keeps that reuse itself; `native` is None where the Python callback `_rhs` runs them."""

    def __init__(self, surf, h0, R0, step_fraction: float, progress=None, stop_flag=None, records=(), drained=None,
                 local=None):
        from petsc4py import PETSc

        super().__init__(surf.comm, progress, stop_flag)
        self.surf, self.step_fraction, self.records = surf, step_fraction, list(records)
        self.drained, self.drained_moved = drained, 0.0
        self.local = local                      # a steady solve's fem.table.steady.LocalSteps, or None
        self.nh, self.nR = surf.nh, surf.nR
        self.nq = len(surf.sides.open_tags) if self.comm.rank == 0 else 0
        n = self.nh + self.nR + self.nq
        self.X = PETSc.Vec().createMPI((n, PETSc.DECIDE), comm=self.comm)
        x = self.X.getArray()
        x[: self.nh], x[self.nh: self.nh + self.nR], x[self.nh + self.nR:] = h0[: self.nh], R0[: self.nR], 0.0
        self.F = self.X.duplicate()
        self.ts.setType("ssp")
        self.triangles = self.comm.allreduce(surf.ncells)
        self._stage_evaluations = 0
        self.native = None                      # TS calls the compiled stage itself (fem.table.native_rhs)
        self._cached = None
        self.ts.setRHSFunction(self._rhs, self.F)
        self.control = TableControl(self)
        with stepping.ssp_method(*(("rks2", 10) if surf.fv is not None else ("rks3", 4))):
            self.start(self.control, stepping.FiniteGuard(
                {"h": slice(0, self.nh), "R": slice(self.nh, self.nh + self.nR)}, self.comm))
            self.ssp = stepping.ssp_coefficient()
        if self.ts.getType() != "ssp":
            raise SolverError(f"PETSc option -ts_type {self.ts.getType()} is not available for a 2-D scene: "
                              "its stepper is explicit SSP Runge–Kutta (-ts_ssp_type, -ts_ssp_nstages)")
        if self.ssp <= 0:
            raise SolverError("the SSP method chosen by the PETSc options has no known SSP coefficient")
        self.min_R = self.comm.allreduce(float(np.min(R0[: self.nR], initial=0.0)), op=MPI.MIN)
        if native_rhs.eligible(surf) and local is None:
            self.native = native_rhs.NativeTableRHS(surf, self.ts, self.F, n, self.nq)
            self._F_bound = self.F.duplicate()
        self.dt_next = self._dt_of_state()

    @property
    def stage_evaluations(self) -> int:
        """The triangle-stage evaluations of the run (over every rank)."""
        native = self.native.evaluations * self.triangles if self.native is not None else 0
        return self._stage_evaluations + native

    @stage_evaluations.setter
    def stage_evaluations(self, value: int) -> None:
        native = self.native.evaluations * self.triangles if self.native is not None else 0
        self._stage_evaluations = int(value) - native

    def _dt_of_state(self) -> float:
        R = self.state[1]
        R_top = self.comm.allreduce(max(float(np.max(R, initial=0.0)), 0.0), op=MPI.MAX)
        return self.control.dt(R_top)

    def _rhs(self, ts, t, X, F) -> None:
        x = X.getArray(readonly=True)
        f = F.getArray()
        if self._cached is not None:
            ct, cx, cf = self._cached
            self._cached = None
            hit = t == ct and np.array_equal(x, cx)
            if not self.serial:
                hit = self.comm.allreduce(hit, op=MPI.LAND)
            if hit:
                f[:] = cf
                return
        self._evaluate(t, x, f)

    def _evaluate(self, t, x, f, scaled: bool = True) -> None:
        nh, nR = self.nh, self.nR
        self.surf.rates(t, x[:nh], x[nh:nh + nR], f[:nh], f[nh:nh + nR], f[nh + nR:])
        self._stage_evaluations += self.triangles
        if scaled and self.local is not None:
            self.local.scale(f[:nh], f[nh:nh + nR])

    def rate_bound(self) -> float:
        """The forward-Euler bound of the current state (the finite volume; collective); its rates are
        kept for the next stage."""
        if self.native is not None:
            self.native.evaluate(self.t, self.X, self._F_bound)
            return self.surf.fv_stable_dt()
        x = self.X.getArray(readonly=True).copy()
        f = np.empty_like(x)
        t = self.t
        if self.local is not None:             # the raw rates settle the solve and set D; then scaled
            nh, nR = self.nh, self.nR
            self._evaluate(t, x, f, scaled=False)
            base = self.local.update(f[:nh], f[nh:nh + nR], f[nh + nR:])
            self.local.scale(f[:nh], f[nh:nh + nR])
            self._cached = (t, x, f)
            return base
        self._evaluate(t, x, f)
        self._cached = (t, x, f)
        return self.surf.fv_stable_dt()

    @property
    def state(self):
        """(h, R, outflow): the owned entries (the outflow on rank 0; empty elsewhere)."""
        x = self.X.getArray(readonly=True)
        nh, nR = self.nh, self.nR
        return x[:nh], x[nh:nh + nR], x[nh + nR:]

    def resume(self, h, R, outflow, t: float, steps: int, min_R: float) -> None:
        """Continue from a checkpoint: the state (owned entries; the outflow on rank 0), time and step count."""
        x = self.X.getArray()
        x[: self.nh], x[self.nh: self.nh + self.nR] = h[: self.nh], R[: self.nR]
        if self.nq:
            x[self.nh + self.nR:] = outflow
        self.min_R = float(min_R)
        self.resume_at(float(t), int(steps), 0.0)
        self.dt_next = self._dt_of_state()          # at the checkpoint's time (the finite volume keeps it)

    def outflow(self) -> np.ndarray:
        """The cumulative outflow of every open side, on every rank."""
        return np.asarray(self.comm.bcast(np.array(self.state[2]), root=0))
