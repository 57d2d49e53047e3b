"""`fem stability`: the stiff and extreme cases, each ending stable and accurate or stopped
with a clear reason — never silent garbage.

Every 1-D case is the paper's open cell (runs/open_cell.toml: DG-P1, SSP-RK3, CFL 0.5, 500
cells) with a few values changed; the 2-D cases (`TABLE_CASES`, any number of ranks) are small tables with
the paper's saturated model: an L-shape's re-entrant corner, a valley, a wall, a steep heap and
a tiny d, each judged by its balance, its sign and finite fields.  For each case the table has the verdict, the largest
CFL met, min R, the mass-balance error, the largest frame error against the exact
solution (where one exists) and the wall time.  Verdicts:

* ``stable``: finished, finite, mass balance ≤ 1e-10 (DG; ≤ 1e-3 SUPG), min R ≥ −1e-12 R_max,
  an explicit CFL that stayed below its limit, a positivity limiter that moved ≤ 1e-6 of the
  mass, and, where there is a reference, every frame within 1%; otherwise ``stable, <flags>``;
* ``stopped: <reason>``: refused at set-up or stopped by a guard (non-finite field, PETSc
  divergence, CFL above an explicit limit), with the one-line reason a user sees.
"""
from __future__ import annotations

import logging
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fem.core.errors import SceneError, SolverError
from fem.core.output import pyplot, write_table

log = logging.getLogger(__name__)

BASE = Path(__file__).resolve().parents[2] / "runs" / "open_cell.toml"


@dataclass(frozen=True)
class Case:
    name: str
    what: str
    changes: dict = field(default_factory=dict)   # {"section.key": value}
    times: tuple = ("t1", "t_exit")
    long: bool = False                            # excluded by --quick
    drains: bool = False                          # must end with ∫R dx ≤ 1e-6 of its peak


CASES = (
    Case("dune", "dune scale L = 5·10⁴ d to t_end (1000 cells)",
         {"cell.L": 5e4, "mesh.cells": 1000}, ("t1", "t_exit", "t2", "t_end"), long=True),
    Case("eta-1e-3", "η = 1e-3 (a barely unstable heap)", {"model.eta": 1e-3}),
    Case("eta-0.5", "η = 0.5 (a steep heap)", {"model.eta": 0.5}),
    Case("v_uh-0.01", "v_uh = 0.01 Γd (slow uphill wave)", {"model.v_uh": 0.01}, ("t1",), long=True),
    Case("v_uh-100", "v_uh = 100 Γd (fast uphill wave; t2 < t_exit)", {"model.v_uh": 100.0}, ("t1", "t2", "t_exit")),
    Case("interp-xi-0.01", "interpolated, ξ' = 0.01 d (stiff switch), R0 = 10",
         {"model.exchange": "interpolated", "model.xi_prime": 0.01, "cell.R0": 10.0, "mesh.cells": 1000}),
    Case("interp-xi-0.01-cn", "the same, Crank–Nicolson at CFL 0.5",
         {"model.exchange": "interpolated", "model.xi_prime": 0.01, "cell.R0": 10.0, "mesh.cells": 1000,
          "scheme.ts": "cn"}),
    Case("interp-xi-100", "interpolated, ξ' = 100 d (thin BCRE regime), R0 = 10",
         {"model.exchange": "interpolated", "model.xi_prime": 100.0, "cell.R0": 10.0, "mesh.cells": 1000}),
    Case("interp-R0-0.1", "interpolated, ξ' = 3 d, thin seed R0 = 0.1 d",
         {"model.exchange": "interpolated", "model.xi_prime": 3.0, "cell.R0": 0.1, "mesh.cells": 1000}),
    Case("alpha-0", "power law α = 0 (constant v = Γd)", {"model.velocity": "power", "model.alpha": 0.0}),
    Case("alpha-1.5", "power law α = 3/2", {"model.velocity": "power", "model.alpha": 1.5}),
    Case("implicit-cfl-2", "DG-P1, Crank–Nicolson at CFL 2", {"scheme.ts": "cn", "scheme.cfl": 2.0}),
    Case("implicit-cfl-5", "DG-P1, Crank–Nicolson at CFL 5", {"scheme.ts": "cn", "scheme.cfl": 5.0}),
    Case("implicit-cfl-10", "DG-P1, Crank–Nicolson at CFL 10", {"scheme.ts": "cn", "scheme.cfl": 10.0}),
    Case("supg-cfl-10", "SUPG-P1, backward Euler at CFL 10",
         {"scheme.family": "supg", "scheme.ts": "beuler", "scheme.cfl": 10.0}),
    Case("explicit-cfl-1.5", "DG-P1, SSP-RK3 asked for CFL 1.5 (limit 2/3)", {"scheme.cfl": 1.5}),
    Case("coarsest-10", "10 cells", {"mesh.cells": 10}),
    Case("fine-1e5", "10⁵ cells, to 0.02 t1", {"mesh.cells": 100000}, ("0.02*t1",), long=True),
    Case("to-3-t_end", "run on to 3 t_end: R ≥ 0 must go to 0, no spurious mass", {}, ("t1", "t_end", "3*t_end"),
         drains=True),
    Case("graded-100-top", "mesh graded by 100, small cells at x = L",
         {"mesh.grading": 100.0, "mesh.refine_at": "top"}),
    Case("graded-100-both", "mesh graded by 100, small cells at both ends",
         {"mesh.grading": 100.0, "mesh.refine_at": "both"}),
)


