"""One run of a scene: build what it needs, step it, compare with the analytic stages, write outputs."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem.core import analytic, compat, output as io
from fem.open_cell import checkpoint, dead_zone, diagnostics, meshing, resolution, spacetime
from fem.open_cell.discretisation import FIELD_NAMES, H_TILDE, R_FIELD, Discretisation
from fem.core.run_template import Progress, RunProblem, execute, summary_of_run
from fem.open_cell.scene import Scene
from fem.core.errors import RunInterrupted, SceneError, SolverError
from fem.open_cell.cell_stepper import OpenCellStepper

log = logging.getLogger(__name__)


@dataclass
class RunResult:
    """What a script gets back from `fem.run`: the summary and the gathered frames (rank 0)."""

    scene: Scene
    summary: dict
    times: list
    out_dir: Path | None = None
    frames: dict = field(default_factory=dict)      # name -> [(ncells, k) nodal values] per time
    vertex_x: np.ndarray | None = None               # (ncells, 2)
    node_x: np.ndarray | None = None                 # (ncells, k)
    outflow_t: np.ndarray | None = None
    outflow_Q0: np.ndarray | None = None
    R_integral: np.ndarray | None = None             # ∫R dx after every step (with outflow_t)
    spacetime: spacetime.Recorder | None = None      # the rows of spacetime.h5 (with `out`)


def _vertices_on_rank0(scene, comm):
    """The mesh vertices, built (or read) on rank 0; an error there is raised on every rank."""
    err, x = None, None
    if comm.rank == 0:
        try:
            x = meshing.scene_vertices(scene)
        except SceneError as exc:
            err = str(exc)
    err = comm.bcast(err, root=0)
    if err:
        raise SceneError(err)
    return x


def run(scene, out: str | Path | None = None, overwrite: bool = False,
        progress: bool = False, comm=MPI.COMM_WORLD, restart: str | Path | None = None):
    """Run a 1-D scene; with `out`, write fields.xdmf, spacetime.h5, outflow.csv, summary.json,
    report.png and a checkpoint there.  With `restart`, continue from that folder's checkpoint.
    (`fem.run` takes a scene of either dimension, or a path, and calls this for a 1-D one.)"""
    t_start = time.perf_counter()
    cell = scene.open_cell()
    events = analytic.events(cell) if cell.model.saturated else None
    times = scene.output_times()
    if restart is not None and scene.scheme.ts in checkpoint.WITH_HISTORY:
        raise SceneError(f"scheme.ts = {scene.scheme.ts!r} carries the history of earlier steps, which a "
                         "checkpoint does not hold: a restart would silently drop its order; rerun from t = 0, "
                         "or use a one-step method (cn, beuler, theta, ssp)")
    ckpt = checkpoint.Checkpoint(Path(restart), scene) if restart is not None else None
    problem = OpenCellRun(scene, comm, cell, events, times, ckpt, restart, t_start)
    return execute(problem, out, overwrite, progress, restart)


class OpenCellRun(RunProblem):
    """The open cell handed to the run template (fem.core.run_template.execute): its mesh, scheme and
    stepper, its frames and checkpoints, and its summary (with the resolution check of an
    interpolated run: the same run on every other vertex, a second call of the template)."""

    def __init__(self, scene, comm, cell, events, times, ckpt, restart, t_start, companion: bool = False):
        self.scene, self.comm, self.cell, self.events, self.times = scene, comm, cell, events, times
        self.ckpt, self.restart, self.t_start, self.companion = ckpt, restart, t_start, companion
        self.timer: dict = {}
        self.writer = None
        self.solve_at, self.steps_at = [], []    # per output time of this process (not restored)

    def build(self, folder, flag, progress) -> None:
        scene, comm, cell, ckpt, times = self.scene, self.comm, self.cell, self.ckpt, self.times
        log.info("%s: %s, ts %s, CFL %g, to t = %g (%d output times)%s", scene.name, scene.scheme.label,
                 scene.scheme.ts, scene.scheme.cfl, times[-1], len(times),
                 f", restarting at t = {ckpt.t:.6g}" if ckpt else "")
        vertices = _vertices_on_rank0(scene, comm)
        if self.companion and vertices is not None:
            vertices = resolution.coarsen(vertices)
        mesh = compat.interval_mesh(comm, vertices)
        self.disc = disc = Discretisation(cell, mesh, scheme=scene.scheme, timer=self.timer, R_in=scene.cell.R_in)
        disc.set_initial(scene.cell.R0_function())
        _check_initial_layer(scene, disc, comm)
        _check_step_budget(scene, disc, times)
        self.checks = _checks_resolution(scene) and not self.companion
        self.edge = (dead_zone.initial_edge(disc, disc.u.x.array[: disc.n_owned])
                     if self.checks and dead_zone.applies(cell.model, scene.cell.R_in) else None)
        self.bar = bar = Progress(times[-1], comm, progress)
        self.stepper = stepper = OpenCellStepper(disc, progress=bar, stop_flag=flag)
        self.layouts = layouts = {FIELD_NAMES[i]: io.CanonicalLayout(disc, i) for i in (H_TILDE, R_FIELD)}
        if folder is not None and scene.output.fields:
            self.writer = io.FieldWriter(folder.path / "fields.xdmf", layouts)
        self.integral0 = sum(disc.integrals(stepper.state()))
        self.result = result = RunResult(scene, {}, times, frames={n: [] for n in layouts})
        if folder is not None and scene.output.spacetime_rows:
            result.spacetime = spacetime.Recorder(layouts, scene.output.spacetime_rows, times[-1],
                                                  lambda: _loaded_state(stepper))
            stepper.progress = _each_step(result.spacetime.after_step, bar)
        if ckpt is not None:
            mesh_hash = comm.bcast(layouts["R"].vertices_hash() if comm.rank == 0 else None, root=0)
            ckpt.check_scene(scene, mesh_hash)
            ckpt.restore(stepper, layouts, result)
            self.done = len(ckpt.frame_times)
            if self.writer is not None:
                for k in range(self.done):
                    self.writer.write({n: f[k] if comm.rank == 0 else None for n, f in result.frames.items()},
                                      times[k])
        if result.spacetime is not None:
            result.spacetime.after_step(float(stepper.ts.getTime()))   # the row at t = 0 (a restart: none)

    def timing(self, solve: float) -> None:
        self.solve_at.append(solve)
        self.steps_at.append(self.stepper.steps)

    def frame(self, t: float) -> None:
        self.stepper.state()
        gathered = {n: lay.gather(self.disc.u.x.array) for n, lay in self.layouts.items()}
        if self.writer is not None:
            self.writer.write(gathered, t)
        if self.comm.rank == 0:
            for n, g in gathered.items():
                self.result.frames[n].append(g)

    def save(self, path: Path, t: float, done: int) -> None:
        checkpoint.save(path, self.scene, self.stepper, self.layouts, self.result, t, done)

    def conclude(self, stop, done: int, solve: float) -> dict:
        scene, comm, cell, stepper, disc, result = self.scene, self.comm, self.cell, self.stepper, self.disc, self.result
        self.bar.done()
        coarse = None
        if self.checks and stop is None:
            log.info("resolution check: the same run on every other vertex")
            quiet = replace(scene, output=replace(scene.output, fields=False, spacetime_rows=0))
            companion = OpenCellRun(quiet, comm, cell, self.events, self.times, None, None, time.perf_counter(),
                                    companion=True)
            try:
                coarse = execute(companion, None, False, False, None)
            except SolverError as exc:
                coarse = str(exc)
            except RunInterrupted as exc:          # the finished run is kept and written
                coarse = f"interrupted by signal {exc.signum}"
        outflow_total = stepper.outflow_integral()
        if isinstance(stop, SolverError):        # the state is not usable: no balance to report
            mass_err = float("nan")
        else:
            inflow_total = float(cell.model.flux(scene.cell.R_in)) * (float(stepper.ts.getTime()))
            mass_err = (sum(disc.integrals(stepper.state())) + outflow_total - inflow_total - self.integral0) \
                / self.integral0
        if self.writer is not None:
            self.writer.close()
            self.writer = None
        rec = stepper.record
        result.times = self.times[:done]
        summary = None
        if comm.rank == 0:
            lay = self.layouts["R"]
            result.vertex_x, result.node_x = lay.vertex_x_all, lay.node_x_all
            result.outflow_t, result.outflow_Q0 = np.asarray(rec.t), np.asarray(rec.Q0)
            result.R_integral = np.asarray(rec.R_integral)
            total = time.perf_counter() - self.t_start
            details = _details(scene, cell, self.events, result, rec, stepper, disc, outflow_total)
            details.update(jit_s=self.timer.get("jit", 0.0), solve_at=self.solve_at, steps_at=self.steps_at)
            summary = summary_of_run(scene.name, 1, comm.size, stepper.steps, stepper.ts.getTime(),
                                     (total - solve, solve, total), mass_err, stop, isinstance(stop, SolverError),
                                     self.restart, details)
            if self.checks and stop is None:
                details["resolution"] = _assess(result, self.edge, coarse, scene, details["measured"]["R_max"])
            _check_positivity(details)
        return comm.bcast(summary, root=0)

    def write(self, folder_path: Path) -> None:
        io.on_rank0(self.comm, f"the outputs in {folder_path}", _write_outputs, folder_path, self.result,
                    self.stepper.record, self.cell)

    def discard(self) -> None:
        if self.writer is not None:
            self.writer.close()


def _check_initial_layer(scene, disc, comm) -> None:
    """R(x, 0) at the mesh's own nodes is finite and ≥ 0 (an expression may be checked on a
    grid that misses a singular point; collective)."""
    R = disc.u.x.array[disc.R_dofs]
    bad = R[~np.isfinite(R) | (R < 0)]
    found = comm.allgather(float(bad[0]) if bad.size else None)
    found = [v for v in found if v is not None]
    if found:
        raise SceneError(f"cell.R0 = {scene.cell.R0!r} gives R = {found[0]} at a mesh node; R(x, 0) must be "
                         "finite and ≥ 0")


def _check_step_budget(scene, disc, times) -> None:
    """The last output time is reachable: Δt ≤ CFL · h_min / max(E, v(0)) at every step (the speed
    only grows with R), so the run needs at least t_last / that many steps; refuse more than the
    stepper's limit rather than run for ever (the same on every rank)."""
    from fem.open_cell.cell_stepper import MAX_STEPS

    fewest = times[-1] * disc.speed_bound(0.0) / (scene.scheme.cfl * disc.h_min)
    if not fewest <= MAX_STEPS:
        raise SceneError(f"the last output time t = {times[-1]:.6g} needs at least {fewest:.3g} steps "
                         f"(Δt ≤ CFL·h_min/v = {scene.scheme.cfl * disc.h_min / disc.speed_bound(0.0):.3g} on this "
                         f"mesh), more than the {MAX_STEPS:.0e} a run may take; choose earlier output times")


