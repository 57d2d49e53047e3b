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


def on_rank0(comm, what: str, fn, *args) -> None:
    """Run a file-system action on rank 0; an OSError there becomes a SceneError on every rank
    (so the other ranks never wait in a collective that rank 0 has left)."""
    err = None
    if comm.rank == 0:
        try:
            fn(*args)
        except OSError as exc:
            err = f"cannot write {what}: {exc.strerror or exc}"
    err = comm.bcast(err, root=0)
    if err:
        raise SceneError(err)
