"""The seed's question on a real heap: the saturated against the interpolated exchange on the seeded cone.

    .venv/bin/python demos/seeded_models.py [--out results/seeded_models] [--cell 2.5]

`runs/seeded_cone.toml` (a cone of radius 100 d seeded with R0 = 10 d) run twice on the same mesh: with
the interpolated exchange E(R) = v_uh R/(R + ξ') (the scene) and with the saturated E = v_uh.  For each,
the ring means of R and of h − θ_n (L − r) at the output times, beside the coupled radial reduction
(fem.table.radial.seeded_cone, 4000 annuli).  Writes seeded_models.csv/.json and seeded_models.png
(docs/2d.md shows it).
"""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from fem.core import output as io, scene_file
from fem.table import radial
from fem.table import run as table_run
from fem.table import scene as table_scene

REPO = Path(__file__).resolve().parent.parent
log = logging.getLogger("seeded_models")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/seeded_models")
    p.add_argument("--cell", type=float, default=2.5)
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, runs = [], {}
    for exchange in ("interpolated", "saturated"):
        data = scene_file.read_toml(REPO / "runs" / "seeded_cone.toml")
        data["table"]["cell_size"] = args.cell
        data["model"]["exchange"] = exchange
        if exchange == "saturated":
            data["model"].pop("xi_prime")             # the saturated law has no ξ'
        sc = table_scene.from_dict(data, name=f"seeded_cone-{exchange}")
        r = table_run.run(sc)
        L = float(sc.table.size[0])
        times = [float(t) for t in r.times]
        ref = radial.seeded_cone(sc.table_model(), L, times, 10.0, cells=4000)
        s = r.surface
        c = s.X[s.cells_h].mean(axis=1)
        rc = np.hypot(c[:, 0], c[:, 1])
        rv = np.hypot(s.X[:, 0], s.X[:, 1])
        edges = np.linspace(0.0, L, 41)
        mid = 0.5 * (edges[1:] + edges[:-1])
        ring = np.clip(np.searchsorted(edges, rc, side="right") - 1, 0, len(mid) - 1)
        vring = np.clip(np.searchsorted(edges, rv, side="right") - 1, 0, len(mid) - 1)
        area = np.bincount(ring, s.areas_cell, len(mid))
        prof = []
        for k, t in enumerate(times):
            Rm = np.bincount(ring, s.areas_cell * s.cell_means(r.frames["R"][k]), len(mid)) / area
            hm = np.bincount(vring, r.frames["h"][k] - sc.theta_n * (L - rv), len(mid)) / np.bincount(vring, None, len(mid))
            prof.append((Rm, hm))
            for j in range(len(mid)):
                rows.append({"exchange": exchange, "t": t, "r": mid[j], "R_ring_mean": Rm[j], "h_excess_ring_mean": hm[j],
                             "R_reference": float(ref.at(k, np.array([mid[j]]))[0]),
                             "h_excess_reference": float(ref.h_at(k, np.array([mid[j]]))[0] - sc.theta_n * (L - mid[j]))})
        runs[exchange] = (times, mid, prof, ref, sc, r.summary)
        log.info("%s: %d steps, %.1f s", exchange, r.summary["steps"], r.summary["wall_s"]["solve"])
    io.write_table(out, "seeded_models", rows, {ex: {"steps": v[5]["steps"], "mass_balance": v[5]["mass_balance"],
                                                      "stage_evaluations": v[5]["table"]["stage_evaluations"]}
                                                 for ex, v in runs.items()})
    plt = io.pyplot()
    fig, ax = plt.subplots(2, 2, figsize=(12, 7), layout="constrained", sharex=True)
    for col, exchange in enumerate(("saturated", "interpolated")):
        times, mid, prof, ref, sc, _ = runs[exchange]
        rr = 0.5 * (ref.nodes[1:] + ref.nodes[:-1])
        for k, t in enumerate(times):
            line, = ax[0, col].plot(rr, ref.R[k], lw=1.0)
            ax[0, col].plot(mid, prof[k][0], "o", ms=3, color=line.get_color(), label=f"t = {t:g}")
            ax[1, col].plot(ref.nodes, ref.h[k] - sc.theta_n * (float(sc.table.size[0]) - ref.nodes), lw=1.0,
                            color=line.get_color())
            ax[1, col].plot(mid, prof[k][1], "o", ms=3, color=line.get_color())
        ax[0, col].set_title(f"{exchange} exchange: R (ring means, dots; radial reduction, lines)")
        ax[1, col].set_title("h − θ_n (L − r): the excess slope left behind")
        ax[1, col].set_xlabel("r [d]")
        ax[0, col].legend(fontsize=8)
    ax[0, 0].set_ylabel("R [d]")
    ax[1, 0].set_ylabel("h − θ_n (L − r) [d]")
    fig.savefig(out / "seeded_models.png", dpi=90)
    plt.close(fig)
    log.info("wrote %s", out)


if __name__ == "__main__":
    main()