def _checks_resolution(scene) -> bool:
    """Interpolated runs check their own resolution (the saturated ones have the analytic stages)."""
    return scene.output.resolution_check and scene.model.exchange == "interpolated"


def _assess(result: RunResult, edge, coarse, scene, R_max: float) -> dict:
    """The resolution verdict of a finished interpolated run (rank 0)."""
    R = result.frames["R"]
    x = result.node_x if R and R[0].shape[1] > 1 else result.vertex_x[:, 1:2]
    rows = resolution.edge_offsets(result.times, x, R, edge, R_max) if edge is not None else None
    if isinstance(coarse, str):
        log.warning("resolution check: the run on every other vertex did not finish (%s); no error "
                    "estimate", coarse)
        diffs = None
    else:
        diffs = resolution.frame_differences(result, coarse) if coarse is not None else None
    out = resolution.assess(len(result.vertex_x), scene.cell.L, rows, diffs)
    if isinstance(coarse, str):
        out["companion_failure"] = coarse
    return out


def _loaded_state(stepper: OpenCellStepper) -> np.ndarray:
    """The stepper's state in the dolfinx function, ghosts included, for a gather (collective)."""
    stepper.state()
    return stepper.disc.u.x.array


def _each_step(*callbacks):
    """One post-step callback of t that calls each of callbacks in turn."""
    def call(t: float) -> None:
        for cb in callbacks:
            cb(t)
    return call


