r"""`fem convergence SCENE --out DIR`: error against run time (work precision).

For a scene with an exact or reference solution (saturated exchange, R(x, 0) = 0),
each scheme runs a ladder of meshes.  Every run is measured the same way, for the
finite elements and for the baselines alike:

* the **error** is that of the *cell averages* of R (and h̃) against the exact cell
  averages, computed by Gauss quadrature split at the kinks of the exact solution:

      rel_l1_R = Σᵢ |R̄ᵢ − R̄ᵢ^exact| Δxᵢ / Σᵢ |R̄ᵢ^exact| Δxᵢ     at t₁ (the crest, seed Eq. t1),

  with ``linf_R`` = maxᵢ |R̄ᵢ − R̄ᵢ^exact| (in units of d) and ``R_max_err`` the relative
  error of the largest value of the discrete R at t₁ (FE nodal values, FV cell values)
  against R_max.  The ``*_full`` columns are the largest errors over the scene's
  output times up to t_end (the whole avalanche);
* the **wall time** ``wall_s`` is the solve time from t = 0 to t₁: for the finite
  elements ``TS.solve`` with a warm JIT cache (each scheme is compiled, or loaded from the
  FFCx cache, first: ``jit_cold_s``), for the baselines their time-stepping loop.
  ``jit_s`` is the row's own JIT time (FE: cache loads) or set-up time (baselines: for
  PyClaw the solver, state and Fortran module).  A solve to t₁ shorter than 1 s is timed
  again, to t₁ only, up to ``repeat`` times in all, and the fastest is kept.
* all methods run on uniform meshes of the scene's cell (the scene's grading and mesh file
  are not used), except the ``-amr`` ones: they adapt (`fem.open_cell.refine`) over a uniform base mesh,
  ``cells`` is its size, ``dofs`` the mean over the steps, and their wall time includes the
  regrids; the report runs on one process.

Baselines (``fem.baselines``, not used by a run): ``numpy-godunov``, ``numpy-muscl``
and ``pyclaw-mc`` (optional, needs clawpack).  Outputs: ``work_precision.csv`` (a row per
run), ``orders.csv`` (fitted slopes), ``ratios.csv`` (wall times at equal error,
interpolated log-log) and ``work_precision.png``, ``work_precision.json``.

**On a 2-D scene** (``run_table_report``, the second half of this module): Two tables have one (fem.table.exact, docs/2d.md):

* **the strip**: a rectangle with walls on its sides and at the top, open at the bottom, at any
  angle, h₀ = θ_max δ: the paper's open cell along it (fem.core.analytic, exact);
* **the cone**: an open disc with h₀ = θ_max (L − r): the radial reduction (fem.table.radial, 2000
  annuli, converged to < 10⁻³).

Both with the saturated exchange, R₀ = 0 and no source.  A ladder's ``cells`` is the number of
cells along the table's length L (the strip's length, the disc's radius): the finite elements
mesh it with triangles of size L/cells, the Cartesian baseline (``fem/baselines/table_fv.py``:
MUSCL-minmod, Godunov-ENO2 Hamiltonian, SSP-RK3, open edges and walls immersed by mirrored ghost
cells) uses square cells of side L/cells over the table's bounding box.

Every run is measured the same way:

* the **error** is the relative L1 error of R at t₁, Σ w_K |R_K − R(x_K)| / Σ w_K |R(x_K)| over
  the cells K (the triangles' means at their centroids, weights their areas; the squares' values
  at their centres), and the largest over the scene's output times (``rel_l1_R_full``); h likewise
  (the FE vertices with their lumped masses);
* the **wall time** is the time loop from t = 0 to t₁ (``wall_s``) and to the last output time
  (``wall_full_s``): for the finite elements fem.table.run's stepper after its forms are compiled (or
  loaded from the cache) and the table meshed; for the baseline its stepping loop after its grid is
  built and compiled.  A solve to t₁ shorter than 1 s is repeated, up to ``repeat`` runs in all, and
  the fastest is kept.

Outputs as in 1-D: ``work_precision.csv/.json/.png``, ``orders.csv``, ``ratios.csv`` (the wall
time of the fastest FE scheme over the baseline's at rel. L1 of R = 1e-2 and 3e-3).
"""
from __future__ import annotations

import dataclasses
import logging
import platform
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem.core import analytic, output as io
from fem.open_cell import diagnostics
from fem.core.errors import SceneError
from fem.reports.methods import Method
from fem.open_cell.scene import Scene, validate
from fem import model as M
from fem.core import scene_file
from fem.table import radial
from fem.table.scene import TableScene, field_function

log = logging.getLogger(__name__)

