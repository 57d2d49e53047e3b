"""Refinement study of the interpolated model: every frame, and the comparison's figures.

    .venv/bin/python demos/interpolated_refinement.py [--out results/interpolated_refinement]
                                                      [--cells 1000,2000,4000] [--xi 1,3,10]

For ξ' ∈ {1, 3, 10} d, runs/interpolated.toml (DG-P1, SSP-RK3, CFL 0.5, the dead zone)
runs on each mesh to 1.5 t_end, with the delivered scene's output times and 1.5 t_end.
Each run is compared with the finest one (4× the delivered 1000 cells by default):

* per output frame, the relative L1 difference of R and of h̃ (floored at 5% of the
  largest norm, as everywhere in fem);
* the comparison report's figures (demos/compare_models.py): R_max, t_end, the total
  outflow, where the front stops and the mean final slope above it.

For contrast, the delivered mesh also runs without the dead zone (`scheme.dead_zone =
false`): its edge lags like a pulled front.  Writes frames.csv, figures.csv,
refinement.json and refinement.png; about 25 minutes on 2 cores.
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

from fem.core.output import pyplot, write_json, write_table  # noqa: E402

FIGURES = ("R_max", "t_end", "outflow_total", "front_stop", "mean_slope_above_front")


def _compare_models():
    spec = importlib.util.spec_from_file_location("compare_models", HERE / "compare_models.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def scene_for(xi: float, cells: int, dead_zone: bool = True):
    from fem.open_cell import scene

    sc = scene.load(HERE.parent / "runs" / "interpolated.toml", [f"model.xi_prime={xi}", f"mesh.cells={cells}",
                                                 f"scheme.dead_zone={str(dead_zone).lower()}",
                                                 "output.resolution_check=false", "output.spacetime_rows=0"])
    return dataclasses.replace(sc, output=dataclasses.replace(sc.output, times=tuple(sc.output.times) + ("1.5*t_end",)))


def frame_differences(r, ref) -> dict:
    from fem.open_cell.resolution import relative_l1_per_frame

    return {name: relative_l1_per_frame(r, ref, name) for name in ("R", "h_tilde")}


def main(out: Path, cells=(1000, 2000, 4000), xis=(1.0, 3.0, 10.0)) -> dict:
    from fem import run

    measure = _compare_models().measure
    frames, figures, runs = [], [], {}
    cases = [(xi, n, True) for xi in xis for n in cells] + [(3.0, cells[0], False)]
    for xi, n, dz in cases:
        sc = scene_for(xi, n, dz)
        t0 = time.perf_counter()
        r = run(sc)
        wall = time.perf_counter() - t0
        runs[(xi, n, dz)] = r
        f = measure(r, sc.model.eta, sc.cell.L)
        figures.append({"xi_prime": xi, "cells": n, "dead_zone": dz, "wall_s": wall, **f})
        print(f"xi' = {xi:g}, {n} cells{'' if dz else ', no dead zone'}: {wall:.0f} s, front stops at "
              f"{f['front_stop']:.1f}, outflow {f['outflow_total']:.1f}", flush=True)
    finest = max(cells)
    for row in figures:
        ref = runs[(row["xi_prime"], finest, True)]
        r = runs[(row["xi_prime"], row["cells"], row["dead_zone"])]
        ref_fig = next(f for f in figures if f["xi_prime"] == row["xi_prime"] and f["cells"] == finest
                       and f["dead_zone"])
        for k in FIGURES:
            row[f"rel_diff_{k}"] = abs(row[k] - ref_fig[k]) / abs(ref_fig[k]) if ref_fig[k] else abs(row[k])
        if row["cells"] == finest and row["dead_zone"]:
            continue
        diffs = frame_differences(r, ref)
        for j, t in enumerate(r.times):
            frames.append({"xi_prime": row["xi_prime"], "cells": row["cells"], "dead_zone": row["dead_zone"],
                           "reference_cells": finest, "t": t, "expression": r.scene.output.times[j],
                           "rel_l1_R": diffs["R"][j], "rel_l1_h_tilde": diffs["h_tilde"][j]})
    write_table(out, "frames", frames)
    write_table(out, "figures", figures)
    worst = {f"{xi:g}": max(max(f["rel_l1_R"], f["rel_l1_h_tilde"]) for f in frames
                            if f["xi_prime"] == xi and f["cells"] == cells[0] and f["dead_zone"]) for xi in xis}
    write_json(out / "refinement.json", {"cells": list(cells), "xi_primes": list(xis),
                                         "worst_frame_difference_delivered_mesh": worst,
                                         "frames": frames, "figures": figures})
    plot(frames, runs, cells, out / "refinement.png")
    return {"frames": frames, "figures": figures, "worst": worst}


def plot(frames, runs, cells, path) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    ax = axes[0]
    styles = {1.0: "tab:red", 3.0: "tab:blue", 10.0: "tab:green"}
    for (xi, n, dz) in sorted({(f["xi_prime"], f["cells"], f["dead_zone"]) for f in frames}):
        rows = [f for f in frames if (f["xi_prime"], f["cells"], f["dead_zone"]) == (xi, n, dz)]
        t = [f["t"] for f in rows]
        err = [max(f["rel_l1_R"], f["rel_l1_h_tilde"]) for f in rows]
        ax.semilogy(t, np.maximum(err, 1e-8), "o-" if dz else "x--", color=styles.get(xi, "k"),
                    lw=1.0, ms=3, alpha=1.0 if n == cells[0] else 0.5,
                    label=f"ξ' = {xi:g}, {n} cells" + ("" if dz else ", no dead zone"))
    ax.axhline(0.01, color="k", lw=0.8, ls=":")
    ax.set(xlabel="t Γ", ylabel=f"rel. L1 difference from {max(cells)} cells (max of R, h̃)",
           title="every output frame against the finest mesh")
    ax.legend(fontsize=7)
    ax = axes[1]
    for key, label, ls in (((3.0, max(cells), True), f"{max(cells)} cells", "-"),
                           ((3.0, cells[0], True), f"{cells[0]} cells", "--"),
                           ((3.0, cells[0], False), f"{cells[0]} cells, no dead zone", ":")):
        r = runs[key]
        for k, t in enumerate(r.times):
            if r.scene.output.times[k] in ("t1", "0.5*(t_exit + t2)", "t2", "t2 + 0.2*(t_end - t2)"):
                ax.plot(r.node_x.ravel(), r.frames["R"][k].ravel(), ls, lw=1.0,
                        color={"t1": "tab:blue", "0.5*(t_exit + t2)": "tab:orange", "t2": "tab:green"}.get(
                            r.scene.output.times[k], "tab:red"),
                        label=f"{label}, t = {t:.4g}" if k and ls != "--" else None)
    ax.set(xlabel="x / d", ylabel="R / d", title="ξ' = 3: R at t₁, ½(t_exit + t₂), t₂, t₂ + 0.2(t_end − t₂)")
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/interpolated_refinement")
    p.add_argument("--cells", default="1000,2000,4000")
    p.add_argument("--xi", default="1,3,10")
    a = p.parse_args()
    main(Path(a.out), tuple(int(c) for c in a.cells.split(",")), tuple(float(x) for x in a.xi.split(",")))
