"""How the interpolated avalanche depends on its seed: an inflow layer, a localized trigger.

    .venv/bin/python demos/seed_sensitivity.py [--out results/seed_sensitivity] [--cells 1000]

The R = 0 state of the interpolated model is unstable where the heap is steeper than
θ_n, so how an avalanche starts is physics, and the outcome may depend on it.  With
runs/interpolated.toml (ξ' = 3 d, DG-P1, 1000 cells) this runs, to 1.5 t_end:

* the uniform seed R₀ = 10 d with an inflow layer R(L, t) = R_in ∈ {0, 10⁻⁸, 10⁻⁴, 10⁻²} d;
* a localized trigger, a triangle 10 d high and 100 d wide just below the top,
  R₀ = 10 max(0, 1 − |x − 940|/50), with no inflow, and with R_in = 10⁻⁸ d.

For each: the comparison report's figures (R_max, t_end, total outflow, where the
front stops, mean final slope above it), the total inflow, and the run's own
resolution verdict (its exact-edge check where there is an edge, and the companion run
on every other vertex).  A case found under-resolved on 1000 cells runs again on 4000,
and the table gives the finer run.  Writes seeds.csv, seeds.json and seeds.png; about
30 minutes on 2 cores.
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from fem.core.output import pyplot, write_table  # noqa: E402

TRIGGER = "10*max(0, 1 - abs(x - 940)/50)"
CASES = (("uniform R0 = 10, R_in = 0", 10.0, 0.0), ("uniform R0 = 10, R_in = 1e-8", 10.0, 1e-8),
         ("uniform R0 = 10, R_in = 1e-4", 10.0, 1e-4), ("uniform R0 = 10, R_in = 1e-2", 10.0, 1e-2),
         ("trigger, R_in = 0", TRIGGER, 0.0), ("trigger, R_in = 1e-8", TRIGGER, 1e-8))


def _measure():
    spec = importlib.util.spec_from_file_location("compare_models", HERE / "compare_models.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.measure


def scene_for(R0, R_in: float, cells: int):
    from fem.open_cell import scene

    sc = scene.load(HERE.parent / "runs" / "interpolated.toml", [f"mesh.cells={cells}", f"cell.R_in={R_in!r}",
                                                 "output.spacetime_rows=0"])
    sc = dataclasses.replace(sc, cell=dataclasses.replace(sc.cell, R0=R0))
    times = ("0.5*t1", "t1", "t_exit", "0.5*(t_exit + t2)", "t2", "t2 + 0.2*(t_end - t2)", "1.5*t_end")
    sc = dataclasses.replace(sc, output=dataclasses.replace(sc.output, times=times))
    scene.validate(sc)
    return sc


def main(out: Path, cells: int = 1000, fine: int = 4000) -> list[dict]:
    """Each case on `cells`; a case that its own check calls under-resolved runs again on
    `fine` cells (with its own check), and the table reports the finer run."""
    from fem import run

    measure = _measure()
    rows, runs = [], {}
    for label, R0, R_in in CASES:
        for n in (cells, fine):
            sc = scene_for(R0, R_in, n)
            t0 = time.perf_counter()
            r = run(sc)
            res = r.summary["open_cell"]["resolution"]
            f = measure(r, sc.model.eta, sc.cell.L)
            print(f"{label:<32} {n:5d} cells: R_max {f['R_max']:7.3f}  outflow {f['outflow_total']:9.1f}  "
                  f"front stops at {f['front_stop']:7.1f}  {res['verdict']}", flush=True)
            if res["verdict"] == "resolved" or n == fine:
                break
        runs[label] = r
        inflow = float(sc.open_cell().model.flux(R_in)) * r.times[-1]
        m = r.summary["open_cell"]["measured"]
        rows.append({"seed": label, "R0": str(R0), "R_in": R_in, "cells": n, **f, "inflow_total": inflow,
                     "verdict": res["verdict"], "companion_difference": max(res["companion_difference"].values()),
                     "negative_mean_cells": m["negative_mean_cells"], "redistributed_mass": m["redistributed_mass"],
                     "wall_s": time.perf_counter() - t0})
    write_table(out, "seeds", rows)
    plot(runs, out / "seeds.png")
    return rows


def plot(runs, path) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6))
    for (label, r), color in zip(runs.items(), ["k", "tab:blue", "tab:orange", "tab:red", "tab:green", "tab:purple"]):
        ls = "--" if label.startswith("trigger") else "-"
        axes[0].plot(r.outflow_t, r.outflow_Q0, ls, color=color, lw=1.0, label=label)
        h = r.frames["h_tilde"][-1]
        axes[1].plot(r.node_x.ravel(), h.ravel(), ls, color=color, lw=1.0, label=label)
        k = r.scene.output.times.index("t2")
        axes[2].semilogy(r.node_x.ravel(), np.maximum(r.frames["R"][k].ravel(), 1e-12), ls, color=color, lw=1.0,
                         label=label)
    axes[0].set(xlabel="t Γ", ylabel="Q(0, t) / Γd²", title="outflow at x = 0", xlim=(0, 1400))
    axes[1].set(xlabel="x / d", ylabel="h̃ / d", title="final static profile (1.5 t_end)")
    axes[2].set(xlabel="x / d", ylabel="R / d", title="R at t₂ (log scale, floor 1e-12)", ylim=(1e-12, 50))
    for ax in axes:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/seed_sensitivity")
    p.add_argument("--cells", type=int, default=1000)
    p.add_argument("--fine", type=int, default=4000, help="cells for the cases found under-resolved")
    a = p.parse_args()
    main(Path(a.out), a.cells, a.fine)
