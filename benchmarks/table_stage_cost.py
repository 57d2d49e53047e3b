"""A 2-D DG-P1 stage against a hand-written compiled loop of the same scheme (issue 19, target 1).

    .venv/bin/python benchmarks/table_stage_cost.py --out results/table_stage_cost
        [--triangles 1e5 1e6] [--runs 3] [--rounds 5] [--calls 3]

On the cone's disc (`benchmarks/table_profile.py`'s state: a cone mid-relaxation under a wavy
layer, so that erosion, deposition and the limiter all work), one explicit stage of both fields is
timed three ways, in turn, round after round, in one process:

* fem: `TableScheme.rates` with the fused R stage (fem.table.compiled_stage; fem's default);
* dolfinx: `TableScheme.rates` with DOLFINx's assembler (`scheme.assembler = "dolfinx"`);
* hand-written: `benchmarks/table_reference.py`, the same operator in one numba function.

Each stage includes the load and vertex-based limiter of R, the vertex direction, the
Hamiltonian and exchange, the transport and the inverse mass.  Before timing, the three are checked
to give the same dh/dt, dR/dt and outflow (to 1e-12 of their size: same quadrature rules, other
summation orders).  Each run is a fresh process; the table gives ns per triangle and stage (median
and range over the rounds of all runs) and the ratio fem / hand-written of each run (the medians
of its rounds, side by side), with the peak resident memory of the process per triangle.  Writes
table_stage_cost.csv/.json and .png.
"""
from __future__ import annotations

import argparse
import json
import logging
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from prologue import parser  # noqa: E402  (first: the checkout's fem)

log = logging.getLogger("table_stage_cost")
IMPLEMENTATIONS = ("fem", "dolfinx", "hand-written")


def _setup(triangles: float):
    from mpi4py import MPI

    import table_profile as prof
    from fem.core import forms
    from fem.table.scheme import TableScheme
    from table_reference import ReferenceStage, Table

    surf, h, R, dh, dR, q = prof.build(triangles, 1, MPI.COMM_SELF, assembler="fused")
    ref_surf = TableScheme(surf.mesh, surf.facet_tags, surf.sides, surf.smodel, degree=1, assembler="dolfinx")
    if len(surf.sides.open_tags) != len(surf.sides.names):
        raise SystemExit("table_stage_cost: the reference loop needs a table open all round")
    m, sm = surf.smodel.model, surf.smodel
    degrees = forms.estimated_degrees(surf.rhs_R_form)
    table = Table(surf.X, surf.cells_h, surf.fixed)
    hand = ReferenceStage(table, m.exchange.v_uh, m.velocity.gamma, m.velocity.d, sm.theta_n,
                          sm.epsilon * sm.theta_n, surf.d_deposit, degrees["cell"], degrees["interior_facet"])
    return surf, ref_surf, hand, h, R, dh, dR, q, degrees


def one_run(triangles: float, rounds: int, calls: int) -> dict:
    """Check, then time, the three stages in one process; returns the run's figures."""
    surf, ref_surf, hand, h, R, dh, dR, q, degrees = _setup(triangles)
    n = surf.ncells
    Rh = np.ascontiguousarray(R[surf.cells_R])
    dh_h, dR_h = np.zeros_like(h), np.zeros_like(Rh)
    out = {}
    for name, s in (("fem", surf), ("dolfinx", ref_surf)):
        a, b, c = np.zeros_like(dh), np.zeros_like(dR), np.zeros_like(q)
        s.rates(0.0, h, R, a, b, c)
        out[name] = (a, b[surf.cells_R], c[0])
    out["hand-written"] = (dh_h, dR_h, hand(h, Rh, dh_h, dR_h))
    check = {}
    a0, b0, c0 = out["dolfinx"]
    for name, (a, b, c) in out.items():
        check[name] = {"dh": float(np.max(np.abs(a - a0)) / np.max(np.abs(a0))),
                       "dR": float(np.max(np.abs(b - b0)) / np.max(np.abs(b0))), "outflow": abs(c - c0) / abs(c0)}
        if max(check[name].values()) > 1e-12:
            raise SystemExit(f"table_stage_cost: {name} differs from DOLFINx's stage: {check[name]}")
    stages = {"fem": lambda: surf.rates(0.0, h, R, dh, dR, q),
              "dolfinx": lambda: ref_surf.rates(0.0, h, R, dh, dR, q),
              "hand-written": lambda: hand(h, Rh, dh_h, dR_h)}
    times = {k: [] for k in stages}
    for _ in range(rounds):
        for name, f in stages.items():
            t0 = time.perf_counter()
            for _ in range(calls):
                f()
            times[name].append((time.perf_counter() - t0) / calls / n * 1e9)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0
    return {"triangles": n, "degrees": degrees, "check": check, "times": times, "peak_bytes": peak,
            "ratio": float(np.median(times["fem"]) / np.median(times["hand-written"]))}


