"""Rain to its equilibrium: the steady solve against the time-stepped runs, side by side in one process.

    .venv/bin/python benchmarks/table_steady.py --out results/table_steady [--repeats 3] [--cell 5] [--dg]

The open L-shape (runs/rain_lshape.toml, outer side 300 d) and the open 300 × 200 d rectangle under
rain f₀ = 0.01 from an empty table, on cells of `--cell` d: the finite volume time-stepped to t = 8000
(the scene as delivered; both heaps are at equilibrium from about t = 5000), and the steady solve
(runs/rain_lshape_steady.toml, fem.table.steady), in turn, `--repeats` times; `--dg` adds one DG-P1
time-stepped run of each (the issue's "today": about 27 and 12 minutes on 5 d cells).  Per run: steps,
triangle-stage evaluations (summary.json's `stage_evaluations`) and the solve time; the equilibria
against each other: each side's outflow rate (the time-stepped run's over t = 6000–8000), the largest R,
h and R in rel. L1.  Writes table_steady.csv/.json and table_steady.png (the evaluations, and the
steady solve's settling: flux balance and residual against its steps).
"""
from __future__ import annotations

import numpy as np

from prologue import ROOT, parser  # noqa: E402  (first: the checkout's fem)

TABLES = {"lshape": [], "rectangle": ['table.shape="rectangle"', "table.size=[300.0,200.0]"]}


def _run(table: str, kind: str, cell: float):
    """One run in this process (fem.table.run.run, no files): kind "fv", "dg" (time-stepped) or "steady"."""
    from fem.table import run as table_run, scene as table_scene

    sets = [*TABLES[table], f"table.cell_size={cell}"]
    if kind == "steady":
        return table_run.run(table_scene.load(ROOT / "runs" / "rain_lshape_steady.toml", sets))
    if kind == "dg":
        sets += ['scheme.layer="dg"', "scheme.degree=1"]
    return table_run.run(table_scene.load(ROOT / "runs" / "rain_lshape.toml", sets))


def _outflow_rates(result) -> np.ndarray:
    table = result.summary["table"]
    if table.get("steady"):
        return np.array(list(table["outflow"].values()))
    t, q = np.asarray(result.outflow_t), np.asarray(result.outflow_q)
    lo = int(np.searchsorted(t, 6000.0))
    return (q[-1] - q[lo]) / (t[-1] - t[lo])


def _row(table: str, kind: str, result, reference=None) -> dict:
    s, surf = result.summary, result.surface
    R = surf.cell_means(result.frames["R"][-1])
    row = {"table": table, "kind": kind, "triangles": s["table"]["triangles"], "steps": s["steps"],
           "stage_evaluations": s["table"]["stage_evaluations"], "solve_s": s["wall_s"]["solve"],
           "R_max": float(R.max()), "outflow_rates": [float(v) for v in _outflow_rates(result)],
           "min_R_rel": s["table"]["min_R_rel"], "balance": s["mass_balance"]}
    if s["table"].get("steady"):
        row.update(residual=s["table"]["steady"]["residual"], flux_balance=s["table"]["steady"]["flux_balance"])
    if reference is not None:                    # against the time-stepped finite volume's equilibrium
        h0, h1 = reference.frames["h"][-1], result.frames["h"][-1]
        R0 = surf.cell_means(reference.frames["R"][-1])
        q0, q1 = _outflow_rates(reference), _outflow_rates(result)
        row.update(dh_rel_l1=float(surf.lumped @ np.abs(h1 - h0) / (surf.lumped @ h0)),
                   dR_rel_l1=float(surf.areas_cell @ np.abs(R - R0) / (surf.areas_cell @ R0)),
                   outflow_rate_rel_max=float(np.max(np.abs(q1 / q0 - 1.0))))
    return row


