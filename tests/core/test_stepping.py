"""The rules of fem.core.stepping.Stepper that every run shares (the 1-D open cell here, the smallest
problem; the 2-D tables and the adaptive meshes are the same class): where a signal stops the run,
the landing on output times, and the -ts_max_steps cap."""
from __future__ import annotations

import pytest
from mpi4py import MPI

from fem import SolverError
from conftest import small_scene


def _stepper(flag=None, progress=None):
    from fem.core import compat
    from fem.open_cell.discretisation import Discretisation
    from fem.open_cell.cell_stepper import OpenCellStepper

    sc = small_scene(cells=20)
    mesh = compat.uniform_interval_mesh(MPI.COMM_WORLD, 20, sc.cell.L)
    disc = Discretisation(sc.open_cell(), mesh, sc.scheme, {})
    disc.set_initial()
    return OpenCellStepper(disc, progress=progress, stop_flag=flag)


def _signal_after(flag, when):
    """A progress callback that raises the flag (as the handler would) once `when(t)` holds."""
    def progress(t):
        if when(t):
            flag.signum = 15
    return progress


def test_a_signal_stops_the_run_after_the_step_it_arrives_in():
    from fem.core.run_template import StopFlag
    from fem.core.stepping import Interrupted

    flag = StopFlag()
    st = _stepper(flag, _signal_after(flag, lambda t: t > 100.0))
    with pytest.raises(Interrupted) as info:
        st.advance_to(2000.0)
    steps = st.steps
    assert 100.0 < info.value.t < 2000.0 and info.value.signum == 15
    assert st.t == info.value.t and st.record.t[-1] == info.value.t      # that step is complete and recorded
    assert steps == len(st.record.dt)


def test_a_signal_on_the_step_that_reaches_an_output_time_stops_before_the_next_step():
    """The output time is reached (its frame and checkpoint come first); the next advance stops at
    once, at that time, without a step."""
    from fem.core.stepping import Interrupted

    class FlagFromTheGoalStep:
        """The flag as the handler would leave it, raised during the step that reaches t = 300."""
        stepper = None

        @property
        def signum(self):
            return 15 if self.stepper is not None and self.stepper.ts.getTime() >= 300.0 - 1e-9 else None

    flag = FlagFromTheGoalStep()
    st = _stepper(flag)
    flag.stepper = st
    assert st.advance_to(300.0) is True
    assert st.t == 300.0 and st.steps > 3
    steps = st.steps
    with pytest.raises(Interrupted) as info:
        st.advance_to(600.0)
    assert info.value.t == 300.0 and info.value.signum == 15 and st.steps == steps


def test_output_times_are_landed_on_exactly():
    st = _stepper()
    for goal in (0.1, 0.3, 70.7, 301.3):
        st.advance_to(goal)
        assert st.t == goal and st.record.t[-1] == pytest.approx(goal, rel=1e-12)


def test_ts_max_steps_caps_the_whole_run():
    from petsc4py import PETSc

    opts = PETSc.Options()
    opts.setValue("ts_max_steps", 7)
    try:
        st = _stepper()
    finally:
        opts.delValue("ts_max_steps")
    st.advance_to(0.01)
    with pytest.raises(SolverError, match="-ts_max_steps is 7"):
        st.advance_to(2000.0)
    assert st.steps == 7
