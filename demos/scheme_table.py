"""The delivered open-cell scene with every scheme: accuracy, mass balance and wall time.

    .venv/bin/python demos/scheme_table.py [--out results/schemes]

Maths: each run is `runs/open_cell.toml` with only [scheme] changed (same mesh,
same output times).  The errors are those of summary.json: per output time, the
relative L1 error against the analytic stages (frame norm floored at 5% of the
largest).  Wall time is the solve time; the JIT time is reported apart (the
second run of a scheme finds its forms in the JIT cache).
Writes schemes.csv, schemes.json and schemes.png (error against wall time).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fem.core.output import pyplot, write_table  # noqa: E402

SCHEMES = {  # label: scheme overrides
    "DG-P0 ssp": {"family": "dg", "degree": 0, "ts": "ssp", "cfl": 0.9},
    "DG-P1 ssp": {"family": "dg", "degree": 1, "ts": "ssp", "cfl": 0.5},
    "DG-P2 ssp": {"family": "dg", "degree": 2, "ts": "ssp", "cfl": 0.3},
    "DG-P1 cn": {"family": "dg", "degree": 1, "ts": "cn", "cfl": 0.5},
    "SUPG-P1 cn": {"family": "supg", "degree": 1, "ts": "cn", "cfl": 0.5},
    "SUPG-P2 cn": {"family": "supg", "degree": 2, "ts": "cn", "cfl": 0.5},
}


def setup(out: Path) -> list[dict]:
    from fem.open_cell import scene
    from fem import run

    base = scene.load(Path(__file__).resolve().parents[1] / "runs" / "open_cell.toml")
    rows = []
    for label, changes in SCHEMES.items():
        sc = scene.with_scheme(base, **changes)
        run(sc)                                  # warm the JIT cache
        r = run(sc)
        s = {**r.summary["open_cell"], "steps": r.summary["steps"], "wall_s": r.summary["wall_s"]}
        rows.append({"scheme": label, "cells": s["cells"], "dofs": s["dofs"], "steps": s["steps"],
                     "max_rel_l1_R": max(e["rel_l1_R"] for e in s["errors"]),
                     "max_rel_l1_h_tilde": max(e["rel_l1_h_tilde"] for e in s["errors"]),
                     "R_max_rel_err": (s["measured"]["R_max"] - s["analytic"]["R_max"]) / s["analytic"]["R_max"],
                     "t_Qmax_rel_err": (s["measured"]["t_Qmax"] - s["analytic"]["t_exit"]) / s["analytic"]["t_exit"],
                     "mass_balance": r.summary["mass_balance"],
                     "solve_s": s["wall_s"]["solve"]})
        print(f"{label:<12} max rel L1 R {rows[-1]['max_rel_l1_R']:.2e}  solve {rows[-1]['solve_s']:.2f} s",
              flush=True)
    write_table(out, "schemes", rows)
    plot(rows, out / "schemes.png")
    return rows


def plot(rows, path) -> None:
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for r in rows:
        ax.loglog(r["solve_s"], r["max_rel_l1_R"], "o")
        ax.annotate(r["scheme"], (r["solve_s"], r["max_rel_l1_R"]), fontsize=8,
                    xytext=(4, 4), textcoords="offset points")
    ax.set_xlabel("solve wall time [s]")
    ax.set_ylabel("max over frames of rel. L1 error of R")
    ax.set_title("runs/open_cell.toml, every scheme (500 cells)")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/schemes")
    setup(Path(p.parse_args().out))
