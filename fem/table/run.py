"""A run of a table scene (fem.table.scene): build the table and its scheme, step it with PETSc TS
(fem.table.stepper), check the balance, and write fields.xdmf, outflow.csv, summary.json and a
checkpoint (fem.table.output, fem.table.checkpoint)."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem.core import compat, scene_file
from fem.core.errors import SceneError, SolverError
from fem.core.run_template import Progress, RunProblem, execute, summary_of_run
from fem.table import checkpoint as ckpt_mod
from fem.table.output import CanonicalTable, TableXDMF, _write_outputs
from fem.table.scene import TableScene, depends_on_t, field_function
from fem.table.stepper import TableStepper

log = logging.getLogger(__name__)


def build_table(spec, comm):
    """(mesh, facet tags, Sides, δ of points) of a table spec."""
    from fem.table import geometry as T
    from fem.table.scheme import Sides

    mesh, tags = T.build(spec, comm)
    if spec.file is None:
        names = _side_names(spec)
        outline = T.outline(spec)
        kinds = {k + 1: bool(outline.kinds[k] == T.OPEN) for k in range(len(names))} \
            if spec.shape != "disc" else {1: "rim" not in spec.walls}
        sides = Sides({k: names[k - 1] for k in kinds}, kinds)
        if spec.shape == "disc":
            radius = float(spec.size[0])
            delta = (lambda p: np.maximum(radius - np.hypot(p[:, 0], p[:, 1]), 0.0)) if "rim" not in spec.walls \
                else (lambda p: np.full(len(p), np.inf))
        else:
            a, b = outline.open_segments()
            delta = lambda p: T.distance_to_open_edges(p, None, (a, b))
    else:
        sides = Sides({T.OPEN: "open", T.WALL: "wall"}, {T.OPEN: True, T.WALL: False})
        segs = T.facet_segments(mesh, tags, T.OPEN, comm)
        delta = lambda p: T.distance_to_open_edges(p, None, segs)
    return mesh, tags, sides, delta


def _side_names(spec) -> list[str]:
    if spec.shape == "disc":
        return ["rim"]
    if spec.shape == "rectangle":
        return ["bottom", "right", "top", "left"]
    n = 6 if spec.shape == "lshape" else len(spec.vertices) - (1 if np.allclose(spec.vertices[0], spec.vertices[-1]) else 0)
    return [f"side{k + 1}" for k in range(n)]


@dataclass
class TableResult:
    scene: TableScene
    times: list
    frames: dict = field(default_factory=dict)     # name -> list of arrays at the output times (owned entries)
    summary: dict = field(default_factory=dict)
    out_dir: Path | None = None
    surface: object = None
    outflow_t: list = field(default_factory=list)
    outflow_q: list = field(default_factory=list)   # cumulative outflow per open side (rank 0)
    solve_at: list = field(default_factory=list)    # time-loop seconds to each output time of this run
    steps_at: list = field(default_factory=list)    # steps to each output time (of this run, after a restart)
    drained_at: dict = field(default_factory=dict)  # output index -> the drained owned vertices then (this run)
    history: list = field(default_factory=list)     # a steady solve's (step, flux balance, residual) per state


def _check_everywhere(comm, bad_local: bool, message: str) -> None:
    """Raise the same SceneError on every rank if any rank found the input bad."""
    if comm.allreduce(bool(bad_local), op=MPI.LOR):
        raise SceneError(message)


def run(sc: TableScene, out=None, overwrite: bool = False, progress: bool = False, comm=None,
        restart=None) -> TableResult:
    """Run a 2-D scene; with `out`, write fields.xdmf, table.xdmf, outflow.csv, summary.json and a
    checkpoint there.  With `restart`, continue from that folder's checkpoint.  SIGINT and SIGTERM stop
    the run after a complete step, with a checkpoint and the partial outputs (RunInterrupted)."""
    comm = comm or MPI.COMM_WORLD
    wall0 = time.perf_counter()
    ckpt = ckpt_mod.TableCheckpoint(Path(restart), comm) if restart is not None else None
    return execute(TableRun(sc, comm, ckpt, restart, wall0), out, overwrite, progress, restart)


class TableRun(RunProblem):
    """A table handed to the run template (fem.core.run_template.execute): the mesh and its scheme,
    the heap and the layer at t = 0, the stepper, the frames and checkpoints, and the summary."""

    def __init__(self, sc: TableScene, comm, ckpt, restart, wall0: float):
        self.sc, self.comm, self.ckpt, self.restart, self.wall0 = sc, comm, ckpt, restart, wall0
        self.writer = None

    def build(self, folder, flag, progress) -> None:
        from fem.table import geometry as T
        from fem.table.scheme import TableScheme

        sc, comm, ckpt = self.sc, self.comm, self.ckpt
        mesh, tags, sides, delta_of = build_table(sc.table, comm)
        self.mesh, self.tags, self.sides = mesh, tags, sides
        names = sc.names()
        self.surf = surf = TableScheme(mesh, tags, sides, sc.table_model(), degree=sc.scheme.degree,
                                       direction=sc.scheme.direction, hamiltonian=sc.scheme.hamiltonian,
                                       assembler=sc.scheme.assembler, layer=sc.scheme.layer)
        if not sides.open_tags and sc.heap.source in (0, 0.0):
            raise SceneError("the table has no open edge and the heap no source: nothing can move; "
                             "open a side (table.walls) or pour (heap.source)")
        Xv = surf.X
        pts_v = _points(Xv, delta_of)
        h0 = field_function(sc.heap.h0, "heap.h0", names)(pts_v)
        _check_everywhere(comm, not np.all(np.isfinite(h0)), "heap.h0 is not finite at every vertex (NaN or inf)")
        negative = comm.allreduce(int(np.sum(h0[: surf.nh] < 0)))
        if negative:
            lowest = comm.allreduce(float(np.min(h0, initial=np.inf)), op=MPI.MIN)
            raise SceneError(f"heap.h0 is negative at {negative} vertices (min {lowest:.3g}); a heap has h ≥ 0")
        h0[surf.fixed] = 0.0
        centroids = Xv[surf.cells_h].mean(axis=1)
        pts_c = _points(centroids, delta_of)
        R0 = field_function(sc.heap.R0, "heap.R0", names)(_points(surf.R_points, delta_of))
        _check_everywhere(comm, not np.all(np.isfinite(R0)) or np.any(R0 < 0),
                          "heap.R0 must be finite and ≥ 0 everywhere")
        src_f = field_function(sc.heap.source, "heap.source", names, with_t=True)
        if not (isinstance(sc.heap.source, (int, float)) and sc.heap.source == 0):
            def source(t, _pts=pts_c):
                return src_f(_pts, t)
            test = source(0.0)
            _check_everywhere(comm, not np.all(np.isfinite(test)) or np.any(test < 0),
                              "heap.source must be finite and ≥ 0 (grains are poured, not taken)")
            surf.source = source
            surf.source_steady = not depends_on_t(sc.heap.source)
        self.local = None
        if sc.steady is not None:                   # the equilibrium only (fem.table.steady)
            from fem.table.steady import LocalSteps

            if not sides.open_tags:
                raise SceneError("a steady solve needs an open side: on a closed table the poured mass has "
                                 "nowhere to go and there is no equilibrium")
            rates = surf.source(0.0)              # constant in time (fem.table.scene)
            _check_everywhere(comm, not np.all(rates > 0),
                              "a steady solve needs heap.source > 0 on every triangle (the equilibrium is "
                              "unique only so)")
            self.local = LocalSteps(surf, sc.steady, surf.total(rates))
        finite_delta = np.where(np.isfinite(pts_v["delta"]), pts_v["delta"], 0.0)
        delta_max = comm.allreduce(float(np.max(finite_delta, initial=0.0)), op=MPI.MAX)
        self.events = sc.events(max(delta_max, 1e-12))
        self.times = times = [scene_file.evaluate_time(t, self.events) for t in sc.output.times] \
            if self.local is None else [PSEUDO_TIME_CAP]
        if any(t < 0 for t in times) or any(b <= a for a, b in zip(times, times[1:])):
            raise SceneError(f"output.times must be ≥ 0 and strictly increasing, got {times}")
        self.quality = quality = T.quality(mesh)
        self.vertices = comm.allreduce(surf.nh)
        log.info("%s: %d triangles, %d vertices (radius ratio ≥ %.2f) on %d rank(s), to t = %g%s", sc.name,
                 quality["triangles"], self.vertices, quality["radius_ratio_min"], comm.size, times[-1],
                 f", restarting at t = {ckpt.t:.6g}" if ckpt else "")
        if self.local is None:
            self.bar = bar = Progress(times[-1], comm, progress)
        else:                                       # a steady solve's progress: its steps of max_steps
            self.bar = Progress(sc.steady.max_steps, comm, progress, label="step")

            def bar(t):
                self.bar(self.stepper.steps)
        self.result = result = TableResult(sc, times, frames={"h": [], "R": []}, surface=surf)

        def outflow_row(st):
            result.outflow_t.append(st.t)
            result.outflow_q.append(np.array(st.state[2]))
        from fem.table import drained as drained_mod

        poured = not (isinstance(sc.heap.source, (int, float)) and sc.heap.source == 0)
        self.drained = drained_mod.DrainedSet(surf) \
            if sc.scheme.dead_zone and drained_mod.applies(surf, poured) else None
        self.stepper = stepper = TableStepper(surf, h0, R0, sc.scheme.step_fraction, progress=bar, stop_flag=flag,
                                              records=[outflow_row], drained=self.drained, local=self.local)
        self.mass0 = surf.mass(h0, R0)
        self.table = table = CanonicalTable(surf) if (folder is not None or ckpt is not None) else None
        if folder is not None and sc.output.fields:
            self.writer = TableXDMF(folder.path / "fields.xdmf", surf, table)
        if ckpt is not None:
            if self.local is not None and ckpt.frame_times:   # a settled steady solve: its one frame's time
                self.times = times = result.times = list(ckpt.frame_times)
            ckpt.check_scene(sc, table, times)
            self.done = ckpt.restore(stepper, table, result)
            self.mass0 = ckpt.mass0
            if self.writer is not None:
                for k in range(self.done):
                    self.writer.write(times[k], result.frames["h"][k], result.frames["R"][k])
        else:
            result.outflow_t.append(0.0)
            result.outflow_q.append(np.zeros(stepper.nq))

    def timing(self, solve: float) -> None:
        self.result.solve_at.append(solve)
        self.result.steps_at.append(self.stepper.steps)

    def frame(self, t: float) -> None:
        if self.local is not None:                  # the steady solve's one frame, where it settled
            self.times = self.result.times = [t]
        h, R, _ = self.stepper.state
        self.result.frames["h"].append(h.copy())
        self.result.frames["R"].append(R.copy())
        if self.drained is not None:
            self.result.drained_at[len(self.result.frames["h"]) - 1] = self.drained.drained[: self.surf.nh].copy()
        if self.writer is not None:
            self.writer.write(t, h, R)

    def save(self, path: Path, t: float, done: int) -> None:
        ckpt_mod.save(path, self.sc, self.stepper, self.table, self.result, t, done, self.mass0)

    def conclude(self, stop, done: int, solve: float) -> dict:
        sc, comm, surf, stepper, result, sides = self.sc, self.comm, self.surf, self.stepper, self.result, self.sides
        self.bar.done()
        failed = isinstance(stop, SolverError)
        result.times = self.times[:done]
        h, R, _ = stepper.state
        q = stepper.outflow()
        poured_total = _poured(surf, result) if surf.source is not None else 0.0
        mass = surf.mass(h, R)
        balance = (float("nan") if failed else
                   (mass + float(np.sum(q)) - poured_total - self.mass0) / max(self.mass0 + poured_total, 1e-300))
        steady = None
        if self.local is not None:                  # the equilibrium's balance: outflow rates against the source
            q = comm.bcast(np.array(self.local.outflow_rate), root=0)
            poured_total = self.local.source_total
            balance = float("nan") if failed else (float(np.sum(q)) - poured_total) / poured_total
            result.history = self.local.history
            steady = {"settled": bool(stepper.settled), "flux_balance": self.local.balance,
                      "residual": self.local.residual, "pseudo_time": stepper.t,
                      "tolerance": sc.steady.tolerance, "residual_tolerance": sc.steady.residual,
                      "window": sc.steady.window}
        R_top = max([float(np.max(np.abs(R_), initial=0.0)) for R_ in [*result.frames["R"], R]])
        Rmax = comm.allreduce(max(R_top if np.isfinite(R_top) else 0.0, 1e-300), op=MPI.MAX)
        if self.writer is not None:
            self.writer.close()
            self.writer = None
        total = time.perf_counter() - self.wall0
        return summary_of_run(
            sc.name, 2, comm.size, stepper.steps, stepper.t, (total - solve, solve, total), balance,
            stop, failed, self.restart,
            {"triangles": self.quality["triangles"], "vertices": self.vertices, "dofs_R": comm.allreduce(surf.nR),
             "mass_initial": self.mass0, "mass_final": mass, "poured": poured_total,
             "outflow": {sides.names[t]: float(v) for t, v in zip(sides.open_tags, q)},
             "stage_evaluations": stepper.stage_evaluations,
             "rhs": "native" if stepper.native is not None else "python",
             "drained_set": self.drained is not None,
             "drained_mass_moved": comm.allreduce(stepper.drained_moved),
             "steady": steady,
             "min_R": stepper.min_R, "min_R_rel": stepper.min_R / Rmax,
             "mesh_quality": self.quality, "events": self.events, "times": self.times[:done]})

    def write(self, folder_path: Path) -> None:
        from fem.core import compat, output as io

        compat.write_xdmf_mesh_tags(str(folder_path / "table.xdmf"), self.mesh, self.tags)   # collective
        io.on_rank0(self.comm, f"the outputs in {folder_path}", _write_outputs, folder_path, self.result, self.surf)


PSEUDO_TIME_CAP = 1e300       # a steady solve's goal: it ends where it settles (fem.table.steady)


def _points(P, delta_of) -> dict:
    x, y = P[:, 0], P[:, 1]
    return {"x": x, "y": y, "r": np.hypot(x, y), "delta": delta_of(P)}


def _poured(surf, result) -> float:
    """∫∫ f dx dt by the trapezoidal rule on the steps (exact for a source constant in time)."""
    t = np.asarray(result.outflow_t)
    rates = [surf.total(surf.source(tt)) for tt in (t[0], t[-1])]
    if rates[0] == rates[1]:
        return rates[0] * (t[-1] - t[0])
    vals = np.array([surf.total(surf.source(tt)) for tt in t])
    return compat.trapezoid(vals, t)
