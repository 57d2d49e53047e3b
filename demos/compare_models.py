"""Saturated against interpolated exchange, side by side on the same mesh and scheme.

    .venv/bin/python demos/compare_models.py [--out results/compare] [--cells 1000]

The interpolated exchange E(R) = v_uh R/(R + ξ') is compared with the saturated
E = v_uh for ξ' ∈ {1, 3, 10} d, with the same seed layer R(x, 0) = R₀ = 10 d in
both, on runs/interpolated.toml's mesh and scheme (DG-P1, SSP-RK3; the interpolated runs
keep R ≡ 0 above their exact edge, fem/dead_zone.py).  Each run goes to 1.5 × t_end of
the saturated stages.  demos/interpolated_refinement.py shows that these figures are
within 1% of a 4× finer mesh.  Measured:

* R_max, when and where it is reached;
* t_end, the first time after the peak when ∫R dx < 1e-6 × its maximum;
* the total outflow ∫Q(R(0, t)) dt;
* where the uphill front stops: the first x, from the bottom, where the final
  h̃ exceeds 10⁻³ηL (x = L: the heap relaxed to θ_n everywhere);
* the mean final slope above that point, h̃(L)/(L − x_stop), and the final slope
  profile (plotted);
* for the interpolated runs, their own resolution verdict (fem/resolution.py).

Writes compare.csv, compare.json and compare.png.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fem.core.output import pyplot, write_table  # noqa: E402

XI_PRIMES = (1.0, 3.0, 10.0)
SNAPSHOTS = ("0.5*t1", "t1", "t_exit", "0.5*(t_exit + t2)", "t2", "t2 + 0.2*(t_end - t2)", "1.5*t_end")


def setup(cells: int):
    from fem.open_cell import scene

    base = scene.load(Path(__file__).resolve().parents[1] / "runs" / "interpolated.toml")
    base = dataclasses.replace(base, mesh=dataclasses.replace(base.mesh, cells=cells),
                               output=dataclasses.replace(base.output, times=SNAPSHOTS))
    cases = {"saturated": dataclasses.replace(base, model=dataclasses.replace(base.model, exchange="saturated"))}
    for xi in XI_PRIMES:
        cases[f"interpolated xi'={xi:g}"] = dataclasses.replace(base, model=dataclasses.replace(base.model, xi_prime=xi))
    return cases


def measure(r, eta: float, L: float) -> dict:
    m = r.summary["open_cell"]["measured"]
    t, integral = r.outflow_t, r.R_integral
    peak = int(np.argmax(integral))
    below = np.flatnonzero(integral[peak:] < 1e-6 * integral[peak])
    t_end = float(t[peak + below[0]]) if len(below) else float("nan")
    h = r.frames["h_tilde"][-1]
    x = r.node_x if h.shape[1] > 1 else r.vertex_x
    raised = np.flatnonzero(h.max(axis=1) > 1e-3 * eta * L)
    front = float(x[raised[0], 0]) if len(raised) else L
    h_top = h[-1, -1]
    return {"R_max": m["R_max"], "t_R_max": m["t_R_max"], "x_R_max": m["x_R_max"], "t_end": t_end,
            "outflow_total": m["outflow_total"], "front_stop": front,
            "mean_slope_above_front": (h_top / (L - front)) if front < L else 0.0, "mass_balance": r.summary["mass_balance"],
            "R_min": m["R_min"], "solve_s": r.summary["wall_s"]["solve"],
            "verdict": (r.summary["open_cell"].get("resolution") or {}).get("verdict", "analytic stages")}


def main(out: Path, cells: int) -> list[dict]:
    from fem import run

    rows, results = [], {}
    for label, sc in setup(cells).items():
        r = run(sc)
        results[label] = r
        rows.append({"model": label, **measure(r, sc.model.eta, sc.cell.L)})
        print(f"{label:<22} R_max {rows[-1]['R_max']:8.4f} at t {rows[-1]['t_R_max']:8.3f}, x {rows[-1]['x_R_max']:7.1f}"
              f"  t_end {rows[-1]['t_end']:8.1f}  outflow {rows[-1]['outflow_total']:9.1f}"
              f"  front stops at x = {rows[-1]['front_stop']:7.1f}", flush=True)
    write_table(out, "compare", rows)
    plot(results, out / "compare.png")
    return rows


def plot(results, path) -> None:
    plt = pyplot()

    fig, axes = plt.subplots(2, 2, figsize=(13, 8.5))
    colors = dict(zip(results, ["k", "tab:red", "tab:blue", "tab:green"]))
    sat = results["saturated"]
    for k in (1, 3, 5):
        for label, r in results.items():
            if label not in ("saturated", "interpolated xi'=3"):
                continue
            nodal = r.frames["R"][k]
            x = r.node_x if nodal.shape[1] > 1 else r.vertex_x
            axes[0, 0].plot(x.ravel(), nodal.ravel(), "-" if label == "saturated" else "--", color=colors[label],
                            lw=1.0, label=f"{label}, t = {r.times[k]:.4g}" if True else None)
    axes[0, 0].set(xlabel="x / d", ylabel="R / d", title="R snapshots: saturated (solid), interpolated ξ' = 3 (dashed)")
    axes[0, 0].legend(fontsize=7)
    for label, r in results.items():
        axes[0, 1].plot(r.outflow_t, r.outflow_Q0, color=colors[label], lw=1.0, label=label)
        h = r.frames["h_tilde"][-1]
        x = r.node_x if h.shape[1] > 1 else r.vertex_x
        axes[1, 0].plot(x.ravel(), h.ravel(), color=colors[label], lw=1.0, label=label)
        slope = (h[:, -1] - h[:, 0]) / (x[:, -1] - x[:, 0])
        axes[1, 1].plot(0.5 * (r.vertex_x[:, 0] + r.vertex_x[:, 1]), slope, color=colors[label], lw=1.0, label=label)
    axes[0, 1].set(xlabel="t Γ", ylabel="Q(0, t) / Γd²", title="outflow at x = 0", xlim=(0, sat.times[-1] * 0.6))
    axes[1, 0].set(xlabel="x / d", ylabel="h̃ / d", title=f"final static profile h̃ (t = {sat.times[-1]:.4g})")
    axes[1, 1].set(xlabel="x / d", ylabel="θ − θ_n", title="final slope above neutral")
    for ax in axes.ravel()[1:]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/compare")
    p.add_argument("--cells", type=int, default=1000)
    a = p.parse_args()
    main(Path(a.out), a.cells)
