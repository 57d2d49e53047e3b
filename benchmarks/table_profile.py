"""Where a 2-D step spends its time: the profile that issue 19 ("profile first") starts from.

    .venv/bin/python benchmarks/table_profile.py --out results/table_profile
        [--triangles 100000] [--degree 0 1] [--rounds 5] [--calls 4]

A table of about `--triangles` triangles (the cone's open disc of radius 300 d, cell size chosen
from the disc's area) holds a cone mid-relaxation: h = θ_max (L − r) with a rolling layer
R = 2 d (1 + ½ sin(x/20) cos(y/20)) everywhere, so that every part does its full work (erosion and
deposition, a limiter that acts).  One stage of `fem.table.scheme.TableScheme.rates` is cut into its parts,
each timed on its own, round after round, in one process:

* load: h and R into their Functions, the ghost update, and (DG-P1) the vertex-based limiter;
* direction: the vertex-averaged ∇h (the continuous direction s);
* exchange: the vertex Hamiltonian, the mean layer at each vertex, E, and the exchange sent to
  the triangles (numba loops and numpy);
* transport: the UFL form of the R equation (upwind facets, the open edges), either assembled by
  DOLFINx (`--assembler dolfinx`) or by FFCx's kernels in one numba loop (`fused`, fem.table.compiled_stage:
  this part then holds the inverse mass and the outflow too);
* inverse mass: the P0 or P1 block mass applied to it (DOLFINx's path);
* outflow: the outflow functional of each open side (DOLFINx's path);
* limiter: the post-step vertex-based limiter of a DG-P1 layer (once per step, not per stage);
* stage: the whole `rates` call, which the parts add up to.

The table gives ns per triangle (median and range over the rounds) and each part's share of a
stage; the share is the result (absolute times on a shared VM are not).  A step is four stages
and one post-step.  Writes table_profile.csv/.json and table_profile.png.
"""
from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import numpy as np

from prologue import ROOT, parser  # noqa: E402  (first: the checkout's fem)

from mpi4py import MPI  # noqa: E402

from fem.core import compat
from fem.table import run as table_run  # noqa: E402
from fem.table import scene as table_scene  # noqa: E402
from fem.core.output import pyplot, write_table  # noqa: E402
from fem.table.scheme import TableScheme  # noqa: E402

log = logging.getLogger("table_profile")
RADIUS = 300.0
EQUILATERAL = math.sqrt(3.0) / 4.0           # the area of an equilateral triangle of side 1


def cell_size_for(triangles: float, radius: float = RADIUS) -> float:
    """The gmsh cell size that fills a disc of `radius` with about `triangles` triangles."""
    return math.sqrt(math.pi * radius * radius / (EQUILATERAL * triangles))


def build(triangles: float, degree: int, comm=MPI.COMM_WORLD, assembler: str = "fused"):
    """(surface, h, R, dh, dR, outflow) of the cone's table at about `triangles` triangles."""
    h_cell = cell_size_for(triangles)
    sc = table_scene.load(ROOT / "runs" / "cone.toml", [f"table.size=[{RADIUS}]", f"table.cell_size={h_cell}",
                                                 f"scheme.degree={degree}", "scheme.hamiltonian='corrected'"])
    mesh, tags, sides, delta_of = table_run.build_table(sc.table, comm)
    surf = TableScheme(mesh, tags, sides, sc.table_model(), degree=degree, direction=sc.scheme.direction,
                   hamiltonian=sc.scheme.hamiltonian, assembler=assembler)
    names = sc.names()
    h = names["theta_max"] * delta_of(surf.X)
    h[surf.fixed] = 0.0
    P = surf.R_points
    R = sc.model.d * 2.0 * (1.0 + 0.5 * np.sin(P[:, 0] / 20.0) * np.cos(P[:, 1] / 20.0))
    nq = len(sides.open_tags)
    return surf, h, R, np.zeros(surf.nh), np.zeros(surf.nR), np.zeros(nq)


def stage_by_parts(surf, h, R, dh, dR) -> None:
    """dh/dt and dR/dt by the parts below, called in turn: what `TableScheme.rates` computes (a test
    checks that they agree bit for bit, so the profile times the real stage)."""
    surf.load(h, R)
    if surf.continuous_direction:
        surf.update_direction()
    surf.exchange(dh)
    if surf.fused is not None:
        surf.fused(dR)
    else:
        surf.inverse_mass(compat.assemble_vector_array(surf.rhs_R)[: surf.nR], dR)


