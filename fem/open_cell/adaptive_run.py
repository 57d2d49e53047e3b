r"""An explicit DG run on an adaptive mesh (`fem.open_cell.refine`), stepped by PETSc's TS.

The forms are compiled once, on a DOLFINx mesh of the base cells; their FFCx kernels then
run on any mesh of the cell through `fem.open_cell.fused_stage.FusedRHS.on_vertices`.  Between regrids the
run is an ordinary TS solve (SSP Runge–Kutta, the compiled stage as TS's C right-hand side,
`fem.open_cell.native_rhs`), with the state vector's extra entry ∫Q(R(0,t))dt integrated by the same
stages.  Every `every` steps the criterion picks the next mesh; if it differs, the state
is projected onto it (`adapt.transfer`, conservative) and a new TS continues from the same
time and step number.

The post-step control is that of `fem.open_cell.cell_stepper` on the canonical arrays: subnormals set to
0, the Zhang–Shu positivity limiter on R (cell means kept), and

    Δt = CFL · min_K h_K / v_K,   v_K = max(E, v(max R over K and its neighbours + r Δt)),

a cell-wise CFL bound with the same growth predictor r as the uniform runs.

Serial only: a regrid rebuilds the whole mesh on one process.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numba
import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from fem.open_cell import refine as adapt, fused_stage as fused, native_rhs as native
from fem.core import compat, stepping
from fem.open_cell.discretisation import Discretisation
from fem.core.errors import SceneError, SolverError
from fem.open_cell.cell_stepper import SUBNORMAL

log = logging.getLogger(__name__)


@dataclass
class Frame:
    """The state at one output time, each field as sorted (cells, k) nodal values."""

    t: float
    edges: np.ndarray
    node_x: np.ndarray
    R: np.ndarray
    h_tilde: np.ndarray


@dataclass
class AdaptiveResult:
    frames: list[Frame] = field(default_factory=list)
    solve_at: list[float] = field(default_factory=list)     # solve time (regrids included) at each frame
    steps_at: list[int] = field(default_factory=list)
    cells_at: list[int] = field(default_factory=list)
    regrids: int = 0                                         # meshes built after the first
    mass_balance: float = float("nan")
    limited_cells: int = 0
    setup_s: float = 0.0
    dofs_mean: float = 0.0                                   # dofs averaged over the steps
    dof_steps: int = 0
    meshes: list = field(default_factory=list)              # (t, levels of the base cells) from each regrid on


@numba.njit(cache=True)
def _scan(a, n, m, R_cols, tiny, near):
    """After a step: a[:n] below `tiny` set to 0; near[K] ← max R over K and its neighbours;
    returns (all of a finite, min R)."""
    finite = True
    for i in range(a.shape[0]):
        if i < n and abs(a[i]) < tiny:
            a[i] = 0.0
        if not np.isfinite(a[i]):
            finite = False
    cells = n // m
    low = np.inf
    for c in range(cells):
        top = -np.inf
        for j in R_cols:
            r = a[c * m + j]
            top = max(top, r)
            low = min(low, r)
        near[c] = top
    previous = -np.inf
    for c in range(cells):
        here = near[c]
        right = near[c + 1] if c + 1 < cells else -np.inf
        near[c] = max(max(here, previous), right)   # previous: cell c − 1's own top
        previous = here
    return finite, low


@numba.njit(cache=True)
def _step_bound(h, near, dR, c, delta, alpha, floor, cfl):
    """CFL · min_K h_K / max(floor, c (max(near_K, 0) + dR + δ)^α)."""
    best = np.inf
    for K in range(h.shape[0]):
        v = max(floor, c * (max(near[K], 0.0) + dR + delta) ** alpha)
        best = min(best, h[K] / v)
    return cfl * best


def positivity(R: np.ndarray, nodes: np.ndarray, weights: np.ndarray, sizes: np.ndarray) -> int:
    """Zhang–Shu scaling R ← R̄ + θ(R − R̄) in each cell whose polynomial dips below 0 (in place,
    cell means kept); a cell whose mean is negative is set to 0 and its mass taken from the
    positive cells in proportion.  Returns the number of cells changed."""
    low = R.min(axis=1)
    if R.shape[1] == 3:                         # the interior extremum of the parabola
        c = np.linalg.solve(np.vander(nodes, 3, increasing=True), R.T).T
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(c[:, 2] > 0, -c[:, 1] / (2 * c[:, 2]), -1.0)
        inside = (s > 0) & (s < 1)
        low = np.where(inside, np.minimum(low, c[:, 0] + c[:, 1] * s + c[:, 2] * s * s), low)
    bad = low < 0.0
    if not bad.any():
        return 0
    mean = R @ weights
    fix = bad & (mean >= 0.0)
    theta = mean[fix] / (mean[fix] - low[fix])
    R[fix] = mean[fix, None] + theta[:, None] * (R[fix] - mean[fix, None])
    negative = mean < 0.0
    if negative.any():
        mass = mean * sizes
        deficit, positive = mass[negative].sum(), mass[~negative].sum()
        R[negative] = 0.0
        if positive > 0.0:
            R[~negative] *= max(positive + deficit, 0.0) / positive
    return int(np.count_nonzero(fix | negative))


class AdaptiveRun:
    """One adaptive run of an explicit DG scheme of `scene` (serial)."""

    def __init__(self, scene, spec: adapt.AdaptSpec, comm=MPI.COMM_WORLD):
        s = scene.scheme
        if comm.size > 1:
            raise SceneError("adaptive meshes run on one process (a regrid rebuilds the mesh there)")
        if not (s.family == "dg" and s.ts == "ssp"):
            raise SceneError(f"adaptive meshes need explicit DG with ts = 'ssp', got {s.family} {s.ts}")
        if not scene.cell.uniform_zero_seed or scene.cell.R_in != 0.0:
            raise SceneError("adaptive meshes start from R(x, 0) = 0 without inflow (cell.R0 = 0, cell.R_in = 0)")
        limit = stepping.ssp_coefficient() / (2 * s.degree + 1)
        if s.cfl > limit:
            raise SceneError(f"scheme.cfl = {s.cfl} exceeds the stability limit {limit:.4g} of the SSP method "
                             f"with DG-P{s.degree}")
        self.scene, self.spec, self.scheme = scene, spec, s
        self.cell = scene.open_cell()
        self.L = self.cell.L
        t0 = time.perf_counter()
        timer: dict = {}
        base = np.linspace(0.0, self.L, spec.base_cells + 1)
        disc = Discretisation(self.cell, compat.interval_mesh(MPI.COMM_SELF, base), s, timer)
        self.template = fused.FusedRHS(disc, disc.n_owned)
        r = self.template.reference_layout(disc)
        is_R = self.template.is_R.astype(bool)
        self.m = len(r)
        self.cols = {"h_tilde": np.flatnonzero(~is_R), "R": np.flatnonzero(is_R)}
        self.nodes = {k: r[c] for k, c in self.cols.items()}
        self.weights = {k: adapt.mean_weights(v) for k, v in self.nodes.items()}
        self.disc = disc                                          # keeps the forms alive
        self.speed_law = tuple(float(v) for v in self.cell.model.velocity.speed_law())
        self.setup_s = time.perf_counter() - t0
        opts = PETSc.Options()              # the SSP method of the uniform runs, or the one the options ask for
        kind = opts.getString("ts_ssp_type", "rks3")
        self.ssp = (kind, opts.getInt("ts_ssp_nstages", 4 if kind == "rks3" else 5))

    # -- the state on a mesh --------------------------------------------------------------
    def _initial(self, x: np.ndarray) -> np.ndarray:
        cells = len(x) - 1
        U = np.zeros(cells * self.m + 1)
        u = U[:-1].reshape(cells, self.m)
        xn = x[:-1, None] + np.diff(x)[:, None] * self.nodes["h_tilde"][None, :]
        u[:, self.cols["h_tilde"]] = self.cell.model.h_tilde_initial(xn)
        return U

    def _field(self, U: np.ndarray, name: str) -> np.ndarray:
        return U[:-1].reshape(-1, self.m)[:, self.cols[name]]

    def _integral(self, U: np.ndarray, x: np.ndarray) -> float:
        h = np.diff(x)
        return float(sum(np.dot(self._field(U, n) @ self.weights[n], h) for n in self.cols))

    def _cell_speed(self, near: np.ndarray, dR: float) -> np.ndarray:
        """v_K = max(E, v(max R over K and its neighbours + dR)), from near = that max R."""
        v = self.cell.model.speed(np.maximum(near, 0.0) + dR)
        return np.maximum(v, self.cell.model.exchange.max_rate())

    def _dt(self, h: np.ndarray, near: np.ndarray, dR: float) -> float:
        return _step_bound(h, near, dR, *self.speed_law, self.cell.model.exchange.max_rate(), self.scheme.cfl)

    def _near(self, U: np.ndarray) -> np.ndarray:
        n = len(U) - 1
        near = np.empty(n // self.m)
        _scan(U.copy(), n, self.m, self.cols["R"], SUBNORMAL, near)
        return near

    def _frame(self, t: float, U: np.ndarray, x: np.ndarray) -> Frame:
        out = {}
        for name in self.cols:
            order = np.argsort(self.nodes[name])
            out[name] = self._field(U, name)[:, order].copy()
            node_x = x[:-1, None] + np.diff(x)[:, None] * self.nodes[name][order][None, :]
        return Frame(t, x.copy(), node_x, out["R"], out["h_tilde"])

    # -- the run ----------------------------------------------------------------------------
    def run(self, times: list[float], progress=None) -> AdaptiveResult:
        """Step to each output time in turn; the frames and the solve times at each (the pilot
        adaptation and every regrid included)."""
        spec = self.spec
        res = AdaptiveResult(setup_s=self.setup_s)
        t_start = time.perf_counter()
        levels = self._pilot(times[0], res)
        x = adapt.vertices(self.L, levels)
        U = self._initial(x)
        mass0 = self._integral(U, x)
        segment = _Segment(self, x, U, 0.0, 0, res)
        res.meshes.append((0.0, levels.copy()))
        remaining = list(times)
        while remaining:
            goal = remaining[0]
            if segment.advance(goal, spec.every):
                res.frames.append(self._frame(goal, segment.U, segment.x))
                res.solve_at.append(time.perf_counter() - t_start)
                res.steps_at.append(segment.steps)
                res.cells_at.append(len(segment.x) - 1)
                remaining.pop(0)
                if progress is not None:
                    progress(goal)
                continue
            new_levels = self._levels(segment.U, segment.x, levels)     # after `every` steps
            if not np.array_equal(new_levels, levels):
                x_new = adapt.vertices(self.L, new_levels)
                U = self._transferred(segment.U, segment.x, x_new)
                t, steps = segment.t, segment.steps
                segment.close()
                segment = _Segment(self, x_new, U, t, steps, res)
                levels = new_levels
                res.regrids += 1
                res.meshes.append((segment.t, levels.copy()))
        steps = segment.steps
        segment.close()
        res.mass_balance = (self._integral(segment.U, segment.x) + segment.U[-1] - mass0) / mass0
        res.dofs_mean = res.dof_steps / max(steps, 1)
        return res

    def _pilot(self, t_first: float, res: AdaptiveResult) -> np.ndarray:
        """The levels to start from.  The initial state is smooth (h̃ = ηx, R = 0), but kinks form
        at once at both ends: step `every` steps from t = 0, flag, and start again on the new mesh
        until the levels stay (at most max_level + 1 rounds); the first mesh then holds them."""
        levels = np.zeros(self.spec.base_cells, dtype=np.int64)
        for _ in range(self.spec.max_level + 1):
            x = adapt.vertices(self.L, levels)
            trial = _Segment(self, x, self._initial(x), 0.0, 0, AdaptiveResult())
            trial.advance(t_first, self.spec.every)
            new = np.maximum(levels, self._levels(trial.U, trial.x, levels))
            trial.close()
            if np.array_equal(new, levels):
                break
            levels = new
        return levels

    def _levels(self, U: np.ndarray, x: np.ndarray, levels: np.ndarray) -> np.ndarray:
        floors = {"h_tilde": self.cell.eta * self.L, "R": self.cell.d}         # the fields' natural scales
        means = [(self._field(U, n) @ self.weights[n], floors[n]) for n in ("h_tilde", "R")]
        speed = self._cell_speed(self._near(U), 0.0)
        return adapt.target_levels(self.spec, x, levels, means, speed, self.scheme.cfl)

    def _transferred(self, U: np.ndarray, x: np.ndarray, x_new: np.ndarray) -> np.ndarray:
        cells = len(x_new) - 1
        out = np.zeros(cells * self.m + 1)
        u = out[:-1].reshape(cells, self.m)
        for name, cols in self.cols.items():
            u[:, cols] = adapt.transfer(x, self._field(U, name), x_new, self.nodes[name])
        out[-1] = U[-1]
        return out


class _Segment(stepping.Stepper):
    """One mesh of an adaptive run: its compiled stage as TS's C right-hand side, on the stepper of
    every fem run (fem.core.stepping), with the post-step control `_MeshControl`."""

    def __init__(self, run: AdaptiveRun, x: np.ndarray, U: np.ndarray, t: float, steps: int, res: AdaptiveResult):
        super().__init__(MPI.COMM_SELF)
        self.run, self.x, self.U, self.res = run, x, U, res
        self.cells = len(x) - 1
        self.n = self.cells * run.m
        self.h = np.diff(x)
        self.near = np.empty(self.cells)
        self.stage = run.template.on_vertices(x)
        self.X = PETSc.Vec().createSeq(self.n + 1, comm=PETSc.COMM_SELF)
        self.X.getArray()[:] = U
        self.F = self.X.duplicate()
        self.ts.setType("ssp")
        native.set_ssp(self.ts, *run.ssp)
        self.rhs = native.NativeRHS(self.stage, self.ts, self.F, self.n + 1)
        self.growth = run.cell.eta * run.cell.model.exchange.max_rate()
        # the SSP method was read from the options once (AdaptiveRun); no TSSetFromOptions per mesh
        self.start(_MeshControl(self), stepping.FiniteGuard(
            {name: (np.arange(self.cells)[:, None] * run.m + cols[None, :]).ravel()
             for name, cols in run.cols.items()}, self.comm), from_options=False)
        _scan(self.X.getArray(), self.n, run.m, run.cols["R"], SUBNORMAL, self.near)
        dt = run._dt(self.h, self.near, 0.0)
        self.resume_at(t, steps, run._dt(self.h, self.near, self.growth * dt))    # the first step on this mesh

    def advance(self, goal: float, max_steps: int) -> bool:
        """Step towards `goal`, at most max_steps steps; True if it was reached."""
        reached = self.advance_to(goal, max_steps)
        self.U = self.X.getArray(readonly=True).copy()
        return reached

    def close(self) -> None:
        self.ts.destroy()
        self.X.destroy()
        self.F.destroy()


class _MeshControl(stepping.StepControl):
    """The adaptive run's post-step objects on one mesh: the subnormal flush and scan, the Zhang–Shu
    limiter (cell means kept) and the cell-wise CFL bound with the growth predictor."""

    def __init__(self, seg: _Segment):
        self.seg = seg
        self.low = 0.0

    def scan(self, step) -> tuple[bool, tuple]:
        seg = self.seg
        finite, self.low = _scan(step.state, seg.n, seg.run.m, seg.run.cols["R"], SUBNORMAL, seg.near)
        return finite, ()

    def after_step(self, step, maxima: tuple) -> float:
        seg = self.seg
        run, n, m = seg.run, seg.n, seg.run.m
        a = step.state
        R_cols = run.cols["R"]
        if run.scheme.limiter and (self.low < 0.0 or m == 6):
            u = a[:n].reshape(seg.cells, m)
            R = u[:, R_cols]
            changed = positivity(R, run.nodes["R"], run.weights["R"], seg.h)
            if changed:
                u[:, R_cols] = R
                seg.res.limited_cells += changed
                _scan(a, n, m, R_cols, SUBNORMAL, seg.near)
        rate = max(seg.growth, seg.rhs.take_rate())
        dt = run._dt(seg.h, seg.near, 0.0)
        seg.res.dof_steps += n
        return run._dt(seg.h, seg.near, rate * dt)