@dataclass(frozen=True)
class TableCase:
    """A 2-D case: a small table (fem.table.run) with the paper's saturated model unless changed."""

    name: str
    what: str
    table: dict
    heap: dict = field(default_factory=lambda: {"h0": "theta_max * delta"})
    model: dict = field(default_factory=dict)
    times: tuple = ("t1", "t2")
    long: bool = False


def _table_model(**changes) -> dict:
    return {"exchange": "saturated", "velocity": "linear", "v_uh": 3.0, "eta": 0.1, "theta_n": 0.5, **changes}


TABLE_CASES = (
    TableCase("2d-lshape-corner", "L-shaped open table: the flux concentrates at the re-entrant corner",
                {"shape": "lshape", "size": [60.0], "cell_size": 3.0}),
    TableCase("2d-valley", "a valley between two heaps (ridges at |x| = 30, the valley at x = 0)",
                {"shape": "rectangle", "size": [120.0, 30.0], "cell_size": 3.0, "walls": ["top", "bottom"]},
                {"h0": "theta_max * min(delta, abs(x))"}),
    TableCase("2d-wall", "a heap against a wall (the top side), open elsewhere",
                {"shape": "rectangle", "size": [60.0, 40.0], "cell_size": 2.0, "walls": ["top"]}),
    TableCase("2d-steep", "a steep cone, θ_max = 3θ_n", {"shape": "disc", "size": [30.0], "cell_size": 2.0},
                model={"eta": 1.0}),
    # the saturated deposition switch v_uh θ_n/d sets the step: 10³ times more steps (≈ 2 min)
    TableCase("2d-tiny-d", "a cone with d = 10⁻³ (Q ≈ ΓR²/2: slow thin layers)",
                {"shape": "disc", "size": [30.0], "cell_size": 2.0}, model={"d": 1e-3}, long=True),
)


def scene_of(case):
    """The scene of a case: the delivered open cell with the case's changes, or the case's small table."""
    if isinstance(case, TableCase):
        from fem.table import scene as table_scene

        return table_scene.from_dict({"model": _table_model(**case.model), "table": dict(case.table),
                                      "heap": dict(case.heap),
                                      "output": {"times": list(case.times), "fields": False}}, name=case.name)
    from fem.open_cell import scene

    data = tomllib.loads(BASE.read_text())
    for key, value in case.changes.items():
        section, name = key.split(".")
        data.setdefault(section, {})[name] = value
    data["output"] = {"times": list(case.times), "fields": False}
    return scene.from_dict(data, name=case.name, base_dir=str(BASE.parent))


def run_case(case, progress: bool | None = None, comm=None) -> dict:
    """One case of either dimension: run it (fem.run) and judge it; a refused scene or a solver
    failure is the verdict "stopped: ...".  Progress on stderr by default for the open cell."""
    from mpi4py import MPI

    from fem import run

    comm = MPI.COMM_WORLD if comm is None else comm
    progress = not isinstance(case, TableCase) if progress is None else progress
    row = {"case": case.name, "what": case.what, "verdict": "", "cfl_max": None, "min_R": None,
           "mass_balance": None, "limiter_moved": None, "max_rel_l1_R": None, "final_R_fraction": None,
           "wall_s": None}
    t0 = time.perf_counter()
    try:
        sc = scene_of(case)
        r = run(sc, progress=progress, comm=comm)
    except (SceneError, SolverError) as exc:
        row["verdict"] = f"stopped: {exc}"
        row["wall_s"] = time.perf_counter() - t0
        return row
    judge = _table_problems if isinstance(case, TableCase) else _open_cell_problems
    problems = judge(case, sc, r, row, comm)
    row["wall_s"] = time.perf_counter() - t0
    row["verdict"] = "stable" if not problems else "stable, " + ", ".join(problems)
    return row


def _table_problems(case, sc, r, row, comm) -> list[str]:
    from mpi4py import MPI

    s, t = r.summary, r.summary["table"]
    row.update(min_R=t["min_R"], mass_balance=s["mass_balance"], cfl_max=sc.scheme.step_fraction)
    problems = []
    if abs(s["mass_balance"]) > 1e-10:
        problems.append(f"mass balance {s['mass_balance']:.1e}")
    if t["min_R_rel"] < -1e-12:
        problems.append(f"min R {t['min_R']:.1e}")
    finite = all(np.all(np.isfinite(f)) for f in r.frames["R"] + r.frames["h"])
    if not comm.allreduce(finite, op=MPI.LAND):
        problems.append("non-finite fields")
    h_min = comm.allreduce(min(float(np.min(h, initial=np.inf)) for h in r.frames["h"]), op=MPI.MIN)
    h0_max = comm.allreduce(float(np.max(r.frames["h"][0], initial=0.0)), op=MPI.MAX)
    if h_min < -1e-12 * h0_max:
        problems.append("h < 0")
    return problems