LEVELS = (1e-3, 1e-4, 1e-5)
COLUMNS = ("scheme", "kind", "cells", "dofs", "steps", "wall_s", "jit_s", "jit_cold_s", "rel_l1_R", "linf_R",
           "rel_l1_h_tilde", "R_max_err", "rel_l1_R_full", "rel_l1_h_tilde_full", "linf_R_full", "steps_full",
           "wall_full_s", "mass_balance")


# -- the common error measure -------------------------------------------------------------
class Measure:
    """Exact cell averages of the scene's reference solution, and the errors of a run's."""

    def __init__(self, scene: Scene):
        self.cell = scene.open_cell()
        if not scene.cell.uniform_zero_seed or not self.cell.model.saturated:
            raise SceneError(f"scene {scene.name!r} has no exact or reference solution (the interpolated "
                             "exchange, a seed layer R0 or an inflow R_in have none); fem convergence needs one")
        self.events = analytic.events(self.cell)
        self.reference = analytic.reference(self.cell)

    def errors(self, edges: np.ndarray, t: float, R: np.ndarray, h: np.ndarray) -> dict:
        """Absolute L1 errors and norms, and the L∞ error of R, of one frame's cell averages."""
        breaks = analytic.kinks(self.cell, t)
        ex_R = diagnostics.exact_cell_averages(edges, lambda x: self.reference[0](x, t), breaks)
        ex_h = diagnostics.exact_cell_averages(edges, lambda x: self.reference[1](x, t), breaks)
        e_R, n_R, linf_R = diagnostics.average_errors(edges, R, ex_R)
        e_h, n_h, _ = diagnostics.average_errors(edges, h, ex_h)
        return {"R": (e_R, n_R), "h_tilde": (e_h, n_h), "linf_R": linf_R}


def relative_errors(frames: list[dict], i1: int) -> dict:
    """rel. L1 at t₁ (against its own norm) and over all frames, each frame against
    max(its norm, 5% of the largest norm): R → 0 at t_end, where a plain ratio means nothing."""
    out = {}
    for name in ("R", "h_tilde"):
        errs, norms = [f[name][0] for f in frames], [f[name][1] for f in frames]
        out[f"rel_l1_{name}"] = errs[i1] / norms[i1]
        out[f"rel_l1_{name}_full"] = max(diagnostics.floored_relative(errs, norms))
    return out


# -- finite elements --------------------------------------------------------------------
def _fe_scene(scene: Scene, m: Method, cells: int, times: list[float]) -> Scene:
    new = dataclasses.replace(
        scene, name=f"{scene.name}-{m.name}-{cells}",
        mesh=dataclasses.replace(scene.mesh, cells=cells, file=None, grading=1.0),   # uniform, as the baselines
        scheme=dataclasses.replace(scene.scheme, family=m.family, degree=m.degree, ts=m.ts, cfl=m.cfl),
        output=dataclasses.replace(scene.output, times=tuple(repr(float(t)) for t in times), fields=False))
    validate(new)
    return new


def _fe_run(scene: Scene, m: Method, cells: int, times: list[float], comm):
    if m.adapt_level is not None:
        return _adaptive_run(scene, m, cells, times)
    from fem import run

    r = run(_fe_scene(scene, m, cells, times), out=None, progress=False, comm=comm)
    s, c = r.summary, r.summary["open_cell"]
    frames = []
    if comm.rank == 0:
        edges = np.concatenate([r.vertex_x[:, 0], r.vertex_x[-1:, 1]])
        for k in range(len(r.times)):
            frames.append((diagnostics.fe_cell_averages(r.vertex_x, r.node_x, r.frames["R"][k]),
                           diagnostics.fe_cell_averages(r.vertex_x, r.node_x, r.frames["h_tilde"][k]),
                           float(r.frames["R"][k].max())))
        return dict(edges=edges, frames=frames, wall_at=c["solve_at"], steps_at=c["steps_at"],
                    jit=c["jit_s"], dofs=c["dofs"], mass=s["mass_balance"])
    return None


def _adaptive_run(scene: Scene, m: Method, cells: int, times: list[float]):
    """An adaptive run (fem.open_cell.adaptive_run) on `cells` base cells: each frame on its own mesh."""
    from fem.open_cell.refine import AdaptSpec
    from fem.open_cell.adaptive_run import AdaptiveRun

    r = AdaptiveRun(_fe_scene(scene, m, cells, times), AdaptSpec(cells, max_level=m.adapt_level)).run(times)
    edges = [f.edges for f in r.frames]
    frames = []
    for f in r.frames:
        vx = np.stack([f.edges[:-1], f.edges[1:]], axis=1)
        frames.append((diagnostics.fe_cell_averages(vx, f.node_x, f.R), diagnostics.fe_cell_averages(vx, f.node_x, f.h_tilde),
                       float(f.R.max())))
    return dict(edges=edges, frames=frames, wall_at=r.solve_at, steps_at=r.steps_at, jit=r.setup_s,
                dofs=int(round(r.dofs_mean)), mass=r.mass_balance)


