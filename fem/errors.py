"""What a user can meet: bad input or a failed solve (one line, exit 2), or an interrupted run.

This module imports nothing heavy, so `fem view` never loads DOLFINx.
"""


class SceneError(ValueError):
    """A scene (or a command line) that cannot be run, with a one-line reason."""


class SolverError(RuntimeError):
    """The time integration failed; the message says where and why."""


class RunInterrupted(Exception):
    """SIGINT/SIGTERM stopped a run; its partial outputs (and a checkpoint) were kept."""

    def __init__(self, signum: int, t: float, result):
        super().__init__(f"interrupted by signal {signum} at t = {t:.6g}")
        self.signum, self.t, self.result = signum, t, result