def _write_outputs(path: Path, result: RunResult, rec, cell) -> None:
    rows = result.spacetime.arrays() if result.spacetime is not None else None
    if rows is not None:
        sc = result.scene
        spacetime.write(path / spacetime.NAME, rows, {
            "scene": sc.name, "scheme": f"{sc.scheme.label} {sc.scheme.ts}", "cells": result.summary["open_cell"]["cells"],
            "rows_requested": sc.output.spacetime_rows, "t_final": result.spacetime.t_final,
            "complete": result.summary["complete"], "d": sc.model.d, "gamma": sc.model.gamma})
    io.write_outflow_csv(path / "outflow.csv", rec.t, rec.Q0)
    io.write_json(path / "summary.json", result.summary)
    if result.times:
        from fem.open_cell.report import plot_run

        plot_run(result, cell, path / "report.png")


POSITIVITY_BOUND = 1e-12   # relative to R_max: what the limiter may leave below 0 (round-off)


def _check_positivity(details: dict) -> None:
    """Warn of a positivity violation beyond the stated bound.  The positivity device's work (cells whose
    mean of R went negative, and the mass it moved to the positive cells, conserving the total) is a
    figure of the run: summary.json's measured.negative_mean_cells and redistributed_mass, and a row
    of the table `fem run` prints (docs/scenes.md)."""
    m = details["measured"]
    if m["R_min"] < -POSITIVITY_BOUND * max(m["R_max"], 1.0):
        log.warning("positivity: min R = %.3e is below the bound -%.1e R_max", m["R_min"], POSITIVITY_BOUND)
    if m["negative_mean_cells"]:
        log.info("positivity device: %d cell(s) had a negative mean of R; their mass %.3e was taken from the "
                 "positive cells (mass is conserved)", m["negative_mean_cells"], m["redistributed_mass"])


