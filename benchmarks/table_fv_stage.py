"""The default 2-D stage (the finite-volume layer, fem.table.finite_volume) against one compiled loop of the
same operator, at 10⁴, 10⁵ and 10⁶ triangles (issue 29, target 1).

    .venv/bin/python benchmarks/table_fv_stage.py --out results/table_fv_stage
        [--triangles 1e4 1e5 1e6] [--runs 3] [--rounds 7] [--calls 5]

On the cone's disc of `benchmarks/table_profile.py` (a cone under a wavy layer), one explicit stage of
both fields is timed two ways, in turn, round after round, in one process:

* fem: `TableScheme.rates` (the load of h and R, the heap's compiled call, the layer's two compiled
  calls, the Python between them);
* one loop: the same kernels called from one numba function (no Python between them): what the stage
  would cost as a C right-hand side.

The two are checked to give the same dh/dt and dR/dt bit for bit before timing.  The parts of fem's
stage are timed too (the heap: vertex gradients, Hopf–Lax descent and exchange; the layer's gradients;
its fluxes).  Each size runs in fresh processes; the table gives ns per triangle and stage (median and
range over the rounds of all runs) and fem / one loop per run.  Writes table_fv_stage.csv/.json and .png.
"""
from __future__ import annotations

import argparse
import json
import logging
import resource
import subprocess
import sys
import time

import numba
import numpy as np

from prologue import parser  # noqa: E402  (first: the checkout's fem)

log = logging.getLogger("table_fv_stage")
IMPLEMENTATIONS = ("fem", "one loop")


def _one_loop():
    from fem.table.finite_volume import layer_rates, limited_gradients
    from fem.table.scheme import heap_stage

    @numba.njit(cache=False)
    def stage(X, cells, cells_g, h, g, weight_g, node, corrected, continuous, areas, cells_R, R, H, layer, means,
              weight, fixed, theta_n, saturated, v_uh, xi, d_dep, uniform, ero, dep, dh, exch, inv_len, inv_orient,
              f, rdof, xc, nbr, fmid, owned, grad, eps2, positive, law, fcell, fvert, fnormal, flength, fmid_f, ecell,
              evert, enormal, elength, emid, eside, inv_area, src, dR, outflow, rate, dep_rate):
        heap_stage(X, cells, cells_g, h, g, weight_g, node, corrected, continuous, areas, cells_R, R, H, layer, means,
                   weight, fixed, theta_n, saturated, v_uh, xi, d_dep, uniform, ero, dep, dh, exch, inv_len,
                   inv_orient)
        for c in range(owned):
            src[c] = exch[c] + f[c]
        limited_gradients(R, rdof, xc, nbr, fmid, owned, grad)
        for k in range(outflow.shape[0]):
            outflow[k] = 0.0
        return layer_rates(R, rdof, xc, grad, g, grad, continuous, eps2, positive, law, fcell, fvert, fnormal,
                           flength, fmid_f, ecell, evert, enormal, elength, emid, eside, inv_area, owned, src, dR,
                           outflow, rate, dep_rate)
    return stage


def one_run(triangles: float, rounds: int, calls: int) -> dict:
    import table_profile as prof
    from mpi4py import MPI

    from fem.model import SaturatedExchange
    from fem.table import run as table_run, scene as table_scene
    from fem.table.scheme import TableScheme

    cell = prof.cell_size_for(triangles)
    sc = table_scene.load(prof.ROOT / "runs" / "cone.toml", [f"table.size=[{prof.RADIUS}]", f"table.cell_size={cell}"])
    mesh, tags, sides, delta_of = table_run.build_table(sc.table, MPI.COMM_SELF)
    s = TableScheme(mesh, tags, sides, sc.table_model(), layer="fv")
    h = sc.names()["theta_max"] * delta_of(s.X)
    h[s.fixed] = 0.0
    P = s.R_points
    R = sc.model.d * 2.0 * (1.0 + 0.5 * np.sin(P[:, 0] / 20.0) * np.cos(P[:, 1] / 20.0))
    n = s.ncells
    dh, dR, q = np.zeros(s.nh), np.zeros(s.nR), np.zeros(len(sides.open_tags))
    s.rates(0.0, h, R, dh, dR, q)
    fv, ex = s.fv, s.smodel.model.exchange
    saturated = isinstance(ex, SaturatedExchange)
    stage = _one_loop()
    g = s.grad_h.x.array.reshape(-1, 2)
    dh2, dR2, q2, src = np.zeros_like(dh), np.zeros_like(dR), np.zeros(max(len(q), 1)), np.zeros(n)
    f = s.f.x.array[s.cells_0].copy()

    def loop():
        return stage(s.X, s.cells_h, s.cells_g, s.h.x.array, g, s._weight_g, s._node_of_vertex, s.corrected,
                     s.continuous_direction, s.areas_cell, s.cells_R, s.R.x.array, s._Hf.x.array, s._meanf.x.array,
                     s._Rcell, s._weight, s._fixed_mask, s.smodel.theta_n, saturated, ex.v_uh,
                     0.0 if saturated else ex.xi_prime, s.d_deposit, s._uniform_erosion, s._ero, s._dep, dh2,
                     s._exch_cell, s._inv_len, s._inv_orient, f, fv.rdof, fv.xc, fv.nbr, fv.fmid, fv.owned, fv.grad,
                     fv.eps2, fv.positive, fv.law, fv.fcell, fv.fvert, fv.fnormal, fv.flength, fv.fmid_f, fv.ecell,
                     fv.evert, fv.enormal, fv.elength, fv.emid, fv.eside, fv.inv_area, src, dR2, q2, fv.rate,
                     fv.dep_rate)
    s.load(h, R)
    loop()
    same = bool(np.array_equal(dh, dh2) and np.array_equal(dR, dR2) and np.array_equal(q, q2[: len(q)]))
    if not same:
        raise SystemExit("table_fv_stage: the one loop differs from fem's stage")
    stages = {"fem": lambda: s.rates(0.0, h, R, dh, dR, q), "one loop": loop}
    parts = {"heap (gradients, descent, exchange)": lambda: s.exchange(dh),
             "layer gradients": lambda: fv.gradients(s.R.x.array),
             "layer fluxes": lambda: fv(dR, g, fv.grad, src)}
    times = {k: [] for k in [*stages, *parts]}
    for _ in range(rounds):
        for name, fn in [*stages.items(), *parts.items()]:
            t0 = time.perf_counter()
            for _ in range(calls):
                fn()
            times[name].append((time.perf_counter() - t0) / calls / n * 1e9)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0
    return {"triangles": n, "times": times, "peak_bytes": peak,
            "ratio": float(np.median(times["fem"]) / np.median(times["one loop"]))}


