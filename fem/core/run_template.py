"""The run template of both dimensions: `execute(problem, ...)` runs what a wing hands it.

A run of either dimension is

    with stop_on_signals(flag):                      SIGINT/SIGTERM only set the flag
        folder = OutputFolder(out)                   a hidden folder beside --out, locked
        problem.build(folder, flag, progress)        the mesh, the scheme, its Stepper, a --restart
        for each output time t:                      step_through: advance, then
            problem.frame(t)                         the frame (gathered, written)
            problem.save(folder / checkpoint.h5)     the checkpoint; a signal saves the state where it
                                                     stopped, a solver failure keeps the last good one
        summary = problem.conclude(stop, done, solve) the balance and the one summary.json schema
        problem.write(folder)                        summary.json and the wing's own files (rank 0)
        out_dir = commit(folder, stop, restart)      "name.failed"/"name.interrupted" beside old results
        raise_stop(stop, result)                     SolverError or RunInterrupted after the outputs

What differs between the dimensions is the problem object: `fem.open_cell.cell_run.OpenCellRun` and
`fem.table.run.TableRun`.  The open cell's resolution check is a second call of `execute` (on every
other vertex, without outputs) from its `conclude`.
"""
from __future__ import annotations

import contextlib
import signal
import sys
import threading
import time
from pathlib import Path

from fem.core.checkpoint_file import NAME
from fem.core.errors import RunInterrupted, SolverError
from fem.core.stepping import Interrupted


WINGS = {1: "open_cell", 2: "table"}


def summary_of_run(scene: str, dimension: int, ranks: int, steps: int, t_reached: float, wall: tuple,
                   mass_balance: float, stop, failed: bool, restart, details: dict) -> dict:
    """summary.json, one schema for both dimensions (docs/scenes.md, "Outputs").  The common keys first: the scene,
    `dimension`, ranks, steps, `t_reached`, `wall_s` = {setup, solve, total} (seconds; setup is all
    but the time loop), the relative `mass_balance`, `complete`, `failure` (a solver failure's
    message, else null) and `restarted_from`; then what belongs to one dimension, under its wing's
    name ("open_cell" or "table")."""
    setup, solve, total = wall
    return {"scene": scene, "dimension": dimension, "ranks": ranks, "steps": steps, "t_reached": float(t_reached),
            "wall_s": {"setup": setup, "solve": solve, "total": total}, "mass_balance": mass_balance,
            "complete": stop is None, "failure": str(stop) if failed else None,
            "restarted_from": str(restart) if restart is not None else None,
            WINGS[dimension]: details}


class Progress:
    """Progress on stderr from rank 0: a bar on a terminal (every 0.5 s), else a line per 10%."""

    def __init__(self, t_final: float, comm, enabled: bool = True, label: str = "t"):
        self.t_final, self.enabled, self.label = t_final, enabled and comm.rank == 0, label
        self.tty = sys.stderr.isatty()
        self.last, self.start, self.next_tenth = 0.0, time.perf_counter(), 1

    def __call__(self, t: float) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        f = min(1.0, t / self.t_final)
        if not self.tty:
            if f * 10 >= self.next_tenth:
                self.next_tenth = int(f * 10) + 1
                sys.stderr.write(f"progress {100 * f:5.1f}%  {self.label} = {t:.6g}  {now - self.start:.1f} s\n")
            return
        if now - self.last < 0.5:
            return
        self.last = now
        bar = "#" * int(30 * f)
        value = f"{t:9.3f}" if self.label == "t" else f"{t:9.0f}"
        sys.stderr.write(f"\r[{bar:<30}] {100 * f:5.1f}%  {self.label} = {value}  {now - self.start:6.1f} s")
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled and self.tty:
            sys.stderr.write("\r" + " " * 72 + "\r")
            sys.stderr.flush()


class StopFlag:
    """The signal (SIGINT/SIGTERM) that asked the run to stop, if any."""

    signum: int | None = None