def frame_errors(times, vertex_x, node_x, frames, reference, stage) -> list[dict]:
    """Per output time: absolute and floored-relative L1 errors of R and h̃, L∞ of R."""
    errs, norms, linf = {"R": [], "h_tilde": []}, {"R": [], "h_tilde": []}, []
    for k, t in enumerate(times):
        for name, exact in zip(("R", "h_tilde"), reference):
            e, n, emax = diagnostics.l1_error(vertex_x, node_x, frames[name][k],
                                              lambda x, f=exact, t=t: f(x, t))
            errs[name].append(e)
            norms[name].append(n)
            if name == "R":
                linf.append(emax)
    rel = {n: diagnostics.floored_relative(errs[n], norms[n]) for n in errs}
    return [{"t": t, "stage": stage(t), "rel_l1_R": rel["R"][k], "rel_l1_h_tilde": rel["h_tilde"][k],
             "l1_R": errs["R"][k], "l1_h_tilde": errs["h_tilde"][k], "linf_R": linf[k]}
            for k, t in enumerate(times)]


def _details(scene, cell, events, result, rec, stepper, disc, outflow_total) -> dict:
    """The open cell's part of summary.json: the scheme, analytic events, measured figures and per-frame
    errors (rank 0 only: nothing here may communicate)."""
    reference = analytic.reference_for(scene, cell)
    stage = lambda t: analytic.stage(cell.saturated_equivalent(), t)  # noqa: E731
    frames = [] if reference is None else frame_errors(result.times, result.vertex_x, result.node_x,
                                                       result.frames, reference, stage)
    q = np.asarray(rec.Q0)
    out = {
        "model": {"velocity": scene.model.velocity, "exchange": scene.model.exchange, "R0": scene.cell.R0,
                  "R_in": scene.cell.R_in},
        "scheme": scene.scheme.family, "degree": scene.scheme.degree, "ts": scene.scheme.ts,
        "cfl": scene.scheme.cfl, "assembler": stepper.assembler, "cells": int(len(result.vertex_x)),
        "dofs": int(disc.W.dofmap.index_map.size_global * disc.W.dofmap.index_map_bs),
        "analytic": {k: float(v) for k, v in events.items()} if events else None,
        "measured": {
            "R_max": rec.R_max, "t_R_max": rec.t_R_max, "x_R_max": rec.x_R_max,
            "t_Qmax": float(np.asarray(rec.t)[int(np.argmax(q))]) if len(q) else None,
            "Q_max": float(q.max()) if len(q) else None,
            "outflow_integral": stepper.outflow_method,
            "outflow_total": outflow_total,
            "R_min": rec.R_min, "cfl_max": rec.cfl_max, "limited_cells": rec.limited_cells,
            "negative_mean_cells": stepper.limiter.negative_means if stepper.limiter else 0,
            "redistributed_mass": stepper.limiter.redistributed if stepper.limiter else 0.0,
        },
        "dead_zone": None if stepper.dead_zone is None else {
            "x0": stepper.dead_zone.edge.x0, "speed": stepper.dead_zone.edge.speed,
            "moved_mass": stepper.dead_zone.moved, "to_outflow": stepper.dead_zone.to_outflow},
        "errors": frames,
    }
    if events is None:
        del out["analytic"]
    return out

