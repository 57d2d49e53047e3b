"""The seed paper's Figs. 4b, 5b, 6b and 7: finite elements (markers) over the exact solution (lines).

    .venv/bin/python demos/seed_figures.py [--out results/seed_figures]

Parameters of the paper: v_uh = 3Γd, η = 0.1, L = 1000d (runs/open_cell.toml, DG-P1).
* Fig. 4b, Stage I: R(x) at t = 0.2, 0.4, 0.6, 0.8 and 1 × t₁;
* Fig. 5b, Stage II: R(x) from t_exit to t₂;
* Fig. 6b, Stage III: R(x) at t₂, t₂ + 0.05(t_end − t₂), t₂ + 0.2(t_end − t₂);
* Fig. 7: the outflow Q(0, t), linear profile against the constant velocity v = v_uh
  (runs/constant_velocity.toml), each against its exact curve.
Writes seed_figures.png, and seed_figures.csv / .json with the error of every frame.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fem.core.output import pyplot, write_table  # noqa: E402

FIGURES = {
    "4b": ["0.2*t1", "0.4*t1", "0.6*t1", "0.8*t1", "t1"],
    "5b": ["t_exit", "t_exit + 0.25*(t2 - t_exit)", "t_exit + 0.5*(t2 - t_exit)", "t_exit + 0.75*(t2 - t_exit)"],
    "6b": ["t2", "t2 + 0.05*(t_end - t2)", "t2 + 0.2*(t_end - t2)"],
}


def main(out: Path) -> list[dict]:
    from fem.core import analytic
    from fem.open_cell import scene
    from fem import run

    here = Path(__file__).resolve().parent
    times = [t for ts in FIGURES.values() for t in ts] + ["t_end"]
    lin = scene.load(here.parent / "runs" / "open_cell.toml")
    lin = dataclasses.replace(lin, output=dataclasses.replace(lin.output, times=tuple(times)))
    const = scene.load(here.parent / "runs" / "constant_velocity.toml")
    const = dataclasses.replace(const, output=dataclasses.replace(const.output, times=("t_end",)))
    r_lin, r_const = run(lin), run(const)
    cell = lin.open_cell()
    rows = []
    for fig, ts in FIGURES.items():
        for expr in ts:
            k = times.index(expr)
            e = r_lin.summary["open_cell"]["errors"][k]
            rows.append({"figure": fig, "time": expr, "t": e["t"], "rel_l1_R": e["rel_l1_R"], "linf_R": e["linf_R"]})
    q_err = {}
    for name, r, sc in (("linear", r_lin, lin), ("constant", r_const, const)):
        c = sc.open_cell()
        exact = analytic.outflow(c, r.outflow_t)
        q_err[name] = float(np.max(np.abs(r.outflow_Q0 - exact)) / np.max(exact))
        rows.append({"figure": "7", "time": f"Q(0,t) {name}", "t": float(r.outflow_t[-1]),
                     "rel_l1_R": None, "linf_R": q_err[name]})
    write_table(out, "seed_figures", rows)
    plot(r_lin, r_const, cell, const.open_cell(), times, out / "seed_figures.png")
    worst = max(r["rel_l1_R"] for r in rows if r["rel_l1_R"] is not None)
    print(f"largest frame error (rel. L1 of R) {worst:.2e}; outflow max error / peak: "
          f"linear {q_err['linear']:.2e}, constant {q_err['constant']:.2e}")
    return rows


def plot(r_lin, r_const, cell, cell_c, times, path) -> None:
    plt = pyplot()

    from fem.core import analytic

    fig, axes = plt.subplots(2, 2, figsize=(13, 9))
    xs = np.linspace(0, cell.L, 1500)
    for ax, (name, ts) in zip(axes.ravel(), FIGURES.items()):
        for j, expr in enumerate(ts):
            k = times.index(expr)
            t = r_lin.times[k]
            color = plt.cm.viridis(j / max(len(ts) - 1, 1))
            ax.plot(xs, analytic.R_closed(cell, xs, t), "-", color=color, lw=1.2, label=f"t = {t:.4g}")
            nodal, x = r_lin.frames["R"][k], r_lin.node_x
            every = max(1, len(x) // 60)
            ax.plot(x[::every, 0], nodal[::every, 0], "o", ms=3, mfc="none", color=color)
        ax.set(xlabel="x / d", ylabel="R / d", title=f"Fig. {name}: exact (lines), DG-P1 (markers)")
        ax.legend(fontsize=7)
    ax = axes[1, 1]
    for r, c, label, style in ((r_lin, cell, "linear profile", "k"), (r_const, cell_c, "constant v = v_uh", "tab:red")):
        t = np.linspace(0, r.outflow_t[-1], 800)
        ax.plot(t, analytic.outflow(c, t), "-", color=style, lw=1.2, label=f"{label}, exact")
        every = max(1, len(r.outflow_t) // 80)
        ax.plot(r.outflow_t[::every], r.outflow_Q0[::every], "o", ms=3, mfc="none", color=style, label=f"{label}, DG-P1")
    ax.set(xlabel="t Γ", ylabel="Q(0, t) / Γd²", title="Fig. 7: outflow at the bottom of the cell")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/seed_figures")
    main(Path(p.parse_args().out))