# -- baselines --------------------------------------------------------------------------
def baseline_module(name: str):
    """The module of a baseline (fem.baselines) by its method name, or "table_fv" for the table's."""
    if name == "pyclaw-mc":
        from fem.baselines import pyclaw_mc

        if not pyclaw_mc.available():
            raise SceneError("the pyclaw-mc baseline needs clawpack: run `./dev install-pyclaw` (or "
                             "`.venv/bin/pip install clawpack`), or leave it out with --schemes")
        return pyclaw_mc
    if name == "table_fv":
        from fem.baselines import table_fv

        return table_fv
    from fem.baselines import numpy_fv

    return numpy_fv


def _baseline_run(measure: Measure, m: Method, cells: int, times: list[float]):
    mod = baseline_module(m.name)
    try:
        r = mod.solve(measure.cell, cells, times, m.name)
    except (ValueError, FloatingPointError, RuntimeError) as exc:
        raise SceneError(f"{m.name} with {cells} cells: {exc}") from None
    frames = [(R, h, float(R.max())) for R, h in zip(r.R, r.h_tilde)]
    return dict(edges=r.edges, frames=frames, wall_at=r.wall_at, steps_at=r.steps_at, jit=r.setup_s,
                dofs=2 * cells, mass=None)


# -- the ladder -------------------------------------------------------------------------
def _row(measure: Measure, m: Method, cells: int, times: list[float], i1: int, res: dict) -> dict:
    edges = res["edges"] if isinstance(res["edges"], list) else [res["edges"]] * len(times)   # adaptive: per frame
    errs = [measure.errors(e, t, R, h) for e, t, (R, h, _) in zip(edges, times, res["frames"])]
    rel = relative_errors(errs, i1)
    R_max = measure.events["R_max"]
    row = {"scheme": m.name, "kind": "baseline" if m.baseline else "fe", "cells": cells, "dofs": res["dofs"],
           "steps": res["steps_at"][i1], "wall_s": res["wall_at"][i1], "jit_s": res["jit"], "jit_cold_s": None,
           "rel_l1_R": rel["rel_l1_R"], "linf_R": errs[i1]["linf_R"], "rel_l1_h_tilde": rel["rel_l1_h_tilde"],
           "R_max_err": (res["frames"][i1][2] - R_max) / R_max,
           "rel_l1_R_full": rel["rel_l1_R_full"], "rel_l1_h_tilde_full": rel["rel_l1_h_tilde_full"],
           "linf_R_full": max(e["linf_R"] for e in errs),
           "steps_full": res["steps_at"][-1], "wall_full_s": res["wall_at"][-1], "mass_balance": res["mass"]}
    return row


def run_ladders(scene: Scene, chosen: list[Method], until: str = "t_end", repeat: int = 5,
                comm=MPI.COMM_WORLD) -> list[dict]:
    """Every run of every method; rows on rank 0 (finite elements run on `comm`)."""
    measure = Measure(scene)
    t1 = measure.events["t1"]
    times = [t for t in sorted(set([t1] + scene.output_times())) if t > 0 and (until != "t1" or t <= t1)]
    i1 = times.index(t1)
    rows: list[dict] = []
    total = sum(len(m.cells) for m in chosen)
    run_log = logging.getLogger("fem.open_cell.cell_run")
    level = run_log.level
    run_log.setLevel(max(level, logging.WARNING))
    try:
        _ladders(scene, chosen, repeat, comm, measure, times, i1, rows, total)
    finally:
        run_log.setLevel(level)
    return rows


def _ladders(scene, chosen, repeat, comm, measure, times, i1, rows, total) -> None:
    t1 = times[i1]
    done = 0
    for m in chosen:
        jit_cold = None
        if not m.baseline:                      # compile (or load) this scheme's forms first
            t0 = time.perf_counter()
            warm = _fe_run(scene, m, m.cells[0], [0.01 * t1], comm)
            jit_cold = warm["jit"] if warm else None
            log.debug("%s: warm-up in %.2f s", m.name, time.perf_counter() - t0)
        for cells in m.cells:
            def once(ts):
                return (_baseline_run(measure, m, cells, ts) if m.baseline
                        else _fe_run(scene, m, cells, ts, comm))
            best = once(times)
            # a short solve to t1 is timed again (to t1 only) and the fastest is kept
            for _ in range(repeat - 1):
                if best["wall_at"][i1] >= 1.0:
                    break
                best["wall_at"][i1] = min(best["wall_at"][i1], once(times[:i1 + 1])["wall_at"][i1])
            done += 1
            if comm.rank == 0:
                row = _row(measure, m, cells, times, i1, best)
                row["jit_cold_s"] = jit_cold
                rows.append(row)
                log.info("[%d/%d] %-13s %6d cells: rel L1 R(t1) %.3e, full %.3e, %.4f s to t1 (%d steps)",
                         done, total, m.name, cells, row["rel_l1_R"], row["rel_l1_R_full"], row["wall_s"],
                         row["steps"])