def measure(table: str, cell: float, repeats: int, dg: bool) -> tuple[list[dict], dict]:
    """The rows of one table (the time-stepped fv and the steady solve in turn, `repeats` times, and
    DG-P1 once if asked), the ratios and the steady solve's settling history."""
    _run(table, "steady", cell)                              # JIT and the mesh cache
    rows, solve = [], {"fv": [], "steady": []}
    history = None
    for _ in range(repeats):
        fv = _run(table, "fv", cell)
        st = _run(table, "steady", cell)
        solve["fv"].append(fv.summary["wall_s"]["solve"])
        solve["steady"].append(st.summary["wall_s"]["solve"])
        history = st.history
    rows += [_row(table, "fv", fv), _row(table, "steady", st, reference=fv)]
    wall = np.array(solve["fv"]) / np.array(solve["steady"])
    ratios = {"table": table, "cell": cell,
              "evaluations_fv_over_steady": rows[0]["stage_evaluations"] / rows[1]["stage_evaluations"],
              "solve_fv_over_steady": float(np.median(wall)), "min": float(wall.min()), "max": float(wall.max()),
              "solve_fv_s": float(np.median(solve["fv"])), "solve_steady_s": float(np.median(solve["steady"]))}
    if dg:
        d = _run(table, "dg", cell)
        rows.append(_row(table, "dg", d, reference=fv))
        ratios["evaluations_dg_over_steady"] = rows[-1]["stage_evaluations"] / rows[1]["stage_evaluations"]
        ratios["evaluations_dg_over_fv"] = rows[-1]["stage_evaluations"] / rows[0]["stage_evaluations"]
    for r in rows:
        r["solve_s"] = float(np.median(solve[r["kind"]])) if r["kind"] in solve else r["solve_s"]
    return rows, {**ratios, "history": history}


def main(argv=None) -> dict:
    ap = parser(__doc__, "table_steady")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cell", type=float, default=5.0)
    ap.add_argument("--dg", action="store_true", help="add one DG-P1 time-stepped run of each table (~40 min)")
    args = ap.parse_args(argv)
    from fem.core.output import pyplot, write_table

    rows, ratios = [], []
    for table in TABLES:
        r, ratio = measure(table, args.cell, args.repeats, args.dg)
        rows += r
        ratios.append(ratio)
        st = r[1]
        print(f"{table} at {args.cell} d ({st['triangles']} triangles): fv {r[0]['steps']} steps, "
              f"{r[0]['stage_evaluations']:.3g} evaluations, {ratio['solve_fv_s']:.1f} s; steady {st['steps']} steps, "
              f"{st['stage_evaluations']:.3g}, {ratio['solve_steady_s']:.1f} s: {ratio['evaluations_fv_over_steady']:.1f}x "
              f"fewer evaluations, solve {ratio['solve_fv_over_steady']:.1f}x ({ratio['min']:.1f}-{ratio['max']:.1f}); "
              f"outflow rates {st['outflow_rate_rel_max']:.1e}, h {st['dh_rel_l1']:.1e}, R {st['dR_rel_l1']:.1e} apart",
              flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    write_table(args.out, "table_steady", [{k: r.get(k) for k in keys} for r in rows])
    import json

    (args.out / "table_steady_ratios.json").write_text(json.dumps(ratios, indent=1))
    plt = pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8), layout="constrained")
    kinds = [k for k in ("dg", "fv", "steady") if any(r["kind"] == k for r in rows)]
    labels = {"dg": "DG-P1, time-stepped", "fv": "finite volume, time-stepped", "steady": "finite volume, steady solve"}
    width = 0.8 / len(kinds)
    for i, kind in enumerate(kinds):
        vals = [next(r["stage_evaluations"] for r in rows if r["table"] == t and r["kind"] == kind) for t in TABLES]
        a.bar(np.arange(len(TABLES)) + i * width, vals, width, label=labels[kind])
    a.set_xticks(np.arange(len(TABLES)) + 0.4 - width / 2, list(TABLES))
    a.set_yscale("log")
    a.set_ylabel("triangle-stage evaluations to equilibrium")
    a.legend(fontsize=8)
    a.set_title(f"rain to equilibrium, {args.cell:g} d cells")
    for ratio in ratios:
        h = np.array(ratio["history"])
        b.semilogy(h[:, 0], h[:, 1], label=f"{ratio['table']}: |outflow − source| / source")
        b.semilogy(h[:, 0], h[:, 2], "--", label=f"{ratio['table']}: residual (L1) / source")
    b.axhline(1e-4, color="0.5", lw=0.8)
    b.axhline(1e-2, color="0.5", lw=0.8, ls="--")
    b.set_xlabel("pseudo-time steps")
    b.set_title("the steady solve settling (tolerances in grey)")
    b.legend(fontsize=8)
    fig.savefig(args.out / "table_steady.png", dpi=110)
    plt.close(fig)
    return {"rows": rows, "ratios": ratios}


if __name__ == "__main__":
    main()
