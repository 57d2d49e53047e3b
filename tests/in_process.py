"""`fem ARGS` in this Python process: the CLI's exit status, stdout and stderr, as a subprocess
would give them, without the 2 s of a new interpreter loading DOLFINx.

For the many bad-input cases (and the fuzzer).  A run that leaks state into the next one would
be a finding too: the logger's handlers and PETSc's options are put back after each call.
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
    fem_log = logging.getLogger("fem")               # cli.main configures it: put it back afterwards
    saved = (list(fem_log.handlers), fem_log.level, fem_log.propagate)
    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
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
        from petsc4py import PETSc

        PETSc.Options().clear()                      # no call's options reach the next one
        fem_log.handlers[:], fem_log.propagate = saved[0], saved[2]
        fem_log.setLevel(saved[1])
    code = 0 if code is None else code
    return subprocess.CompletedProcess(["fem", *argv], code, out.getvalue(), err.getvalue())