# -- fits and ratios ----------------------------------------------------------------------
def fit_slope(x, y) -> float:
    """Least-squares slope of log y against log x."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = (x > 0) & (y > 0) & np.isfinite(y)
    if keep.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[keep]), np.log(y[keep]), 1)[0])


ORDER_FITS = {"order_R": "rel_l1_R", "order_h_tilde": "rel_l1_h_tilde", "order_R_full": "rel_l1_R_full",
              "order_linf_R": "linf_R"}


def orders(rows: list[dict], fits: dict = ORDER_FITS) -> list[dict]:
    """Observed orders (error ∝ cells^-p) of each error named in `fits` (order key → row key), and
    how the wall time grows with the cells and the error falls with it, per method."""
    out = []
    for name in dict.fromkeys(r["scheme"] for r in rows):
        rs = sorted((r for r in rows if r["scheme"] == name), key=lambda r: r["cells"])
        cells = [r["cells"] for r in rs]
        row = {"scheme": name, "points": len(rs), "cells_min": cells[0], "cells_max": cells[-1]}
        row.update({k: -fit_slope(cells, [r[e] for r in rs]) for k, e in fits.items()})
        row["wall_exponent"] = fit_slope(cells, [r["wall_s"] for r in rs])
        row["error_wall_slope"] = fit_slope([r["wall_s"] for r in rs], [r["rel_l1_R"] for r in rs])
        out.append(row)
    return out


MEASURES = {"t1": ("rel_l1_R", "wall_s"), "full": ("rel_l1_R_full", "wall_full_s")}


def wall_at_error(rs: list[dict], level: float, measure: str = "t1") -> float:
    """Wall time at which a method reaches an error level (measure "t1": rel_l1_R against
    wall_s; "full": the largest error to t_end against the time to t_end): along its ladder
    (by cells), the first pair of neighbouring runs whose errors bracket the level,
    interpolated log-log; NaN if the ladder does not reach it (no extrapolation)."""
    error, wall = MEASURES[measure]
    pts = [(r[error], r[wall]) for r in sorted(rs, key=lambda r: r["cells"])
           if r[error] > 0 and r[wall] > 0]
    for (e0, w0), (e1, w1) in zip(pts, pts[1:]):
        if e0 == level:
            return float(w0)
        if e1 <= level < e0:
            f = (np.log(level) - np.log(e0)) / (np.log(e1) - np.log(e0))
            return float(np.exp(np.log(w0) + f * (np.log(w1) - np.log(w0))))
    if pts and pts[-1][0] == level:
        return float(pts[-1][1])
    return float("nan")


def ratios(rows: list[dict], levels=LEVELS, measure: str = "t1") -> list[dict]:
    """At each error level: the fastest FE scheme, its wall time and the baselines'."""
    names = list(dict.fromkeys(r["scheme"] for r in rows))
    walls = {n: [wall_at_error([r for r in rows if r["scheme"] == n], lv, measure) for lv in levels] for n in names}
    fe = [n for n in names if any(r["kind"] == "fe" for r in rows if r["scheme"] == n)]
    out = []
    for k, lv in enumerate(levels):
        reached = [(walls[n][k], n) for n in fe if np.isfinite(walls[n][k])]
        best_w, best = min(reached) if reached else (float("nan"), None)
        row = {"measure": measure, "level": lv, "best_fe": best, "best_fe_wall_s": best_w}
        for b in ("numpy-godunov", "numpy-muscl", "pyclaw-mc"):
            if b in walls:
                row[f"{b}_wall_s"] = walls[b][k]
                row[f"{b}_over_fe"] = walls[b][k] / best_w if best else float("nan")
        out.append(row)
    return out


