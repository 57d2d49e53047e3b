"""2-D scenes: a heap on a table, read from TOML, stepped with PETSc TS and written for ParaView.

A 2-D scene has a ``[table]`` section (fem.table) and a ``[heap]`` section::

    [model]                  # the keys of a 1-D scene, plus
    theta_n = 0.5            # the neutral slope θ_n (rad)
    [table]
    shape = "disc"           # "rectangle" | "disc" | "lshape" | "polygon"; or file = "table.msh"
    size = [300.0]           # rectangle [a, b]; disc [radius]; lshape [outer side]
    vertices = [[0, 0], ...] # polygon only (counter-clockwise)
    angle = 0.0              # degrees, a rotation about the origin
    cell_size = 10.0
    walls = []               # the wall sides (fem.table); every other side is open
    [heap]
    h0 = "(theta_n + eta) * delta"   # an expression of x, y, r, delta and the [model] names
    R0 = 0.0                 # a number or an expression of the same names
    source = 0.0             # f(x, y, t): grains poured per unit area and time
    [scheme]
    degree = 0               # R in DG-P0 (monotone), or DG-P1 (vertex-based limiter)
    direction = "vertex"     # s from the vertex-averaged ∇h (continuous P1), or "cell" (each triangle's ∇h)
    hamiltonian = "corrected"  # |∇h| at the vertices: Hopf–Lax on curvature-corrected values, or "hopf-lax"
    cfl = 0.9                # Δt = cfl × (the SSP coefficient) × the forward-Euler bound (fem.surface)
    epsilon = 1e-3           # the direction's regularisation, ε/θ_n
    assembler = "fused"      # the R form: FFCx's kernels in one numba loop (fem.fused_surface), or
                             # "dolfinx" (DOLFINx's assembler, the reference; equal to 1e-14)
    [output]
    times = ["t2", "t_end"]  # numbers or expressions of t1, t_exit, t2, t_end: the events of the
                             # 1-D open cell of length δ_max (the largest distance to an open edge)
    fields = true            # fields.xdmf: h (vertices), R, |∇h| and Q(R)s (triangles)
    records = 2000           # rows of outflow.csv (the outflow of every open side against time)

``delta`` is the distance to the nearest open edge, ``r`` the distance to the origin;
the [model] names are d, gamma, v0, alpha, xi_prime, v_uh, eta, theta_n and theta_max = θ_n + η.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, fields as dc_fields
from pathlib import Path

import numpy as np
from mpi4py import MPI

from . import scene as scene_mod, stepping
from .errors import RunInterrupted, SceneError, SolverError

log = logging.getLogger(__name__)

MODEL_NAMES = ("d", "gamma", "v0", "alpha", "xi_prime", "v_uh", "eta", "theta_n", "theta_max")
FIELD_NAMES = ("x", "y", "r", "delta") + MODEL_NAMES


@dataclass(frozen=True)
class HeapSpec:
    h0: float | str = "(theta_n + eta) * delta"
    R0: float | str = 0.0
    source: float | str = 0.0


@dataclass(frozen=True)
class SurfaceScheme:
    degree: int = 0
    direction: str = "vertex"
    hamiltonian: str = "corrected"
    cfl: float = 0.9
    epsilon: float = 1e-3
    assembler: str = "fused"


@dataclass(frozen=True)
class SurfaceOutput:
    times: tuple = ("t2", "t_end")
    fields: bool = True
    records: int = 2000


@dataclass(frozen=True)
class SurfaceScene:
    model: scene_mod.ModelSpec
    theta_n: float
    table: object
    heap: HeapSpec
    scheme: SurfaceScheme
    output: SurfaceOutput
    name: str = "scene"
    base_dir: str = "."

    def names(self) -> dict:
        m = self.model
        out = {k: getattr(m, k) for k in MODEL_NAMES if hasattr(m, k)}
        out.update(theta_n=self.theta_n, theta_max=self.theta_n + m.eta)
        return out

    def surface_model(self):
        from .surface import SurfaceModel

        legacy = scene_mod.Scene(model=self.model)
        return SurfaceModel(legacy.open_cell().model, self.theta_n, self.scheme.epsilon)

    def events(self, delta_max: float) -> dict:
        from . import analytic

        legacy = scene_mod.Scene(model=self.model, cell=scene_mod.CellSpec(L=float(delta_max)))
        return analytic.events(legacy.open_cell().saturated_equivalent())


def is_surface(data: dict) -> bool:
    return "table" in data or "heap" in data


def from_dict(data: dict, name: str = "scene", base_dir: str = ".") -> SurfaceScene:
    from .table import TableSpec

    allowed = {"model", "table", "heap", "scheme", "output"}
    unknown = set(data) - allowed
    if unknown:
        raise SceneError(f"unknown section(s) {sorted(unknown)} in a 2-D scene; allowed: {sorted(allowed)}")
    for sec in allowed:
        if not isinstance(data.get(sec, {}), dict):
            raise SceneError(f"[{sec}] must be a table")
    model_raw = dict(data.get("model", {}))
    theta_n = model_raw.pop("theta_n", 0.5)
    if isinstance(theta_n, bool) or not isinstance(theta_n, (int, float)) or not (0 < theta_n < 10):
        raise SceneError(f"model.theta_n must be a positive number (rad), got {theta_n!r}")
    # the [model] checks of a 1-D scene (a nominal 1-D seed: the 2-D seed check is _validate's)
    legacy = scene_mod.from_dict({"model": model_raw, "cell": {"R0": 1.0}}, name=name, base_dir=base_dir)
    parts = {}
    for sec, cls in (("table", TableSpec), ("heap", HeapSpec), ("scheme", SurfaceScheme), ("output", SurfaceOutput)):
        raw = data.get(sec, {})
        known = {f.name: f for f in dc_fields(cls)}
        bad = set(raw) - set(known)
        if bad:
            raise SceneError(f"unknown key(s) {sorted(bad)} in [{sec}]; allowed: {sorted(known)}")
        kwargs = {}
        for k, v in raw.items():
            kwargs[k] = _typed(sec, k, v, known[k].type)
        parts[sec] = cls(**kwargs)
    table = parts["table"]
    if table.file is not None:
        p = Path(table.file)
        table = type(table)(**{**table.__dict__, "file": str(p if p.is_absolute() else Path(base_dir) / p)})
    sc = SurfaceScene(legacy.model, float(theta_n), table, parts["heap"], parts["scheme"], parts["output"],
                      name, base_dir)
    _validate(sc)
    return sc


def _typed(sec, key, value, annotation):
    if annotation in ("tuple[float, ...]", "tuple[tuple[float, float], ...]", "tuple[str, ...]", "tuple"):
        if not isinstance(value, (list, tuple)):
            raise SceneError(f"{sec}.{key} must be a list, got {value!r}")
        if annotation == "tuple[float, ...]":
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                raise SceneError(f"{sec}.{key} must be a list of numbers, got {value!r}")
            return tuple(float(v) for v in value)
        if annotation == "tuple[tuple[float, float], ...]":
            ok = all(isinstance(p, (list, tuple)) and len(p) == 2 and all(
                isinstance(c, (int, float)) and not isinstance(c, bool) for c in p) for p in value)
            if not ok:
                raise SceneError(f"{sec}.{key} must be a list of [x, y] pairs, got {value!r}")
            return tuple((float(a), float(b)) for a, b in value)
        if annotation == "tuple[str, ...]":
            if not all(isinstance(v, str) for v in value):
                raise SceneError(f"{sec}.{key} must be a list of side names, got {value!r}")
        return tuple(value)
    return scene_mod._typed(sec, key, value, annotation)


def _validate(sc: SurfaceScene) -> None:
    if not (0 < sc.scheme.cfl <= 1):
        raise SceneError(f"scheme.cfl must be in (0, 1] (1 is the monotone bound), got {sc.scheme.cfl}")
    if not (0 < sc.scheme.epsilon < 0.1):
        raise SceneError(f"scheme.epsilon must be in (0, 0.1), got {sc.scheme.epsilon}")
    if sc.scheme.assembler not in ("fused", "dolfinx"):
        raise SceneError(f"scheme.assembler of a 2-D scene is 'fused' or 'dolfinx', got {sc.scheme.assembler!r}")
    if sc.output.records < 2:
        raise SceneError(f"output.records must be ≥ 2, got {sc.output.records}")
    for key in ("h0", "R0", "source"):
        v = getattr(sc.heap, key)
        if isinstance(v, str):
            scene_mod._parse_field(v, f"heap.{key}", FIELD_NAMES + (("t",) if key == "source" else ()))
    if sc.model.exchange == "interpolated" and sc.heap.R0 in (0, 0.0) and sc.heap.source in (0, 0.0):
        raise SceneError("the interpolated exchange vanishes with R: give a seed heap.R0 > 0 or a source "
                         "heap.source > 0, else nothing moves")
    if not sc.output.times:
        raise SceneError("output.times must name at least one time")


def load(path, overrides=()) -> SurfaceScene:
    p = Path(path)
    data = scene_mod.read_toml(p)
    for item in overrides:
        scene_mod.apply_override(data, item)
    return from_dict(data, name=p.stem, base_dir=str(p.parent))


# -- the pieces of a run ---------------------------------------------------------------------
def field_function(value, key: str, names: dict, with_t: bool = False):
    """A number or an expression as a function of the point names (and t)."""
    if not isinstance(value, str):
        return lambda pts, t=0.0: np.full(len(pts["x"]), float(value))
    allowed = FIELD_NAMES + (("t",) if with_t else ())
    tree = scene_mod._parse_field(value, key, allowed)

    def f(pts, t=0.0):
        with np.errstate(all="ignore"):
            v = scene_mod._eval_field(tree, {**names, **pts, "t": t})
        return np.broadcast_to(np.asarray(v, float), np.shape(pts["x"])).copy()
    return f


def build_table(spec, comm):
    """(mesh, facet tags, Sides, δ of points) of a table spec."""
    from . import table as T
    from .surface import Sides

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


class TableControl:
    """The table's post-step objects (fem.stepping): the vertex-based limiter of a DG-P1 layer (a
    device: it runs before the scan), the record of min R and of the outflow rows, and the step
    Δt = cfl × (the SSP coefficient) × the forward-Euler bound of both monotone parts."""

    def __init__(self, st: "SurfaceStepper"):
        self.st = st

    def scan(self, step) -> tuple[bool, tuple]:
        st = self.st
        nh, nR = st.nh, st.nR
        R = step.state[nh:nh + nR]
        st.surf.limit(R)
        # a flag, not the minimum: a NaN on one rank would drop out of a MIN reduction
        finite = bool(np.isfinite(float(step.state[:nh].sum())) and np.isfinite(float(R.sum())))
        return finite, (-float(R.min(initial=0.0)), max(float(np.max(R, initial=0.0)), 0.0))

    def after_step(self, step, maxima: tuple) -> float:
        st = self.st
        neg_min, R_top = maxima
        st.min_R = min(st.min_R, -float(neg_min))
        for record in st.records:
            record(st)
        return self.dt(float(R_top))

    def dt(self, R_top: float) -> float:
        st = self.st
        return st.cfl * st.ssp * st.surf.stable_dt_at(R_top)


class SurfaceStepper(stepping.Stepper):
    """The table's TS (SSP Runge–Kutta, rks3 with 4 stages unless the PETSc options name another) on
    `fem.stepping.Stepper`, over the state (h, R, cumulative outflow of each open side): the owned
    vertices and triangles of each rank, the outflow on rank 0.  `records` are called after every
    accepted step with the stepper."""

    def __init__(self, surf, h0, R0, cfl: float, progress=None, stop_flag=None, records=()):
        from petsc4py import PETSc

        super().__init__(surf.comm, progress, stop_flag)
        self.surf, self.cfl, self.records = surf, cfl, list(records)
        self.nh, self.nR = surf.nh, surf.nR
        self.nq = len(surf.sides.open_tags) if self.comm.rank == 0 else 0
        n = self.nh + self.nR + self.nq
        self.X = PETSc.Vec().createMPI((n, PETSc.DECIDE), comm=self.comm)
        x = self.X.getArray()
        x[: self.nh], x[self.nh: self.nh + self.nR], x[self.nh + self.nR:] = h0[: self.nh], R0[: self.nR], 0.0
        self.F = self.X.duplicate()
        self.ts.setType("ssp")
        stepping.ssp_defaults()
        self.ts.setRHSFunction(self._rhs, self.F)
        self.control = TableControl(self)
        self.start(self.control, stepping.FiniteGuard(
            {"h": slice(0, self.nh), "R": slice(self.nh, self.nh + self.nR)}, self.comm))
        if self.ts.getType() != "ssp":
            raise SolverError(f"PETSc option -ts_type {self.ts.getType()} is not available for a 2-D scene: "
                              "its stepper is explicit SSP Runge–Kutta (-ts_ssp_type, -ts_ssp_nstages)")
        self.ssp = stepping.ssp_coefficient()
        if self.ssp <= 0:
            raise SolverError("the SSP method chosen by the PETSc options has no known SSP coefficient")
        self.min_R = self.comm.allreduce(float(np.min(R0[: self.nR], initial=0.0)), op=MPI.MIN)
        self.dt_next = self._dt_of_state()

    def _dt_of_state(self) -> float:
        R = self.state[1]
        R_top = self.comm.allreduce(max(float(np.max(R, initial=0.0)), 0.0), op=MPI.MAX)
        return self.control.dt(R_top)

    def _rhs(self, ts, t, X, F) -> None:
        x = X.getArray(readonly=True)
        f = F.getArray()
        nh, nR = self.nh, self.nR
        self.surf.rates(t, x[:nh], x[nh:nh + nR], f[:nh], f[nh:nh + nR], f[nh + nR:])

    @property
    def state(self):
        """(h, R, outflow): the owned entries (the outflow on rank 0; empty elsewhere)."""
        x = self.X.getArray(readonly=True)
        nh, nR = self.nh, self.nR
        return x[:nh], x[nh:nh + nR], x[nh + nR:]

    def resume(self, h, R, outflow, t: float, steps: int, min_R: float) -> None:
        """Continue from a checkpoint: the state (owned entries; the outflow on rank 0), time and step count."""
        x = self.X.getArray()
        x[: self.nh], x[self.nh: self.nh + self.nR] = h[: self.nh], R[: self.nR]
        if self.nq:
            x[self.nh + self.nR:] = outflow
        self.min_R = float(min_R)
        self.resume_at(float(t), int(steps), self._dt_of_state())

    def outflow(self) -> np.ndarray:
        """The cumulative outflow of every open side, on every rank."""
        return np.asarray(self.comm.bcast(np.array(self.state[2]), root=0))


@dataclass
class SurfaceResult:
    scene: SurfaceScene
    times: list
    frames: dict = field(default_factory=dict)     # name -> list of arrays at the output times (owned entries)
    summary: dict = field(default_factory=dict)
    out_dir: Path | None = None
    surface: object = None
    outflow_t: list = field(default_factory=list)
    outflow_q: list = field(default_factory=list)   # cumulative outflow per open side (rank 0)
    solve_at: list = field(default_factory=list)    # time-loop seconds to each output time of this run
    steps_at: list = field(default_factory=list)    # steps to each output time (of this run, after a restart)


def _check_everywhere(comm, bad_local: bool, message: str) -> None:
    """Raise the same SceneError on every rank if any rank found the input bad."""
    if comm.allreduce(bool(bad_local), op=MPI.LOR):
        raise SceneError(message)


def run(sc: SurfaceScene, out=None, overwrite: bool = False, progress: bool = False, comm=None,
        restart=None) -> SurfaceResult:
    """Run a 2-D scene; with `out`, write fields.xdmf, table.xdmf, outflow.csv, summary.json and a
    checkpoint there.  With `restart`, continue from that folder's checkpoint.  SIGINT and SIGTERM stop
    the run after a complete step, with a checkpoint and the partial outputs (RunInterrupted)."""
    from .run_path import StopFlag, stop_on_signals

    comm = comm or MPI.COMM_WORLD
    flag = StopFlag()
    with stop_on_signals(flag):
        return _run(sc, out, overwrite, progress, comm, restart, flag)


def _run(sc, out, overwrite, progress, comm, restart, flag) -> SurfaceResult:
    from . import compat, io, table as T
    from . import surface_checkpoint as ckpt_mod
    from .run_path import Progress, commit, raise_stop, step_through
    from .surface import Surface

    wall0 = time.perf_counter()
    ckpt = ckpt_mod.SurfaceCheckpoint(Path(restart), comm) if restart is not None else None
    folder = io.OutputFolder(Path(out), comm, overwrite, restart) if out is not None else None
    try:
        mesh, tags, sides, delta_of = build_table(sc.table, comm)
        names = sc.names()
        surf = Surface(mesh, tags, sides, sc.surface_model(), degree=sc.scheme.degree,
                       direction=sc.scheme.direction, hamiltonian=sc.scheme.hamiltonian,
                       assembler=sc.scheme.assembler)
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
        finite_delta = np.where(np.isfinite(pts_v["delta"]), pts_v["delta"], 0.0)
        delta_max = comm.allreduce(float(np.max(finite_delta, initial=0.0)), op=MPI.MAX)
        events = sc.events(max(delta_max, 1e-12))
        times = [scene_mod.evaluate_time(t, events) for t in sc.output.times]
        if any(t < 0 for t in times) or any(b <= a for a, b in zip(times, times[1:])):
            raise SceneError(f"output.times must be ≥ 0 and strictly increasing, got {times}")
        quality = T.quality(mesh)
        vertices = comm.allreduce(surf.nh)
        log.info("%s: %d triangles, %d vertices (radius ratio ≥ %.2f) on %d rank(s), to t = %g%s", sc.name,
                 quality["triangles"], vertices, quality["radius_ratio_min"], comm.size, times[-1],
                 f", restarting at t = {ckpt.t:.6g}" if ckpt else "")
        bar = Progress(times[-1], comm, progress)
        result = SurfaceResult(sc, times, frames={"h": [], "R": []}, surface=surf)

        def outflow_row(st):
            result.outflow_t.append(st.t)
            result.outflow_q.append(np.array(st.state[2]))
        stepper = SurfaceStepper(surf, h0, R0, sc.scheme.cfl, progress=bar, stop_flag=flag, records=[outflow_row])
        mass0 = surf.mass(h0, R0)
        table = CanonicalTable(surf) if (folder is not None or ckpt is not None) else None
        writer = None
        if folder is not None and sc.output.fields:
            writer = SurfaceXDMF(folder.path / "fields.xdmf", surf, table)
        done = 0
        if ckpt is not None:
            ckpt.check_scene(sc, table, times)
            done = ckpt.restore(stepper, table, result)
            mass0 = ckpt.mass0
            if writer is not None:
                for k in range(done):
                    writer.write(times[k], result.frames["h"][k], result.frames["R"][k])
        else:
            result.outflow_t.append(0.0)
            result.outflow_q.append(np.zeros(stepper.nq))

        def at_output(t: float) -> None:
            result.solve_at.append(time.perf_counter() - solve0)
            result.steps_at.append(stepper.steps)
            h, R, _ = stepper.state
            result.frames["h"].append(h.copy())
            result.frames["R"].append(R.copy())
            if writer is not None:
                writer.write(t, h, R)

        def save(t: float, done: int) -> None:
            ckpt_mod.save(folder.path / "checkpoint.h5", sc, stepper, table, result, t, done, mass0)

        solve0 = time.perf_counter()
        stop, done = step_through(stepper, times, done, at_output, save if folder is not None else None)
        solve_s = time.perf_counter() - solve0
        bar.done()
        failed = isinstance(stop, SolverError)
        result.times = times[:done]
        h, R, _ = stepper.state
        q = stepper.outflow()
        poured_total = _poured(surf, result) if surf.source is not None else 0.0
        mass = surf.mass(h, R)
        balance = (float("nan") if failed else
                   (mass + float(np.sum(q)) - poured_total - mass0) / max(mass0 + poured_total, 1e-300))
        R_top = max([float(np.max(np.abs(R_), initial=0.0)) for R_ in [*result.frames["R"], R]])
        Rmax = comm.allreduce(max(R_top if np.isfinite(R_top) else 0.0, 1e-300), op=MPI.MAX)
        result.summary = {
            "scene": sc.name, "dimension": 2, "ranks": comm.size, "triangles": quality["triangles"],
            "vertices": vertices, "dofs_R": comm.allreduce(surf.nR), "steps": stepper.steps,
            "t_final": stepper.t, "wall_s": time.perf_counter() - wall0, "solve_s": solve_s,
            "mass_initial": mass0, "mass_final": mass, "poured": poured_total,
            "outflow": {sides.names[t]: float(v) for t, v in zip(sides.open_tags, q)},
            "mass_balance_rel": balance, "min_R": stepper.min_R, "min_R_rel": stepper.min_R / Rmax,
            "mesh_quality": quality, "events": events, "times": times[:done], "complete": stop is None,
            "failure": str(stop) if failed else None,
            "restarted_from": str(restart) if restart is not None else None,
        }
        if folder is not None:
            if writer is not None:
                writer.close()
            compat.write_xdmf_mesh_tags(str(folder.path / "table.xdmf"), mesh, tags)   # collective
            io.on_rank0(comm, f"the outputs in {folder.path}", _write_outputs, folder.path, result, surf)
            result.out_dir = commit(folder, stop, restart)
            folder = None
        raise_stop(stop, result)
        return result
    finally:
        if folder is not None:
            folder.discard()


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
    return float(np.trapz(vals, t) if hasattr(np, "trapz") else np.trapezoid(vals, t))


def _write_outputs(path: Path, result: SurfaceResult, surf) -> None:
    """summary.json and outflow.csv (rank 0)."""
    from . import io

    io.write_json(path / "summary.json", result.summary)
    t = np.asarray(result.outflow_t)
    q = np.asarray(result.outflow_q)
    keep = np.unique(np.linspace(0, len(t) - 1, min(len(t), result.scene.output.records)).astype(int))
    names = [surf.sides.names[k] for k in surf.sides.open_tags]
    with open(path / "outflow.csv", "w") as fh:
        fh.write(",".join(["t"] + [f"outflow_{n}" for n in names]) + "\n")
        for i in keep:
            fh.write(",".join([repr(float(t[i]))] + [repr(float(v)) for v in q[i]]) + "\n")


class CanonicalTable:
    """The owned vertices and triangles of every rank, gathered on rank 0 in an order that does not
    depend on the partition: vertices sorted by (x, y), each triangle counter-clockwise from its
    smallest vertex, triangles sorted by their vertices.  So one rank and two write the same file."""

    def __init__(self, surf):
        comm = surf.comm
        im = surf.Vh.dofmap.index_map
        owned_n = im.size_local
        glob = np.concatenate([np.arange(owned_n, dtype=np.int64) + im.local_range[0],
                               np.asarray(im.ghosts, dtype=np.int64)])
        parts = comm.gather((surf.X[:owned_n], glob[:owned_n], glob[surf.cells_h]), root=0)
        self.comm, self.surf = comm, surf
        if comm.rank != 0:
            return
        self.vertex_counts = [len(p_[0]) for p_ in parts]
        self.cell_counts = [len(p_[2]) for p_ in parts]
        X = np.concatenate([p[0] for p in parts])
        G = np.concatenate([p[1] for p in parts])
        cells = np.concatenate([p[2] for p in parts])
        self.vertex_order = np.lexsort((X[:, 1], X[:, 0]))        # gathered position → canonical
        rank_of = np.empty(len(G), dtype=np.int64)
        rank_of[self.vertex_order] = np.arange(len(G))
        position = np.empty(int(G.max()) + 1, dtype=np.int64)
        position[G] = np.arange(len(G))
        tri = rank_of[position[cells]]                            # canonical vertex numbers
        local = tri.copy()                                        # ... in each rank's vertex order
        Xc = X[self.vertex_order]
        p0, p1, p2 = Xc[tri[:, 0]], Xc[tri[:, 1]], Xc[tri[:, 2]]
        cw = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p2[:, 0] - p0[:, 0]) * (p1[:, 1] - p0[:, 1]) < 0
        tri[cw] = tri[cw][:, ::-1]
        first = np.argmin(tri, axis=1)
        tri = np.stack([tri[np.arange(len(tri)), (first + k) % 3] for k in range(3)], axis=1)
        self.cell_order = np.lexsort((tri[:, 2], tri[:, 1], tri[:, 0]))
        self.geometry = Xc
        self.topology = tri[self.cell_order]
        # the canonical k-th vertex of each gathered triangle is its row_perm[k]-th local one
        self.row_perm = (local[:, None, :] == tri[:, :, None]).argmax(axis=2)

    def vertices(self, values: np.ndarray):
        """Owned vertex values → all of them on rank 0, canonical order (None elsewhere)."""
        parts = self.comm.gather(np.asarray(values)[: self.surf.nh], root=0)
        return np.concatenate(parts)[self.vertex_order] if self.comm.rank == 0 else None

    def cells(self, values: np.ndarray):
        """Owned triangle values (rows) → all of them on rank 0, canonical order (None elsewhere)."""
        parts = self.comm.gather(np.asarray(values)[: self.surf.ncells], root=0)
        return np.concatenate(parts)[self.cell_order] if self.comm.rank == 0 else None

    def cell_rows(self, rows: np.ndarray):
        """Per-vertex values of the owned triangles, (ncells, 1) or (ncells, 3) in each triangle's local
        vertex order → canonical triangles, each row in its canonical vertex order (rank 0)."""
        parts = self.comm.gather(np.asarray(rows)[: self.surf.ncells], root=0)
        if self.comm.rank != 0:
            return None
        g = np.concatenate(parts)
        if g.shape[1] == 3:
            g = np.take_along_axis(g, self.row_perm, axis=1)
        return g[self.cell_order]

    def scatter_vertices(self, canonical):
        """The inverse of `vertices`: canonical values on rank 0 → each rank's owned vertices."""
        parts = None
        if self.comm.rank == 0:
            g = np.empty_like(np.asarray(canonical, dtype=float))
            g[self.vertex_order] = canonical
            parts = np.split(g, np.cumsum(self.vertex_counts)[:-1])
        return self.comm.scatter(parts, root=0)

    def scatter_cell_rows(self, canonical):
        """The inverse of `cell_rows`: canonical rows on rank 0 → each rank's owned triangles' rows."""
        parts = None
        if self.comm.rank == 0:
            c = np.asarray(canonical, dtype=float)
            g = np.empty_like(c)
            g[self.cell_order] = c
            if g.shape[1] == 3:
                local = np.empty_like(g)
                np.put_along_axis(local, self.row_perm, g, axis=1)
                g = local
            parts = np.split(g, np.cumsum(self.cell_counts)[:-1])
        return self.comm.scatter(parts, root=0)


