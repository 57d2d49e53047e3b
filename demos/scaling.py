"""The scaling law of the crest: R_max against L for L = 10²…10⁵ d and α ∈ {0, 1, 3/2}.

    .venv/bin/python demos/scaling.py [--out results/scaling] [--cells 1000]

Power-law velocity v = Γd^{1−α}(R + d)^α (α = 0 is the constant velocity Γd, α = 1
the linear profile), v_uh = 3Γd, η = 0.1.  For each L the FE run (DG-P1, SSP-RK3, a
uniform mesh of `cells` cells, so h/L is fixed and R_max's relative error is the
same at every scale) goes to 1.1 t₁, and R_max is the largest R met in any step.
Reported next to it: the exact R_max of the characteristics, the seed's estimate
((α+1)ηv_uh L/(Γd^{1−α}))^{1/(α+1)}, and for α = 1 the full Eq. (Rmax).  The
exponents are least-squares slopes of log R_max against log L over the top
decade (the asymptotic regime) and over the whole range.
Writes scaling.csv, scaling.json (with the fitted exponents) and scaling.png.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fem.core.output import pyplot, write_table  # noqa: E402

LENGTHS = (1e2, 3e2, 1e3, 3e3, 1e4, 3e4, 1e5)
ALPHAS = (0.0, 1.0, 1.5)
ETA, V_UH = 0.1, 3.0


def scene_for(alpha: float, L: float, cells: int):
    from fem.open_cell import scene

    return scene.from_dict({
        "model": {"velocity": "power", "alpha": alpha, "d": 1.0, "gamma": 1.0, "v_uh": V_UH, "eta": ETA},
        "cell": {"L": L}, "mesh": {"cells": cells},
        "scheme": {"family": "dg", "degree": 1, "ts": "ssp", "cfl": 0.5},
        "output": {"times": ["1.1*t1"], "fields": False}}, name=f"scaling_a{alpha:g}_L{L:g}")


def slope(L, R) -> float:
    return float(np.polyfit(np.log(L), np.log(R), 1)[0])


def main(out: Path, cells: int) -> dict:
    from fem.core import analytic
    from fem import run

    rows = []
    for alpha in ALPHAS:
        for L in LENGTHS:
            sc = scene_for(alpha, L, cells)
            exact = analytic.events(sc.open_cell())["R_max"]
            r = run(sc)
            fe = r.summary["open_cell"]["measured"]["R_max"]
            seed = ((alpha + 1) * ETA * V_UH * L) ** (1 / (alpha + 1))
            full = (-1 - V_UH + np.sqrt((1 + V_UH) ** 2 + 2 * L * ETA * V_UH)) if alpha == 1 else None
            rows.append({"alpha": alpha, "L": L, "R_max_fe": fe, "R_max_exact": exact, "rel_err": (fe - exact) / exact,
                         "R_max_seed_estimate": seed, "R_max_eq_Rmax": full, "solve_s": r.summary["wall_s"]["solve"]})
            print(f"alpha {alpha:3g}  L {L:8.0f}  R_max FE {fe:10.4f}  exact {exact:10.4f}  "
                  f"rel err {rows[-1]['rel_err']:+.2e}  seed estimate {seed:10.4f}", flush=True)
    fits = {}
    for alpha in ALPHAS:
        sel = [r for r in rows if r["alpha"] == alpha]
        L = np.array([r["L"] for r in sel])
        top = L >= 1e4
        fits[f"{alpha:g}"] = {
            "seed_exponent": 1 / (alpha + 1),
            "fe_exponent_top_decade": slope(L[top], [r["R_max_fe"] for r, t in zip(sel, top) if t]),
            "exact_exponent_top_decade": slope(L[top], [r["R_max_exact"] for r, t in zip(sel, top) if t]),
            "fe_exponent_all": slope(L, [r["R_max_fe"] for r in sel]),
            "exact_exponent_all": slope(L, [r["R_max_exact"] for r in sel]),
            "max_rel_err_fe": max(abs(r["rel_err"]) for r in sel),
        }
        print(f"alpha {alpha:g}: exponent FE {fits[f'{alpha:g}']['fe_exponent_top_decade']:.4f} (top decade), "
              f"exact {fits[f'{alpha:g}']['exact_exponent_top_decade']:.4f}, seed {1 / (alpha + 1):.4f}")
    write_table(out, "scaling", rows, {"runs": rows, "exponents": fits})
    plot(rows, fits, out / "scaling.png")
    return fits


def plot(rows, fits, path) -> None:
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(7, 5))
    for alpha, color in zip(ALPHAS, ("tab:red", "k", "tab:blue")):
        sel = [r for r in rows if r["alpha"] == alpha]
        L = [r["L"] for r in sel]
        f = fits[f"{alpha:g}"]
        ax.loglog(L, [r["R_max_exact"] for r in sel], "-", color=color,
                  label=f"α = {alpha:g}: exact (slope {f['exact_exponent_top_decade']:.3f})")
        ax.loglog(L, [r["R_max_fe"] for r in sel], "o", mfc="none", color=color,
                  label=f"α = {alpha:g}: DG-P1 (slope {f['fe_exponent_top_decade']:.3f})")
        ax.loglog(L, [r["R_max_seed_estimate"] for r in sel], ":", color=color,
                  label=f"α = {alpha:g}: seed estimate (slope {1 / (alpha + 1):.3f})")
    ax.set(xlabel="L / d", ylabel="R_max / d", title="crest height against cell length (v_uh = 3Γd, η = 0.1)")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/scaling")
    p.add_argument("--cells", type=int, default=1000)
    a = p.parse_args()
    main(Path(a.out), a.cells)
