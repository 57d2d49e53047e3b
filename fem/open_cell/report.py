"""report.png of a run: R(x) at the output times (FE over analytic) and Q(0, t)."""
from __future__ import annotations

import numpy as np


def plot_run(result, cell, path) -> None:
    from fem.core.output import pyplot

    plt = pyplot()

    from fem.core import analytic

    reference = analytic.reference_for(result.scene, cell)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 4.8))
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(result.times)))
    xs = np.linspace(0.0, cell.L, 2001)
    for k, t in enumerate(result.times):
        nodal = result.frames["R"][k]
        nx = result.vertex_x if nodal.shape[1] == 1 else result.node_x
        if nodal.shape[1] == 1:
            nodal = np.repeat(nodal, 2, axis=1)
        if reference is not None:
            ax1.plot(xs, reference[0](xs, t), color=colors[k], lw=1.0)
        ax1.plot(nx.ravel(), nodal.ravel(), ".", ms=1.5, color=colors[k], label=f"t = {t:.4g}")
    ax1.set_xlabel("x / d")
    ax1.set_ylabel("R / d")
    c = result.summary["open_cell"]
    label = f"{c['scheme'].upper()}-P{c['degree']}"
    ax1.set_title(f"R(x, t): {label} (dots)" + (", exact (lines)" if reference is not None else ""))
    ax1.legend(fontsize=7, ncol=2)
    t, q = result.outflow_t, result.outflow_Q0
    if reference is not None:
        ta = np.linspace(0.0, t[-1], 600)
        ax2.plot(ta, analytic.outflow(cell, ta), "k-", lw=1.0, label="exact")
        ax2.axvline(c["analytic"]["t_exit"], color="gray", lw=0.6, ls=":")
    ax2.plot(t, q, "r--", lw=1.0, label="finite elements")
    ax2.set_xlabel("t Γ")
    ax2.set_ylabel("Q(0, t) / Γd²")
    ax2.set_title("outflow at the bottom of the cell")
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