# -- outputs ------------------------------------------------------------------------------
def plot(rows: list[dict], path: Path, title: str, levels=LEVELS, size_key: str = "cells",
         size_label: str = "cells", error_label: str = "relative L1 error of the cell averages of R at t₁",
         wall_label: str = "wall time to t₁ [s] (solve, warm JIT)") -> None:
    """Error against wall time (left) and against mesh size (right), a curve per method (dashed:
    the baselines); also the 2-D report's (run_table_report: against the cell size, finer right)."""
    plt = io.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    names = list(dict.fromkeys(r["scheme"] for r in rows))
    for n in names:
        rs = sorted((r for r in rows if r["scheme"] == n), key=lambda r: r["cells"])
        base = rs[0]["kind"] == "baseline"
        style = dict(ls="--" if base else "-", marker="s" if base else "o", ms=4, label=n)
        axes[0].loglog([r["wall_s"] for r in rs], [r["rel_l1_R"] for r in rs], **style)
        axes[1].loglog([r[size_key] for r in rs], [r["rel_l1_R"] for r in rs], **style)
    for ax in axes:
        for lv in levels:
            ax.axhline(lv, color="0.8", lw=0.8, zorder=0)
        ax.grid(True, which="major", alpha=0.3)
        ax.set_ylabel(error_label)
    axes[0].set_xlabel(wall_label)
    axes[1].set_xlabel(size_label)
    if size_key != "cells":                       # a cell size: finer to the right
        axes[1].invert_xaxis()
    axes[0].legend(fontsize=8)
    axes[0].set_title(title, fontsize=9)
    axes[1].set_title("the same runs against mesh size", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(out: Path, scene: Scene, rows: list[dict], command: str) -> dict:
    orders_rows, ratio_rows = orders(rows), ratios(rows)
    if any(r["steps_full"] > r["steps"] for r in rows):          # the runs went on to t_end
        ratio_rows += ratios(rows, measure="full")
    info = {"scene": scene.name, "command": command, "python": platform.python_version(),
            "machine": platform.machine(), "levels": list(LEVELS),
            "orders": orders_rows, "ratios": ratio_rows, "rows": rows}
    io.write_table(out, "work_precision", [{k: r[k] for k in COLUMNS} for r in rows], info)
    io.write_table(out, "orders", orders_rows)
    io.write_table(out, "ratios", ratio_rows)
    plot(rows, out / "work_precision.png", f"{scene.name}: error at t₁ against wall time, same machine and measure")
    return info


def markdown_ratios(ratio_rows: list[dict]) -> str:
    def f(v, spec=".3g"):
        return "–" if v is None or not np.isfinite(v) else format(v, spec)
    lines = ["| error | rel. L1 of R | fastest FE scheme | its wall time [s] | numpy MUSCL [s] | MUSCL / FE | "
             "PyClaw MC [s] | FE / PyClaw |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    where = {"t1": "at t₁", "full": "to t_end"}
    for r in ratio_rows:
        py = r.get("pyclaw-mc_wall_s", float("nan"))
        fe_over_py = r["best_fe_wall_s"] / py if np.isfinite(py) and r["best_fe"] else float("nan")
        lines.append(f"| {where[r.get('measure', 't1')]} | {r['level']:.0e} | {r['best_fe'] or '–'} | {f(r['best_fe_wall_s'])} | "
                     f"{f(r.get('numpy-muscl_wall_s', float('nan')))} | {f(r.get('numpy-muscl_over_fe', float('nan')), '.2f')} | "
                     f"{f(py)} | {f(fe_over_py, '.2f')} |")
    return "\n".join(lines)


def run_report(scene: Scene, out: Path, chosen: list[Method], until: str, repeat: int, overwrite: bool,
               command: str, comm=MPI.COMM_WORLD) -> dict | None:
    """The whole command: ladders, then the outputs written through a temporary folder."""
    if comm.size > 1:
        raise SceneError("fem convergence times every method on one process; run it without mpirun "
                         "(fem sweep and benchmarks/strong_scaling.py are the parallel commands)")
    Measure(scene)                                   # refuse a scene without a reference before any work
    for m in chosen:
        if m.baseline:
            baseline_module(m.name)                  # and a baseline that is not installed
    folder = io.OutputFolder(out, comm, overwrite)
    try:
        rows = run_ladders(scene, chosen, until, repeat, comm)
        info: dict = {}
        io.on_rank0(comm, f"the report in {folder.path}",
                    lambda: info.update(write_report(folder.path, scene, rows, command)))
        folder.commit(folder.target)
        return info if comm.rank == 0 else None
    except BaseException:
        if not folder.committed:
            folder.discard()
        raise


# -- 2-D scenes: the tables with an exact solution -----------------------------------------
TABLE_LEVELS = (1e-2, 3e-3)
TABLE_FE_METHODS = (Method("fv-muscl", (), "fv", 0, "ssp"), Method("fv-fitted", (), "fv", 0, "ssp", hamiltonian="fitted"),
                    Method("dg-p0-ssp", (), "dg", 0, "ssp"),
                    Method("dg-p1-ssp", (), "dg", 1, "ssp"))
TABLE_BASELINE = Method("cartesian-muscl", ())
TABLE_METHODS = {m.name: m for m in TABLE_FE_METHODS + (TABLE_BASELINE,)}
# the default ladders (cells along L): the strip's L = 100 d, the cone's radius 40 d
TABLE_LADDERS = {"strip": {"dg-p0-ssp": (40, 57, 80, 113), "dg-p1-ssp": (40, 57, 80, 113),
                     "fv-muscl": (21, 28, 40, 57, 80), "fv-fitted": (21, 28, 40, 57, 80),
                     "cartesian-muscl": (40, 57, 80, 113, 160, 226, 320)},
           "cone": {"fv-muscl": (13, 19, 27, 38, 54, 76, 108), "fv-fitted": (13, 19, 27, 38, 54, 76),
                    "dg-p0-ssp": (13, 19, 27, 38),
                    "dg-p1-ssp": (13, 19, 27, 38, 54),
                    "cartesian-muscl": (20, 40, 80, 160)}}
TABLE_COLUMNS = ("scheme", "kind", "cells", "cell_size", "dofs", "steps", "wall_s", "setup_s", "rel_l1_R", "rel_l1_h",
                 "rel_l1_R_full", "imprint_median", "imprint_worst", "steps_full", "wall_full_s", "mass_balance")


# -- the exact cases ----------------------------------------------------------------------------
class TableReference:
    """The exact R and h of a strip or cone scene at its output times, at any points."""

    def __init__(self, sc: TableScene):
        t = sc.table
        why = None
        if not sc.table_model().model.saturated:
            why = "its exchange is not the saturated one"
        elif not (isinstance(sc.heap.source, (int, float)) and sc.heap.source == 0):
            why = "it has a source"
        elif t.file is not None:
            why = "its table is a mesh file"
        elif t.shape == "rectangle" and set(t.walls) == {"left", "right", "top"}:
            self.kind, self.L = "strip", float(t.size[1])
        elif t.shape == "disc" and not t.walls:
            self.kind, self.L = "cone", float(t.size[0])
        else:
            why = "its table is neither the strip (a rectangle with walls left, right and top) nor an open disc"
        if why is None:
            why = self._check_initial_state(sc)
        if why:
            raise SceneError(f"scene {sc.name!r} has no exact 2-D solution ({why}); fem convergence on a table "
                             "needs the strip or the cone of docs/2d.md, e.g. runs/strip30.toml, runs/cone40.toml")
        self.scene = sc
        self.cell = M.OpenCell(M.build_model(sc.model), self.L)
        self.events = analytic.events(self.cell)
        times = [scene_file.evaluate_time(x, self.events) for x in sc.output.times]
        self.times = sorted(set([self.events["t1"]] + [x for x in times if x > 0]))
        self.i1 = self.times.index(self.events["t1"])
        a = np.radians(t.angle)
        self.back = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
        self.radial = radial.cone(sc.table_model(), self.L, self.times, cells=2000) if self.kind == "cone" else None

    def _check_initial_state(self, sc) -> str | None:
        rng = np.random.default_rng(1)
        p = rng.uniform(-1, 1, (64, 2)) * 0.3 * min(sc.table.size)
        delta = rng.uniform(0, 0.5 * min(sc.table.size), 64)
        pts = {"x": p[:, 0], "y": p[:, 1], "r": np.hypot(p[:, 0], p[:, 1]), "delta": delta}
        names = sc.names()
        h0 = field_function(sc.heap.h0, "heap.h0", names)(pts)
        R0 = field_function(sc.heap.R0, "heap.R0", names)(pts)
        if not np.allclose(h0, names["theta_max"] * delta, rtol=1e-12, atol=0.0):
            return "its h0 is not theta_max * delta"
        if np.any(np.asarray(R0) != 0):
            return "its R0 is not 0"
        return None

    def distance(self, P: np.ndarray) -> np.ndarray:
        """x of the open cell: the distance to the open edge along the strip, L − r on the disc."""
        if self.kind == "strip":
            return np.clip((P @ self.back.T)[:, 1] + 0.5 * self.L, 0.0, self.L)
        return np.clip(self.L - np.hypot(P[:, 0], P[:, 1]), 0.0, self.L)

    def R(self, P: np.ndarray, k: int) -> np.ndarray:
        if self.kind == "strip":
            return analytic.R_closed(self.cell, self.distance(P), self.times[k])
        return self.radial.at(k, np.hypot(P[:, 0], P[:, 1]))

    def h(self, P: np.ndarray, k: int) -> np.ndarray:
        x = self.distance(P)
        return self.scene.theta_n * x + analytic.h_tilde(self.cell, x, self.times[k])


def rel_l1(w, value, exact) -> float:
    return float(np.sum(w * np.abs(value - exact)) / np.sum(w * np.abs(exact)))


def _table_errors(ref: TableReference, P_R, w_R, R_frames, P_h, w_h, h_frames) -> dict:
    """The errors at t₁ and over the output times; on the cone, the mesh's imprint (fem.table.imprint):
    the largest median and the largest worst ring over the output times."""
    eR = [rel_l1(w_R, R, ref.R(P_R, k)) for k, R in enumerate(R_frames)]
    eh = rel_l1(w_h, h_frames[ref.i1], ref.h(P_h, ref.i1))
    out = {"rel_l1_R": eR[ref.i1], "rel_l1_R_full": max(eR), "rel_l1_h": eh,
           "imprint_median": float("nan"), "imprint_worst": float("nan")}
    if ref.kind == "cone":
        from fem.table.imprint import imprint

        found = [imprint(P_R, w_R, R, ref.R(P_R, k), ref.L) for k, R in enumerate(R_frames)]
        out["imprint_median"] = max(f.median for f in found)
        out["imprint_worst"] = max(f.worst for f in found)
    return out


# -- the runs -----------------------------------------------------------------------------------
def _table_fe_run(ref: TableReference, m: Method, cells: int, times, comm) -> dict:
    from fem.table import run as table_run

    sc = ref.scene
    cell = ref.L / cells
    sc = dataclasses.replace(
        sc, name=f"{sc.name}-{m.name}-{cells}", table=dataclasses.replace(sc.table, cell_size=cell),
        scheme=dataclasses.replace(sc.scheme, degree=m.degree, layer=m.family,
                                   hamiltonian=m.hamiltonian or sc.scheme.hamiltonian),
        output=dataclasses.replace(sc.output, times=tuple(repr(float(t)) for t in times), fields=False))
    t0 = time.perf_counter()
    r = table_run.run(sc, comm=comm)
    surf = r.surface
    s, t = r.summary, r.summary["table"]
    P = surf.X[surf.cells_h].mean(axis=1)
    out = {"cell_size": cell, "dofs": t["dofs_R"] + t["vertices"], "wall_at": list(r.solve_at),
           "steps_at": list(r.steps_at), "setup_s": time.perf_counter() - t0 - s["wall_s"]["solve"],
           "mass_balance": s["mass_balance"]}
    if len(times) == len(ref.times):
        out.update(_table_errors(ref, P, surf.areas_cell, [surf.cell_means(R) for R in r.frames["R"]],
                           surf.X, surf.lumped, r.frames["h"]))
    return out


def _table_fv_run(ref: TableReference, cells: int, times) -> dict:
    mod = baseline_module("table_fv")
    dx = ref.L / cells
    try:
        r = mod.solve(ref.scene, dx, list(times))
    except (ValueError, FloatingPointError) as exc:
        raise SceneError(f"cartesian-muscl with {cells} cells: {exc}") from None
    P = np.stack([r.x, r.y], axis=1)
    w = np.full(len(P), r.area)
    out = {"cell_size": dx, "dofs": 2 * len(P), "wall_at": r.wall_at, "steps_at": r.steps_at, "setup_s": r.setup_s,
           "mass_balance": (r.mass + r.outflow - r.mass0) / r.mass0}
    if len(times) == len(ref.times):
        out.update(_table_errors(ref, P, w, r.R, P, w, r.h))
    return out


def run_table_ladders(ref: TableReference, names: list[str], ladders: dict, repeat: int, comm) -> list[dict]:
    """Every run of every method, in turn (one process)."""
    rows = []
    total = sum(len(ladders[n]) for n in names)
    done = 0
    quiet = [logging.getLogger(n) for n in ("fem.table.run", "fem.run", "fem.table")]
    levels = [q.level for q in quiet]
    for q in quiet:
        q.setLevel(max(q.level, logging.WARNING))
    try:
        for name in names:
            m = TABLE_METHODS[name]

            def once(cells, times, m=m):
                return _table_fv_run(ref, cells, times) if m.baseline else _table_fe_run(ref, m, cells, times, comm)
            once(ladders[name][0], [0.01 * ref.times[0]])               # compile (or load) first
            for cells in ladders[name]:
                best = once(cells, ref.times)
                for _ in range(repeat - 1):
                    if best["wall_at"][ref.i1] >= 1.0:
                        break
                    best["wall_at"][ref.i1] = min(best["wall_at"][ref.i1],
                                                  once(cells, ref.times[:ref.i1 + 1])["wall_at"][ref.i1])
                done += 1
                row = {"scheme": name, "kind": "baseline" if m.baseline else "fe", "cells": cells,
                       "cell_size": best["cell_size"], "dofs": best["dofs"], "steps": best["steps_at"][ref.i1],
                       "wall_s": best["wall_at"][ref.i1], "setup_s": best["setup_s"],
                       "rel_l1_R": best["rel_l1_R"], "rel_l1_h": best["rel_l1_h"],
                       "rel_l1_R_full": best["rel_l1_R_full"], "imprint_median": best["imprint_median"],
                       "imprint_worst": best["imprint_worst"], "steps_full": best["steps_at"][-1],
                       "wall_full_s": best["wall_at"][-1], "mass_balance": best["mass_balance"]}
                rows.append(row)
                log.info("[%d/%d] %-15s %4d cells (%.3g d): rel L1 R(t1) %.3e, full %.3e, %.3f s to t1 (%d steps)",
                         done, total, name, cells, row["cell_size"], row["rel_l1_R"], row["rel_l1_R_full"],
                         row["wall_s"], row["steps"])
    finally:
        for q, lv in zip(quiet, levels):
            q.setLevel(lv)
    return rows


# -- fits, table_ratios, outputs -----------------------------------------------------------------------
def table_orders(rows: list[dict]) -> list[dict]:
    return orders(rows, {"order_R": "rel_l1_R", "order_R_full": "rel_l1_R_full", "order_h": "rel_l1_h"})


def table_ratios(rows: list[dict], levels=TABLE_LEVELS) -> list[dict]:
    """At each level: every method's wall time to t₁ (NaN where its ladder does not reach it), the
    fastest FE scheme and FE / baseline."""
    names = list(dict.fromkeys(r["scheme"] for r in rows))
    out = []
    for lv in levels:
        walls = {n: wall_at_error([r for r in rows if r["scheme"] == n], lv) for n in names}
        fe = [(w, n) for n, w in walls.items() if TABLE_METHODS[n].family and np.isfinite(w)]
        best_w, best = min(fe) if fe else (float("nan"), None)
        fv = walls.get(TABLE_BASELINE.name, float("nan"))
        row = {"level": lv, "best_fe": best, "best_fe_wall_s": best_w, "cartesian_muscl_wall_s": fv,
               "fe_over_fv": best_w / fv if best and np.isfinite(fv) else float("nan")}
        row.update({f"{n}_wall_s": w for n, w in walls.items()})
        out.append(row)
    return out


def markdown_table_ratios(ratio_rows: list[dict]) -> str:
    def f(v, spec=".3g"):
        return "–" if v is None or not np.isfinite(v) else format(v, spec)
    lines = ["| rel. L1 of R at t₁ | fastest FE scheme | its wall time [s] | Cartesian MUSCL [s] | FE / FV |",
             "| --- | --- | --- | --- | --- |"]
    for r in ratio_rows:
        lines.append(f"| {r['level']:.0e} | {r['best_fe'] or '–'} | {f(r['best_fe_wall_s'])} | "
                     f"{f(r['cartesian_muscl_wall_s'])} | {f(r['fe_over_fv'], '.2f')} |")
    return "\n".join(lines)


def run_table_report(sc: TableScene, out: Path, names: list[str] | None, cells: tuple | None,
               baseline_cells: tuple | None, repeat: int, overwrite: bool, command: str,
               comm=MPI.COMM_WORLD) -> dict | None:
    """The whole command on a 2-D scene: ladders, then the outputs written through a temporary folder."""
    if comm.size > 1:
        raise SceneError("fem convergence times every method on one process; run it without mpirun")
    ref = TableReference(sc)                               # refuse a scene without an exact solution first
    names = names or list(TABLE_METHODS)
    unknown = [n for n in names if n not in TABLE_METHODS]
    if unknown:
        raise SceneError(f"unknown 2-D scheme(s) {', '.join(unknown)}; choose from {', '.join(TABLE_METHODS)}")
    ladders = {}
    for n in names:
        ladder = tuple((baseline_cells if TABLE_METHODS[n].baseline else cells) or TABLE_LADDERS[ref.kind][n])
        if len(ladder) < 2 or any(c < 2 for c in ladder) or list(ladder) != sorted(set(ladder)):
            raise SceneError(f"{n}: a ladder needs at least 2 increasing sizes ≥ 2, got {list(ladder)}")
        ladders[n] = ladder
    if TABLE_BASELINE.name in names:
        baseline_module("table_fv")
    folder = io.OutputFolder(out, comm, overwrite)
    try:
        rows = run_table_ladders(ref, names, ladders, repeat, comm)
        info = {"scene": sc.name, "reference": ref.kind, "length": ref.L, "times": ref.times, "t1": ref.times[ref.i1],
                "command": command, "python": platform.python_version(), "machine": platform.machine(),
                "levels": list(TABLE_LEVELS), "orders": table_orders(rows), "ratios": table_ratios(rows), "rows": rows}
        io.write_table(folder.path, "work_precision", [{k: r[k] for k in TABLE_COLUMNS} for r in rows], info)
        io.write_table(folder.path, "orders", info["orders"])
        io.write_table(folder.path, "ratios", info["ratios"])
        plot(rows, folder.path / "work_precision.png",
             f"{sc.name} ({ref.kind}): error of R at t₁ against wall time, same machine and measure",
             levels=TABLE_LEVELS, size_key="cell_size", size_label="cell size [d]",
             error_label="relative L1 error of R at t₁", wall_label="wall time to t₁ [s] (time loop, compiled)")
        folder.commit(folder.target)
        return info
    except BaseException:
        if not folder.committed:
            folder.discard()
        raise
