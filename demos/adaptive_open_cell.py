"""The paper's open cell on an adaptive mesh, against the exact stages and uniform meshes.

    .venv/bin/python demos/adaptive_open_cell.py [--out results/adaptive_open_cell]
                                                [--base 50] [--level 2] [--tol 0.25] [--every 8]

runs/open_cell.toml with DG-P1, SSP-RK3 at CFL 0.6, on `--base` uniform base cells refined
up to `--level` times where the kink indicator flags (`fem.open_cell.refine`), through the whole
avalanche (the scene's 13 output times).  For comparison the same driver runs unrefined on
the base mesh and on the base mesh refined everywhere (2^level × base cells).  Per frame:
the relative L1 error of R against the exact stage (floored at 5% of the largest norm, as
everywhere in fem), the cells, the steps and the solve time.  Writes frames.csv,
adaptive.json and adaptive.png (R against the exact solution at t₁ and in stage III, with
the mesh; where the mesh was refined, in x and t).  About 20 s.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from fem.open_cell import diagnostics, scene  # noqa: E402
from fem.open_cell.refine import AdaptSpec  # noqa: E402
from fem.open_cell.adaptive_run import AdaptiveRun  # noqa: E402
from fem.reports.convergence import Measure  # noqa: E402
from fem.core.output import pyplot, write_json, write_table  # noqa: E402


def frame_errors(measure: Measure, frames) -> list[float]:
    """Floored relative L1 error of R's cell averages per frame."""
    errs = []
    for f in frames:
        vx = np.stack([f.edges[:-1], f.edges[1:]], axis=1)
        e = measure.errors(f.edges, f.t, diagnostics.fe_cell_averages(vx, f.node_x, f.R),
                           diagnostics.fe_cell_averages(vx, f.node_x, f.h_tilde))
        errs.append(e["R"])
    return diagnostics.floored_relative([a for a, _ in errs], [b for _, b in errs])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/adaptive_open_cell")
    ap.add_argument("--base", type=int, default=50)
    ap.add_argument("--level", type=int, default=2)
    ap.add_argument("--tol", type=float, default=0.25)
    ap.add_argument("--every", type=int, default=8)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sc = scene.with_scheme(scene.load(HERE.parent / "runs" / "open_cell.toml"), cfl=0.6)
    measure = Measure(sc)
    times = [t for t in sc.output_times() if t > 0]
    runs = {"adaptive": AdaptSpec(args.base, args.level, args.tol, args.every),
            "base mesh": AdaptSpec(args.base, 0),
            "refined everywhere": AdaptSpec(args.base * 2 ** args.level, 0)}
    results, rows = {}, []
    for name, spec in runs.items():
        AdaptiveRun(sc, spec).run([0.01 * times[0]])                  # compile and load first
        r = AdaptiveRun(sc, spec).run(times)
        errs = frame_errors(measure, r.frames)
        results[name] = (r, errs)
        for k, f in enumerate(r.frames):
            rows.append({"run": name, "t": f.t, "cells": r.cells_at[k], "steps": r.steps_at[k],
                         "solve_s": r.solve_at[k], "rel_l1_R": errs[k]})
        print(f"{name:>20}: largest error {max(errs):.3e}, at t1 {errs[times.index(measure.events['t1'])]:.3e}; "
              f"{r.steps_at[-1]} steps, {r.regrids} regrids, {r.dofs_mean:.0f} dofs on average, "
              f"solve {r.solve_at[-1]:.2f} s, mass balance {r.mass_balance:.1e}")
    write_table(out, "frames", rows)
    summary = {name: {"largest_rel_l1_R": max(e), "rel_l1_R_t1": e[times.index(measure.events["t1"])],
                      "steps": r.steps_at[-1], "regrids": r.regrids, "dofs_mean": r.dofs_mean,
                      "cells_max": max(r.cells_at), "solve_s": r.solve_at[-1], "mass_balance": r.mass_balance}
               for name, (r, e) in results.items()}
    summary["spec"] = vars(args)
    write_json(out / "adaptive.json", summary)
    _plot(out / "adaptive.png", measure, results["adaptive"][0], times, args)
    print(f"wrote {out}/frames.csv, adaptive.json, adaptive.png")


def _plot(path: Path, measure: Measure, r, times, args) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    t1 = measure.events["t1"]
    for ax, k in zip(axes[:2], (times.index(t1), len(times) - 3)):
        f = r.frames[k]
        xs = np.linspace(0.0, f.edges[-1], 2001)
        ax.plot(xs, measure.reference[0](xs, f.t), color="0.6", lw=3, label="exact")
        ax.plot(f.node_x.ravel(), f.R.ravel(), "C0.-", ms=2, lw=0.8, label=f"adaptive DG-P1 ({len(f.edges) - 1} cells)")
        ax.plot(f.edges, np.zeros_like(f.edges), "k|", ms=6, label="cell edges")
        ax.set_title(f"t = {f.t:.1f}", fontsize=9)
        ax.set_xlabel("x / d")
        ax.set_ylabel("R / d")
        ax.legend(fontsize=8)
    ax = axes[2]
    L = r.frames[0].edges[-1]
    for (t0, levels), (t_next, _) in zip(r.meshes, r.meshes[1:] + [(times[-1], None)]):
        lv = np.asarray(levels)
        x0 = np.arange(len(lv)) * (L / len(lv))
        refined = lv > 0
        ax.bar(x0[refined], t_next - t0, width=L / len(lv), bottom=t0, align="edge",
               color=plt.cm.viridis(lv[refined] / max(args.level, 1)), linewidth=0)
    ax.set_xlim(0, L)
    ax.set_ylim(0, times[-1])
    ax.set_xlabel("x / d")
    ax.set_ylabel("t")
    ax.set_title(f"refined base cells (colour: level 1…{args.level}), {r.regrids} regrids", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
