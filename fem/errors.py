"""The two errors a user can meet; the CLI prints them as one line and exits with 2."""


class SceneError(ValueError):
    """A scene (or a command line) that cannot be run, with a one-line reason."""


class SolverError(RuntimeError):
    """The time integration failed; the message says where and why."""