class SurfaceXDMF:
    """fields.xdmf + fields.h5 for ParaView: h on the vertices, R, |∇h| and Q(R)s on the triangles.

    P1 h is written as node data and the P0 fields as cell data, so nothing is averaged; a DG-P1
    layer is written as its triangle means (the conserved quantity).  Rank 0 writes, in the order
    of CanonicalTable."""

    def __init__(self, path: Path, surf, table: CanonicalTable | None = None):
        from .errors import on_rank0

        self.path, self.surf = Path(path), surf
        self.h5name = self.path.with_suffix(".h5").name
        self.table = table or CanonicalTable(surf)
        self.h5 = None
        self.frames: list[tuple[float, int]] = []
        # rank 0 writes; an OSError there (a full disk) is one SceneError on every rank
        self._on_rank0 = lambda what, fn, *args: on_rank0(surf.comm, what, fn, *args)
        self._on_rank0(str(self.path.with_suffix(".h5")), self._open)

    def _open(self) -> None:
        import h5py

        self.h5 = h5py.File(self.path.with_suffix(".h5"), "w")
        X = np.zeros((len(self.table.geometry), 3))
        X[:, :2] = self.table.geometry
        self.h5["mesh/geometry"] = X
        self.h5["mesh/topology"] = self.table.topology.astype(np.int64)
        self.h5.flush()
        self._write_xml()                            # valid, with no frame yet

    def write(self, t: float, h, R) -> None:
        surf = self.surf
        k = len(self.frames)
        surf.load(h, R)
        if surf.continuous_direction:
            surf.update_direction()
        cf = surf.cell_fields()
        flux = cf["flux"].x.array.reshape(-1, 2)[surf.cells_0]
        data = {"h": self.table.vertices(np.asarray(h, float)),
                "R": self.table.cells(surf.cell_means(np.asarray(R, float))),      # the triangle means
                "slope": self.table.cells(cf["slope"].x.array[surf.cells_0]),
                "flux": self.table.cells(np.hstack([flux, np.zeros((len(flux), 1))]))}
        self.frames.append((float(t), k))
        self._on_rank0(str(self.path), self._write_frame, k, data)

    def _write_frame(self, k: int, data: dict) -> None:
        g = self.h5.create_group(f"frame{k}")
        for name, values in data.items():
            g[name] = values
        self.h5.flush()
        self._write_xml()

    def _write_xml(self) -> None:
        n, c = len(self.table.geometry), len(self.table.topology)
        grids = []
        for t, k in self.frames:
            attrs = "".join(
                f'<Attribute Name="{name}" AttributeType="{kind}" Center="{center}">'
                f'<DataItem Dimensions="{dims}" NumberType="Float" Precision="8" Format="HDF">'
                f"{self.h5name}:/frame{k}/{name}</DataItem></Attribute>"
                for name, kind, center, dims in (("h", "Scalar", "Node", n), ("R", "Scalar", "Cell", c),
                                                 ("slope", "Scalar", "Cell", c),
                                                 ("flux", "Vector", "Cell", f"{c} 3")))
            grids.append(
                f'<Grid Name="heap" GridType="Uniform"><Time Value="{t!r}"/>'
                f'<Topology TopologyType="Triangle" NumberOfElements="{c}">'
                f'<DataItem Dimensions="{c} 3" NumberType="Int" Precision="8" Format="HDF">'
                f"{self.h5name}:/mesh/topology</DataItem></Topology>"
                f'<Geometry GeometryType="XYZ"><DataItem Dimensions="{n} 3" NumberType="Float" Precision="8" '
                f'Format="HDF">{self.h5name}:/mesh/geometry</DataItem></Geometry>{attrs}</Grid>')
        xml = ('<?xml version="1.0"?>\n<Xdmf Version="3.0"><Domain>'
               '<Grid Name="fields" GridType="Collection" CollectionType="Temporal">'
               + "\n".join(grids) + "</Grid></Domain></Xdmf>\n")
        self.path.write_text(xml)

    def close(self) -> None:
        def shut():
            if self.h5 is not None:
                self.h5.close()
        self._on_rank0(str(self.path.with_suffix(".h5")), shut)
