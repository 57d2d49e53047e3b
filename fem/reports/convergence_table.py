r"""`fem convergence` on a 2-D scene: error against run time on a table with an exact solution.

Two tables have one (fem.table.exact, docs/2d.md):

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
from fem.table import radial
from fem import model as M
from fem.core import scene_file
from fem.reports.convergence import baseline_module, plot, wall_at_error
from fem.reports.convergence import orders as convergence_orders
from fem.core.errors import SceneError
from fem.table.scene import TableScene, field_function
from fem.reports.methods import Method

log = logging.getLogger(__name__)

LEVELS = (1e-2, 3e-3)
FE_METHODS = (Method("dg-p0-ssp", (), "dg", 0, "ssp"), Method("dg-p1-ssp", (), "dg", 1, "ssp"))
BASELINE = Method("cartesian-muscl", ())
METHODS = {m.name: m for m in FE_METHODS + (BASELINE,)}
# the default ladders (cells along L): the strip's L = 100 d, the cone's radius 40 d
LADDERS = {"strip": {"dg-p0-ssp": (40, 57, 80, 113), "dg-p1-ssp": (40, 57, 80, 113),
                     "cartesian-muscl": (40, 57, 80, 113, 160, 226, 320)},
           "cone": {"dg-p0-ssp": (13, 19, 27, 38), "dg-p1-ssp": (13, 19, 27, 38, 54),
                    "cartesian-muscl": (20, 40, 80, 160)}}
COLUMNS = ("scheme", "kind", "cells", "cell_size", "dofs", "steps", "wall_s", "setup_s", "rel_l1_R", "rel_l1_h",
           "rel_l1_R_full", "steps_full", "wall_full_s", "mass_balance")


# -- the exact cases ----------------------------------------------------------------------------
class Reference:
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


def _errors(ref: Reference, P_R, w_R, R_frames, P_h, w_h, h_frames) -> dict:
    eR = [rel_l1(w_R, R, ref.R(P_R, k)) for k, R in enumerate(R_frames)]
    eh = rel_l1(w_h, h_frames[ref.i1], ref.h(P_h, ref.i1))
    return {"rel_l1_R": eR[ref.i1], "rel_l1_R_full": max(eR), "rel_l1_h": eh}


# -- the runs -----------------------------------------------------------------------------------
def _fe_run(ref: Reference, m: Method, cells: int, times, comm) -> dict:
    from fem.table import run as heap

    sc = ref.scene
    cell = ref.L / cells
    sc = dataclasses.replace(
        sc, name=f"{sc.name}-{m.name}-{cells}", table=dataclasses.replace(sc.table, cell_size=cell),
        scheme=dataclasses.replace(sc.scheme, degree=m.degree),
        output=dataclasses.replace(sc.output, times=tuple(repr(float(t)) for t in times), fields=False))
    t0 = time.perf_counter()
    r = heap.run(sc, comm=comm)
    surf = r.surface
    s, t = r.summary, r.summary["table"]
    P = surf.X[surf.cells_h].mean(axis=1)
    out = {"cell_size": cell, "dofs": t["dofs_R"] + t["vertices"], "wall_at": list(r.solve_at),
           "steps_at": list(r.steps_at), "setup_s": time.perf_counter() - t0 - s["wall_s"]["solve"],
           "mass_balance": s["mass_balance"]}
    if len(times) == len(ref.times):
        out.update(_errors(ref, P, surf.areas_cell, [surf.cell_means(R) for R in r.frames["R"]],
                           surf.X, surf.lumped, r.frames["h"]))
    return out


def _fv_run(ref: Reference, cells: int, times) -> dict:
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
        out.update(_errors(ref, P, w, r.R, P, w, r.h))
    return out


def run_ladders(ref: Reference, names: list[str], ladders: dict, repeat: int, comm) -> list[dict]:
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
            m = METHODS[name]

            def once(cells, times, m=m):
                return _fv_run(ref, cells, times) if m.baseline else _fe_run(ref, m, cells, times, comm)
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
                       "rel_l1_R_full": best["rel_l1_R_full"], "steps_full": best["steps_at"][-1],
                       "wall_full_s": best["wall_at"][-1], "mass_balance": best["mass_balance"]}
                rows.append(row)
                log.info("[%d/%d] %-15s %4d cells (%.3g d): rel L1 R(t1) %.3e, full %.3e, %.3f s to t1 (%d steps)",
                         done, total, name, cells, row["cell_size"], row["rel_l1_R"], row["rel_l1_R_full"],
                         row["wall_s"], row["steps"])
    finally:
        for q, lv in zip(quiet, levels):
            q.setLevel(lv)
    return rows


# -- fits, ratios, outputs -----------------------------------------------------------------------
def orders(rows: list[dict]) -> list[dict]:
    return convergence_orders(rows, {"order_R": "rel_l1_R", "order_R_full": "rel_l1_R_full", "order_h": "rel_l1_h"})


def ratios(rows: list[dict], levels=LEVELS) -> list[dict]:
    """At each level: every method's wall time to t₁ (NaN where its ladder does not reach it), the
    fastest FE scheme and FE / baseline."""
    names = list(dict.fromkeys(r["scheme"] for r in rows))
    out = []
    for lv in levels:
        walls = {n: wall_at_error([r for r in rows if r["scheme"] == n], lv) for n in names}
        fe = [(w, n) for n, w in walls.items() if METHODS[n].family and np.isfinite(w)]
        best_w, best = min(fe) if fe else (float("nan"), None)
        fv = walls.get(BASELINE.name, float("nan"))
        row = {"level": lv, "best_fe": best, "best_fe_wall_s": best_w, "cartesian_muscl_wall_s": fv,
               "fe_over_fv": best_w / fv if best and np.isfinite(fv) else float("nan")}
        row.update({f"{n}_wall_s": w for n, w in walls.items()})
        out.append(row)
    return out


def markdown_ratios(ratio_rows: list[dict]) -> str:
    def f(v, spec=".3g"):
        return "–" if v is None or not np.isfinite(v) else format(v, spec)
    lines = ["| rel. L1 of R at t₁ | fastest FE scheme | its wall time [s] | Cartesian MUSCL [s] | FE / FV |",
             "| --- | --- | --- | --- | --- |"]
    for r in ratio_rows:
        lines.append(f"| {r['level']:.0e} | {r['best_fe'] or '–'} | {f(r['best_fe_wall_s'])} | "
                     f"{f(r['cartesian_muscl_wall_s'])} | {f(r['fe_over_fv'], '.2f')} |")
    return "\n".join(lines)


def run_report(sc: TableScene, out: Path, names: list[str] | None, cells: tuple | None,
               baseline_cells: tuple | None, repeat: int, overwrite: bool, command: str,
               comm=MPI.COMM_WORLD) -> dict | None:
    """The whole command on a 2-D scene: ladders, then the outputs written through a temporary folder."""
    if comm.size > 1:
        raise SceneError("fem convergence times every method on one process; run it without mpirun")
    ref = Reference(sc)                               # refuse a scene without an exact solution first
    names = names or list(METHODS)
    unknown = [n for n in names if n not in METHODS]
    if unknown:
        raise SceneError(f"unknown 2-D scheme(s) {', '.join(unknown)}; choose from {', '.join(METHODS)}")
    ladders = {}
    for n in names:
        ladder = tuple((baseline_cells if METHODS[n].baseline else cells) or LADDERS[ref.kind][n])
        if len(ladder) < 2 or any(c < 2 for c in ladder) or list(ladder) != sorted(set(ladder)):
            raise SceneError(f"{n}: a ladder needs at least 2 increasing sizes ≥ 2, got {list(ladder)}")
        ladders[n] = ladder
    if BASELINE.name in names:
        baseline_module("table_fv")
    folder = io.OutputFolder(out, comm, overwrite)
    try:
        rows = run_ladders(ref, names, ladders, repeat, comm)
        info = {"scene": sc.name, "reference": ref.kind, "length": ref.L, "times": ref.times, "t1": ref.times[ref.i1],
                "command": command, "python": platform.python_version(), "machine": platform.machine(),
                "levels": list(LEVELS), "orders": orders(rows), "ratios": ratios(rows), "rows": rows}
        io.write_table(folder.path, "work_precision", [{k: r[k] for k in COLUMNS} for r in rows], info)
        io.write_table(folder.path, "orders", info["orders"])
        io.write_table(folder.path, "ratios", info["ratios"])
        plot(rows, folder.path / "work_precision.png",
             f"{sc.name} ({ref.kind}): error of R at t₁ against wall time, same machine and measure",
             levels=LEVELS, size_key="cell_size", size_label="cell size [d]",
             error_label="relative L1 error of R at t₁", wall_label="wall time to t₁ [s] (time loop, compiled)")
        folder.commit(folder.target)
        return info
    except BaseException:
        if not folder.committed:
            folder.discard()
        raise
