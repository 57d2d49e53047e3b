"""The one time stepper of fem: a petsc4py TS advanced from output time to output time.

The 1-D open cell (`fem.open_cell.cell_stepper`) and the 2-D tables (`fem.table.run`) are both stepped by `Stepper`.
What they share lives here; what differs is one `StepControl` object that the stepper calls after
every step, the way PETSc keeps its monitors and adaptors apart from the integrator:

    after each step  ──►  control.scan(step)        the state's own devices, then its local extremes
                     ──►  one reduction             (the signal, the non-finite flag, the control's maxima)
                     ──►  the signal                 stop after this complete step (on the step that
                                                     reaches an output time: after its frame and
                                                     checkpoint, before the next step)
                     ──►  FiniteGuard                a non-finite state fails with the fields' names
                     ──►  control.after_step(...)    positivity, the CFL guard and records; returns Δt
                     ──►  Δt cut to land on the output time, then Progress

The step is accepted or rejected as a whole: `after_step` raises `StepFailure` with a message, and
the run stops with that message as a `SolverError`.
"""
from __future__ import annotations

import contextlib

import logging
import math
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from fem.core.errors import SolverError

log = logging.getLogger(__name__)

MAX_STEPS = 10**9                # the most steps a run may take (TS's limit)


class Interrupted(Exception):
    """SIGINT or SIGTERM stopped the run after a complete step."""

    def __init__(self, signum: int, t: float):
        super().__init__(f"signal {signum} at t = {t:.6g}")
        self.signum, self.t = signum, t


class StepFailure(Exception):
    """A post-step object rejects the step: the run stops with this message."""


@dataclass(slots=True)
class Step:
    """The step just taken, as the post-step objects see it."""

    t: float
    dt: float
    goal: float                  # the output time being approached
    state: np.ndarray            # the TS solution's local array (writable)
    ts: object

    @property
    def number(self) -> int:
        return self.ts.getStepNumber()

    @property
    def reaches_goal(self) -> bool:
        return self.t >= self.goal or math.isclose(self.t, self.goal, rel_tol=1e-12, abs_tol=1e-12)


class FiniteGuard:
    """Names the fields that hold a non-finite value (collective; called on every rank when the
    reduced flag says one does)."""

    def __init__(self, fields: dict, comm):
        self.fields, self.comm = fields, comm          # name → the indices of its owned entries

    def message(self, step: Step) -> str:
        a = step.state
        bad = [name for name, idx in self.fields.items() if not np.all(np.isfinite(a[idx]))]
        bad = sorted(set(sum(self.comm.allgather(bad), [])))
        return (f"non-finite value in field {', '.join(bad) or 'state (a sum overflowed)'} at step "
                f"{step.number}, t = {step.t:.6g}, dt = {step.dt:.3g}")


class StepControl:
    """What a problem gives the stepper (fem.open_cell.cell_stepper.OpenCellControl, fem.table.run.TableControl,
    fem.open_cell.adaptive_run._MeshControl)."""

    def scan(self, step: Step) -> tuple[bool, tuple]:
        """Apply the state's devices (they may change it), then return (all owned entries finite,
        the local values whose maxima over the ranks `after_step` needs; the same number on every
        rank).  It must not raise: the other ranks would wait in the reduction."""
        raise NotImplementedError

    def after_step(self, step: Step, maxima) -> float:
        """Positivity, guards and records of an accepted step; the next Δt.  StepFailure rejects the
        step, raised only on reduced values (so on every rank at once)."""
        raise NotImplementedError


def reduce(comm, values, op=MPI.MAX):
    """Element-wise reduction of a sequence of numbers over the ranks (one message; on one rank the
    values themselves, without building an array: this runs after every step)."""
    if comm.size == 1:
        return values
    values = np.asarray(values, dtype=float)
    out = np.empty_like(values)
    comm.Allreduce(values, out, op=op)
    return out