def _plot(out: Path, rows: list[dict]) -> None:
    from fem.core.output import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4), layout="constrained")
    sizes = sorted({r["triangles"] for r in rows})
    width = 0.8 / len(IMPLEMENTATIONS)
    for k, name in enumerate(IMPLEMENTATIONS):
        mine = [next(r for r in rows if r["triangles"] == s and r["implementation"] == name) for s in sizes]
        med = np.array([r["ns_per_triangle"] for r in mine])
        err = np.array([[r["ns_per_triangle"] - r["min"] for r in mine], [r["max"] - r["ns_per_triangle"] for r in mine]])
        ax.bar(np.arange(len(sizes)) + (k - 1) * width, med, width, yerr=err, label=name)
    ax.set_xticks(np.arange(len(sizes)), [f"{s:.3g} triangles" for s in sizes])
    ax.set_ylabel("ns per triangle and stage (median, range)")
    ax.set_title("a DG-P1 stage, one rank")
    ax.legend()
    fig.savefig(out / "table_stage_cost.png", dpi=110)
    plt.close(fig)


def main(argv=None) -> list[dict]:
    ap = parser(__doc__, "table_stage_cost")
    ap.add_argument("--triangles", type=float, nargs="+", default=[1e5, 1e6])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--calls", type=int, default=3)
    ap.add_argument("--one-run", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one_run:
        print(json.dumps(one_run(args.triangles[0], args.rounds, args.calls)))
        return []
    from fem.core.output import write_table

    rows, runs = [], []
    for size in args.triangles:
        found = []
        for k in range(args.runs):
            p = subprocess.run([sys.executable, __file__, "--one-run", "--triangles", str(size), "--rounds",
                                str(args.rounds), "--calls", str(args.calls)], capture_output=True, text=True)
            if p.returncode != 0:
                raise SystemExit(f"table_stage_cost: run {k + 1} at {size:.3g} triangles failed:\n{p.stderr[-2000:]}")
            found.append(json.loads(p.stdout.strip().splitlines()[-1]))
            print(f"{size:.3g} triangles, run {k + 1}/{args.runs}: fem / hand-written {found[-1]['ratio']:.2f}",
                  flush=True)
        runs += found
        ratios = [r["ratio"] for r in found]
        for name in IMPLEMENTATIONS:
            ts = np.concatenate([r["times"][name] for r in found])
            rows.append({"triangles": found[0]["triangles"], "implementation": name,
                         "ns_per_triangle": float(np.median(ts)), "min": float(ts.min()), "max": float(ts.max()),
                         "over_hand_written_median": float(np.median(
                             [np.median(r["times"][name]) / np.median(r["times"]["hand-written"]) for r in found])),
                         "fem_over_hand_written_runs": "/".join(f"{x:.2f}" for x in ratios) if name == "fem" else "",
                         "peak_bytes_per_triangle": float(max(r["peak_bytes"] for r in found)) / found[0]["triangles"],
                         "largest_difference": max(found[0]["check"][name].values()),
                         "quadrature": f"cells {found[0]['degrees']['cell']}, facets {found[0]['degrees']['interior_facet']}"})
    args.out.mkdir(parents=True, exist_ok=True)
    write_table(args.out, "table_stage_cost", rows)
    (args.out / "table_stage_cost_runs.json").write_text(json.dumps(runs, indent=1))
    _plot(args.out, rows)
    for r in rows:
        print(f"{r['triangles']:>8d} {r['implementation']:<13s} {r['ns_per_triangle']:8.0f} ns [{r['min']:.0f}, "
              f"{r['max']:.0f}]  ×{r['over_hand_written_median']:.2f}  {r['fem_over_hand_written_runs']}")
    return rows


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    main()
