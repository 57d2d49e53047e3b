"""`fem ARGS` in this Python process: the CLI's exit status, stdout and stderr, as a subprocess
would give them, without the 2 s of a new interpreter loading DOLFINx.

Every serial `run_cli` of the tests and the fuzzer's cases run here.  A call must not leak state
into the next one: the loggers cli.main configures (the root's handlers, where pytest captures)
and PETSc's options database are put back after each call (`PETSc.Options().clear()` does not
empty the global database; each key is deleted).
"""
from __future__ import annotations

import contextlib
import io
import logging
import os
import subprocess


def run_fem(*args, cwd=None) -> subprocess.CompletedProcess:
    """cli.main(args) with stdout and stderr captured; an exception that escapes it is raised here
    (in a subprocess it would be a traceback)."""
    from fem import cli

    argv = [str(a) for a in args]
    # cli.main configures these loggers (the root's handlers too, where pytest's capture lives):
    # put them back afterwards
    loggers = [logging.getLogger(name) for name in (None, "fem", "ffcx", "UFL", "dolfinx")]
    saved = [(list(lg.handlers), lg.level, lg.propagate) for lg in loggers]
    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
    from petsc4py import PETSc

    options = PETSc.Options()
    saved_options = options.getAll()
    code = None
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            try:
                code = cli.main(argv)
            except SystemExit as exc:
                code = exc.code
    finally:
        os.chdir(here)
        for key in options.getAll():                 # no call's options reach the next one
            options.delValue(key)                    # (Options.clear() leaves the global database)
        for key, value in saved_options.items():
            options.setValue(key, value)
        for lg, (handlers, level, propagate) in zip(loggers, saved):
            lg.handlers[:], lg.propagate = handlers, propagate
            lg.setLevel(level)
    code = 0 if code is None else code
    return subprocess.CompletedProcess(["fem", *argv], code, out.getvalue(), err.getvalue())