def _open_cell_problems(case, sc, r, row, comm) -> list[str]:
    s, c = r.summary, r.summary["open_cell"]
    m = c["measured"]
    mass0 = 0.5 * sc.model.eta * sc.cell.L ** 2 + sc.cell.R0 * sc.cell.L
    row.update(cfl_max=m["cfl_max"], min_R=m["R_min"], mass_balance=s["mass_balance"],
               limiter_moved=m["redistributed_mass"] / mass0)
    if c["errors"]:
        row["max_rel_l1_R"] = max(e["rel_l1_R"] for e in c["errors"])
    integral = comm.bcast(r.R_integral, root=0)          # the records live on rank 0
    peak = float(np.max(integral))
    row["final_R_fraction"] = float(integral[-1]) / peak if peak > 0 else 0.0
    problems = []
    if abs(s["mass_balance"]) > (1e-10 if sc.scheme.family == "dg" else 1e-3):
        problems.append(f"mass balance {s['mass_balance']:.1e}")
    if m["R_min"] < -1e-12 * max(m["R_max"], 1.0):
        problems.append(f"min R {m['R_min']:.1e}")
    limit = sc.scheme.cfl_limit()
    if limit is not None and m["cfl_max"] > limit:
        problems.append(f"CFL {m['cfl_max']:.3g} passed the explicit limit {limit:.3g}")
    if row["limiter_moved"] > 1e-6:
        problems.append(f"the limiter moved {row['limiter_moved']:.1e} of the mass")
    if case.drains and row["final_R_fraction"] > 1e-6:
        problems.append(f"∫R did not drain ({row['final_R_fraction']:.1e} of its peak)")
    if row["max_rel_l1_R"] is not None and row["max_rel_l1_R"] > 0.01:
        problems.append(f"error {row['max_rel_l1_R']:.1e} > 1%")
    return problems


def run_suite(out: Path, only: list[str] | None = None, quick: bool = False, comm=None) -> list[dict]:
    """Every case on `comm` (default COMM_WORLD: `mpirun -n 2 fem stability` runs each case on two
    ranks, with the verdicts of one); rank 0 writes the tables."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD if comm is None else comm
    every = CASES + TABLE_CASES
    cases = [c for c in every if (not only or c.name in only) and not (quick and c.long)]
    unknown = set(only or ()) - {c.name for c in every}
    if unknown:
        raise SceneError(f"unknown stability case(s) {sorted(unknown)}; known: {[c.name for c in every]}")
    rows = []
    for k, case in enumerate(cases, 1):
        log.info("[%d/%d] %s: %s", k, len(cases), case.name, case.what)
        rows.append(run_case(case, comm=comm))
        rows[-1]["ranks"] = comm.size
        log.info("    %s (%.1f s)", rows[-1]["verdict"], rows[-1]["wall_s"])
    if comm.rank == 0:
        write_table(out, "stability", rows)
        (out / "stability.md").write_text(markdown(rows))
        plot(rows, out / "stability.png")
    comm.barrier()
    return rows


def _fmt(v, spec=".2e"):
    return "–" if v is None else format(v, spec)


def markdown(rows) -> str:
    lines = ["| case | what | verdict | max CFL | min R | mass balance | limiter moved | max rel. L1 of R "
             "| ∫R end/peak | wall [s] |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['what']} | {r['verdict']} | {_fmt(r['cfl_max'], '.3g')} | "
                     f"{_fmt(r['min_R'])} | {_fmt(r['mass_balance'])} | {_fmt(r['limiter_moved'])} | "
                     f"{_fmt(r['max_rel_l1_R'])} | {_fmt(r['final_R_fraction'])} | {_fmt(r['wall_s'], '.1f')} |")
    return "\n".join(lines) + "\n"


def plot(rows, path) -> None:
    plt = pyplot()

    names = [r["case"] for r in rows]
    y = np.arange(len(rows))
    fig, axes = plt.subplots(1, 3, figsize=(15, 0.35 * len(rows) + 1.5), sharey=True)
    panels = (("max_rel_l1_R", "max rel. L1 error of R"), ("mass_balance", "|mass balance|"), ("wall_s", "wall time [s]"))
    for ax, (key, title) in zip(axes, panels):
        vals = [abs(r[key]) if r[key] is not None else np.nan for r in rows]
        colors = ["tab:green" if r["verdict"] == "stable" else
                  ("tab:gray" if r["verdict"].startswith("stopped") else "tab:orange") for r in rows]
        ax.barh(y, [v if v and v > 0 else np.nan for v in vals], color=colors)
        ax.set_xscale("log")
        ax.set_title(title)
        ax.grid(True, axis="x", alpha=0.3)
    axes[0].set_yticks(y, names)
    axes[0].invert_yaxis()
    fig.suptitle("fem stability: green = stable, orange = stable with a flag, gray = stopped with a reason")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