@contextlib.contextmanager
def stop_on_signals(flag: StopFlag):
    """For the whole run, SIGINT and SIGTERM only set the flag (main thread only): the stepper
    stops after the current step, and a signal after the last step lets the run finish."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum, frame):
        flag.signum = signum

    for sig in previous:
        signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)


def step_through(stepper, times, done: int, at_output, save=None, timing=None):
    """Advance to each of times[done:]; after each, at_output(t) (the frame) and save(t, done) (the
    checkpoint, with done the frames so far); a stepper that has settled (a steady solve) gives one
    frame, at the time it settled.  Returns (stop, done): stop is None, the Interrupted
    (the state was saved where it stopped) or the SolverError (the last checkpoint stays good).
    `timing(solve_seconds)` is called after each output time with the time spent stepping so far."""
    solve = 0.0
    try:
        for t in times[done:]:
            t0 = time.perf_counter()
            stepper.advance_to(t)
            solve += time.perf_counter() - t0
            if timing is not None:
                timing(solve)
            settled = stepper.settled
            if settled:                          # a steady solve: its one frame, where it settled
                t = stepper.t
            at_output(t)
            done += 1
            if save is not None:
                save(t, done)
            if settled:
                break
    except Interrupted as exc:
        if save is not None:
            save(exc.t, done)
        return exc, done
    except SolverError as exc:
        return exc, done
    return None, done


def commit(folder, stop, restart) -> Path:
    """Move the finished folder to --out; a stopped run beside existing results goes to
    "name.failed" or "name.interrupted".  A completed restart drops its stale source folder."""
    target = folder.target
    if stop is not None and folder.target_exists():
        suffix = ".failed" if isinstance(stop, SolverError) else ".interrupted"
        target = folder.target.with_name(folder.target.name + suffix)
    out_dir = folder.commit(target)
    if restart is not None and stop is None:
        folder.drop_stale(Path(restart))          # its progress is now in --out
    return out_dir


def raise_stop(stop, result) -> None:
    """After the outputs: a solver failure is one SolverError naming the partial output, a signal
    is RunInterrupted carrying the result."""
    if isinstance(stop, SolverError):
        where = f"; the output so far is in {result.out_dir} (summary.json: complete = false)" \
            if result.out_dir else ""
        raise SolverError(f"{stop}{where}")
    if stop is not None:
        raise RunInterrupted(stop.signum, stop.t, result)


class RunProblem:
    """What a wing hands `execute`; each method is collective unless it says otherwise."""

    comm = None
    stepper = None          # a fem.core.stepping.Stepper, built by build()
    times: list             # the output times
    done: int = 0           # output times already written (restored from a checkpoint)
    result = None           # what the run returns (its .summary and .out_dir are set by execute)

    def build(self, folder, flag: StopFlag, progress: bool) -> None:
        """Build the mesh, the scheme and `self.stepper`, open the field writer in `folder` (None:
        no outputs) and restore a checkpoint."""
        raise NotImplementedError

    def frame(self, t: float) -> None:
        """The frame at output time t: gathered into the result, written to the fields file."""
        raise NotImplementedError

    def save(self, path: Path, t: float, done: int) -> None:
        """The checkpoint at time t, with `done` frames written."""
        raise NotImplementedError

    def timing(self, solve: float) -> None:
        """After each output time: the seconds spent stepping so far (for the result)."""

    def conclude(self, stop, done: int, solve: float) -> dict:
        """After the time loop: close the field writer and return summary.json (summary_of_run)."""
        raise NotImplementedError

    def write(self, folder_path: Path) -> None:
        """Collective: the wing's files beside the fields (summary.json among them)."""
        raise NotImplementedError

    def discard(self) -> None:
        """After an exception: close what is open (the field writer)."""


def execute(problem: RunProblem, out, overwrite: bool, progress: bool, restart):
    """Run a problem into `out` (or without outputs): see the module's docstring."""
    from fem.core.output import OutputFolder

    flag = StopFlag()
    with stop_on_signals(flag):
        comm = problem.comm
        folder = OutputFolder(Path(out), comm, overwrite, restart) if out is not None else None
        try:
            problem.build(folder, flag, progress)
            save = (lambda t, done: problem.save(folder.path / NAME, t, done)) if folder is not None else None
            solve = [0.0]

            def timing(seconds: float) -> None:
                solve[0] = seconds
                problem.timing(seconds)

            stop, done = step_through(problem.stepper, problem.times, problem.done, problem.frame, save, timing)
            result = problem.result
            result.summary = problem.conclude(stop, done, solve[0])
            if folder is not None:
                problem.write(folder.path)
                result.out_dir = commit(folder, stop, restart)
            raise_stop(stop, result)
            return result
        except BaseException:
            problem.discard()
            if folder is not None and not folder.committed:
                folder.discard()
            raise