def main(argv=None) -> list[dict]:
    ap = parser(__doc__, "table_fv_stage")
    ap.add_argument("--triangles", type=float, nargs="+", default=[1e4, 1e5, 1e6])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--calls", type=int, default=5)
    ap.add_argument("--one-run", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one_run:
        print(json.dumps(one_run(args.triangles[0], args.rounds, args.calls)))
        return []
    from fem.core.output import pyplot, write_table

    rows = []
    for size in args.triangles:
        found = []
        for k in range(args.runs):
            p = subprocess.run([sys.executable, __file__, "--one-run", "--triangles", str(size), "--rounds",
                                str(args.rounds), "--calls", str(args.calls)], capture_output=True, text=True)
            if p.returncode != 0:
                raise SystemExit(f"table_fv_stage: run {k + 1} at {size:.3g} triangles failed:\n{p.stderr[-2000:]}")
            found.append(json.loads(p.stdout.strip().splitlines()[-1]))
            print(f"{size:.3g} triangles, run {k + 1}/{args.runs}: fem {np.median(found[-1]['times']['fem']):.0f} ns, "
                  f"fem / one loop {found[-1]['ratio']:.2f}", flush=True)
        for name in found[0]["times"]:
            ts = np.concatenate([r["times"][name] for r in found])
            rows.append({"triangles": found[0]["triangles"], "part": name, "ns_per_triangle": float(np.median(ts)),
                         "min": float(ts.min()), "max": float(ts.max()),
                         "fem_over_one_loop_runs": "/".join(f"{r['ratio']:.2f}" for r in found) if name == "fem" else "",
                         "peak_bytes_per_triangle": float(max(r["peak_bytes"] for r in found)) / found[0]["triangles"]})
    args.out.mkdir(parents=True, exist_ok=True)
    write_table(args.out, "table_fv_stage", rows)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4), layout="constrained")
    sizes = sorted({r["triangles"] for r in rows})
    names = list(dict.fromkeys(r["part"] for r in rows))
    width = 0.8 / len(names)
    for k, name in enumerate(names):
        mine = [next(r for r in rows if r["triangles"] == sz and r["part"] == name) for sz in sizes]
        med = np.array([r["ns_per_triangle"] for r in mine])
        err = np.array([med - [r["min"] for r in mine], [r["max"] for r in mine] - med])
        ax.bar(np.arange(len(sizes)) + (k - len(names) / 2 + 0.5) * width, med, width, yerr=err, label=name)
    ax.axhline(80.0, color="grey", ls=":", label="target 80 ns")
    ax.set_xticks(np.arange(len(sizes)), [f"{sz:.3g} triangles" for sz in sizes])
    ax.set_ylabel("ns per triangle and stage (median, range)")
    ax.set_title("the finite-volume stage, one rank")
    ax.legend(fontsize=7)
    fig.savefig(args.out / "table_fv_stage.png", dpi=110)
    plt.close(fig)
    for r in rows:
        print(f"{r['triangles']:>8d} {r['part']:<38s} {r['ns_per_triangle']:7.0f} ns [{r['min']:.0f}, {r['max']:.0f}] "
              f"{r['fem_over_one_loop_runs']}")
    return rows


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    main()