class Stepper:
    """A petsc4py TS and its post-step objects; `advance_to` lands exactly on each output time.

    Subclasses set up the TS (its type and right-hand side) and the state vector `X`, call
    `start(control, guard)`, and set `dt_next`, the first step."""

    def __init__(self, comm, progress=None, stop_flag=None):
        self.comm = comm
        self.serial = comm.size == 1
        self.progress = progress
        self.stop_flag = stop_flag               # .signum is set by a signal handler (fem.core.run_template)
        self.failure: str | None = None
        self.interrupted: int | None = None      # the signal that stopped the run
        self.pending_signal = 0                  # a signal seen on the step that reached an output time
        self.t_prev = 0.0
        self.dt_next = 0.0
        self.settled = False                     # a steady solve reached its equilibrium (settle())
        self._solved = False
        self.ts = PETSc.TS().create(comm=comm)
        self.ts.setProblemType(PETSc.TS.ProblemType.NONLINEAR)

    def start(self, control: StepControl, guard: FiniteGuard, from_options: bool = True) -> None:
        """Finish the TS set-up: the PETSc options (unless the caller has read them already), then
        the post-step objects."""
        self.control, self.guard = control, guard
        self._step = Step(0.0, 0.0, 0.0, np.empty(0), self.ts)
        self.ts.setExactFinalTime(PETSc.TS.ExactFinalTime.MATCHSTEP)
        self.ts.setMaxSteps(MAX_STEPS)
        self.ts.setTime(0.0)
        self.ts.setPostStep(self._post_step)
        if from_options:
            try:
                self.ts.setFromOptions()
            except PETSc.Error as exc:
                raise SolverError(f"the PETSc options were not accepted (PETSc error {exc.ierr}); "
                                  "check -ts_type, -ts_ssp_type, -snes_type, ...") from None
        self.max_steps = self.ts.getMaxSteps()   # MAX_STEPS, or -ts_max_steps: the whole run's cap

    # -- the post-step chain -------------------------------------------------------------------
    def _post_step(self, ts) -> None:
        step = self._step                        # one object, refilled (this runs after every step)
        t = step.t = ts.getTime()
        step.dt, step.state = t - self.t_prev, ts.getSolution().getArray()
        goal = step.goal = ts.getMaxTime()
        self.t_prev = t
        try:
            finite, maxima = self.control.scan(step)
            flag = self.stop_flag
            signum = float(flag.signum or 0) if flag is not None else 0.0
            if self.serial:
                nonfinite = not finite
            else:                                # one message for all of them
                reduced = reduce(self.comm, (signum, 0.0 if finite else 1.0, *maxima))
                signum, nonfinite, maxima = reduced[0], reduced[1], reduced[2:]
            if signum:
                if step.reaches_goal:                # its frame and checkpoint first
                    self.pending_signal = int(signum)
                else:
                    self.interrupted = int(signum)
                    ts.setConvergedReason(PETSc.TS.ConvergedReason.CONVERGED_USER)
            if nonfinite:
                raise StepFailure(self.guard.message(step))
            self.dt_next = self.control.after_step(step, maxima)
        except StepFailure as exc:
            self.failure = str(exc)
            ts.setConvergedReason(PETSc.TS.ConvergedReason.DIVERGED_STEP_REJECTED)
            return
        remaining = goal - t
        ts.setTimeStep(min(self.dt_next, remaining) if remaining > 0 else self.dt_next)
        if self.progress is not None:
            self.progress(t)

    # -- driving -------------------------------------------------------------------------------
    def advance_to(self, t_goal: float, max_steps: int | None = None) -> bool:
        """Integrate to exactly t_goal (≥ the current time), or for at most max_steps steps (then
        the result says whether t_goal was reached)."""
        if t_goal <= self.ts.getTime():
            return True
        self._pending_signal()
        self.ts.setMaxTime(t_goal)
        self.ts.setMaxSteps(self.max_steps if max_steps is None else min(self.max_steps, self.steps + max_steps))
        self.ts.setTimeStep(min(self.dt_next, t_goal - self.ts.getTime()))
        self.ts.setConvergedReason(PETSc.TS.ConvergedReason.ITERATING)
        try:
            self.ts.solve(self.X)
            self._solved = True
            failed = None
        except PETSc.Error as exc:
            failed = exc.ierr
        if self.failure:
            raise SolverError(self.failure)
        if self.interrupted:
            raise Interrupted(self.interrupted, self.ts.getTime())
        if self.settled:                         # a steady solve ends where it settled, not at t_goal
            return True
        reason = self.ts.getConvergedReason()
        if failed is not None or reason < 0:
            raise SolverError(self._diagnose(reason, failed))
        reached = math.isclose(self.ts.getTime(), t_goal, rel_tol=1e-12, abs_tol=1e-12)
        if reached and self.ts.getTime() != t_goal:
            self.ts.setTime(t_goal)              # exactly the output time, as a restart from it has
            self.t_prev = t_goal
        if not reached and max_steps is None:
            raise SolverError(f"TS stopped at t = {self.ts.getTime()} before t = {t_goal} (after {self.steps} "
                              f"steps; -ts_max_steps is {self.max_steps})")
        return reached

    def _pending_signal(self) -> None:
        """A signal seen (on every rank: it was reduced) on the step that reached the last output
        time stops the run here, before another step, with that output written."""
        if self.pending_signal:
            self.interrupted = self.pending_signal
            raise Interrupted(self.pending_signal, self.ts.getTime())

    def resume_at(self, t: float, step: int, dt_next: float) -> None:
        """Continue from a checkpoint at time t after `step` steps (the state is set by the caller)."""
        self.ts.setTime(t)
        self.t_prev = t
        self.ts.setStepNumber(step)
        self.dt_next = dt_next

    def _diagnose(self, reason: int, ierr: int | None) -> str:
        """Which PETSc reason stopped the run, never 'success'."""
        names = {v: k for k, v in vars(PETSc.TS.ConvergedReason).items() if isinstance(v, int)}
        msg = f"time stepping failed at t = {self.ts.getTime():.6g}, step {self.ts.getStepNumber()}, " \
              f"dt = {self.ts.getTimeStep():.3g}: TS reason {names.get(reason, reason)}"
        if self.ts.getType() not in ("ssp", "euler", "rk"):
            snes = self.ts.getSNES()
            snames = {v: k for k, v in vars(PETSc.SNES.ConvergedReason).items() if isinstance(v, int)}
            kname = {v: k for k, v in vars(PETSc.KSP.ConvergedReason).items() if isinstance(v, int)}
            sr, kr = snes.getConvergedReason(), snes.getKSP().getConvergedReason()
            msg += f", SNES reason {snames.get(sr, sr)} after {snes.getIterationNumber()} iterations"
            msg += f", KSP reason {kname.get(kr, kr)}"
        if ierr is not None:
            msg += f" (PETSc error code {ierr})"
        return msg

    def settle(self) -> None:
        """End the integration after this step (from a post-step object): a steady solve's equilibrium.
        `advance_to` then returns at the step's time, short of its goal."""
        self.settled = True
        self.ts.setConvergedReason(PETSc.TS.ConvergedReason.CONVERGED_USER)

    @property
    def t(self) -> float:
        return float(self.ts.getTime())

    @property
    def steps(self) -> int:
        return self.ts.getStepNumber()


@contextlib.contextmanager
def ssp_method(kind: str = "rks3", stages: int = 4):
    """A default SSP method while a TS reads its options (fem's: rks3 with 4 stages, coefficient 2),
    unless the user's PETSc options name one; fem's defaults are removed afterwards, so that no
    stepper's default reaches another's."""
    opts = PETSc.Options()
    added = []
    for name, value in (("ts_ssp_type", kind), ("ts_ssp_nstages", stages)):
        if not opts.hasName(name):
            opts.setValue(name, value)
            added.append(name)
    try:
        yield
    finally:
        for name in added:
            opts.delValue(name)


def ssp_coefficient() -> float:
    """SSP coefficient of PETSc's TSSSP as set by the options (fem's default: rks3, 4 stages → 2; call it
    inside `ssp_method` for another default)."""
    opts = PETSc.Options()
    kind = opts.getString("ts_ssp_type", "rks3")
    stages = opts.getInt("ts_ssp_nstages", 4 if kind == "rks3" else 5)
    if kind == "rks2":
        return float(stages - 1)
    if kind == "rks3":
        n = int(round(stages ** 0.5))
        return float(stages - n)
    if kind == "rk104":
        return 6.0
    return 0.0