def parts(surf, h, R, dh, dR, outflow) -> dict:
    """The parts of one stage, in the order `TableScheme.rates` calls them, as calls without arguments."""
    out = {"load": lambda: surf.load(h, R)}
    if surf.continuous_direction:
        out["direction"] = surf.update_direction
    out["exchange"] = lambda: surf.exchange(dh)
    if surf.fused is not None:
        out["transport"] = lambda: surf.fused(dR)
    else:
        b = compat.assemble_vector_array(surf.rhs_R)[: surf.nR].copy()
        out["transport"] = lambda: compat.assemble_vector_array(surf.rhs_R)
        out["inverse mass"] = lambda: surf.inverse_mass(b, dR)
        out["outflow"] = lambda: [surf.outflow_of(t) for t in surf.outflow_forms]
    if surf.degree == 1:
        work = R.copy()
        out["limiter"] = lambda: surf.limit(work)
    out["stage"] = lambda: surf.rates(0.0, h, R, dh, dR, outflow)
    return out


def profile(triangles: float, degree: int, rounds: int, calls: int, comm=MPI.COMM_WORLD,
            assembler: str = "fused") -> list[dict]:
    surf, h, R, dh, dR, q = build(triangles, degree, comm, assembler)
    n = comm.allreduce(surf.ncells)
    todo = parts(surf, h, R, dh, dR, q)
    for f in todo.values():                 # compile and warm up
        f()
    times = {k: [] for k in todo}
    for _ in range(rounds):
        for name, f in todo.items():
            comm.Barrier()
            t0 = time.perf_counter()
            for _ in range(calls):
                f()
            comm.Barrier()
            times[name].append((time.perf_counter() - t0) / calls / n * 1e9)
    stage = float(np.median(times["stage"]))
    rows = []
    for name, ts in times.items():
        med = float(np.median(ts))
        rows.append({"assembler": assembler, "degree": degree, "triangles": n, "ranks": comm.size, "part": name,
                     "ns_per_triangle": med, "min": float(min(ts)), "max": float(max(ts)),
                     "share_of_stage": med / stage})
    return rows


def _plot(out: Path, rows: list[dict]) -> None:
    plt = pyplot()
    degrees = sorted({r["degree"] for r in rows})
    assemblers = list(dict.fromkeys(r["assembler"] for r in rows))
    fig, axes = plt.subplots(len(assemblers), len(degrees), figsize=(6 * len(degrees), 3.6 * len(assemblers)),
                             layout="constrained", squeeze=False)
    top = max(r["ns_per_triangle"] for r in rows if r["part"] == "stage")
    for axrow, a in zip(axes, assemblers):
        for ax, p in zip(axrow, degrees):
            mine = [r for r in rows if r["degree"] == p and r["assembler"] == a and r["part"] != "stage"]
            stage = next(r for r in rows if r["degree"] == p and r["assembler"] == a and r["part"] == "stage")
            names = [r["part"] for r in mine]
            med = np.array([r["ns_per_triangle"] for r in mine])
            err = np.array([[r["ns_per_triangle"] - r["min"] for r in mine],
                            [r["max"] - r["ns_per_triangle"] for r in mine]])
            ax.barh(names, med, xerr=err, color="tab:blue" if a == "dolfinx" else "tab:green")
            ax.axvline(stage["ns_per_triangle"], color="k", ls="--",
                       label=f"whole stage {stage['ns_per_triangle']:.0f} ns")
            ax.set_xlim(0, 1.05 * top)
            ax.invert_yaxis()
            ax.set_xlabel("ns per triangle (median, range over the rounds)")
            ax.set_title(f"{a}: DG-P{p}, {stage['triangles']} triangles, {stage['ranks']} rank(s)")
            ax.legend(loc="lower right")
    fig.savefig(out / "table_profile.png", dpi=110)
    plt.close(fig)


def main(argv=None) -> list[dict]:
    ap = parser(__doc__, "table_profile")
    ap.add_argument("--triangles", type=float, default=1e5)
    ap.add_argument("--degree", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--calls", type=int, default=4)
    ap.add_argument("--assembler", nargs="+", default=["dolfinx", "fused"], choices=["dolfinx", "fused"])
    args = ap.parse_args(argv)
    comm = MPI.COMM_WORLD
    rows = []
    for a in args.assembler:
        for p in args.degree:
            rows += profile(args.triangles, p, args.rounds, args.calls, comm, a)
    if comm.rank == 0:
        write_table(args.out, "table_profile", rows)
        _plot(args.out, rows)
        for r in rows:
            print(f"{r['assembler']:<8s} DG-P{r['degree']} {r['triangles']:>8d} tri  {r['part']:<13s} {r['ns_per_triangle']:9.1f} ns "
                  f"[{r['min']:.1f}, {r['max']:.1f}]  {100 * r['share_of_stage']:5.1f}% of a stage")
    return rows


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    main()
