"""The 2-D verification figures of docs/2d.md, for the default finite-volume layer ("fv") and the DG
layers ("dg-p0", "dg-p1"): the strip at three angles and its ladder, the cone against its radial
reduction, the equilibria of the open table, the seeded cone under the interpolated exchange, and the
delivered scenes.

    .venv/bin/python demos/table_figures.py [--out results/table_figures] [--quick]

Writes figures.json, strip.csv, cone.csv, rain.csv, seeded.csv and table_figures.png (about 12 minutes on
2 cores; --quick: the small cases only).
"""
from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

from fem.table import exact as exact2d, run as table_run
from fem.table import scene as table_scene
from fem.table import stepper as table_stepper
from fem.core import output as io

log = logging.getLogger("table_figures")
REPO = Path(__file__).resolve().parent.parent


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/table_figures")
    p.add_argument("--quick", action="store_true")
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    figures: dict = {}

    strip_rows = []
    strip_cases = [("fv", a, c) for a in (0.0, 30.0, 45.0) for c in ((2.5, 1.77, 1.25) if a == 30.0 else (2.5,))]
    strip_cases += [("dg-p0", a, c) for a in (0.0, 30.0, 45.0) for c in ((2.5, 1.77, 1.25) if a == 30.0 else (1.25,))]
    strip_cases += [("dg-p1", 30.0, 1.25)]
    for scheme, angle, cell in strip_cases:
                layer, degree = SCHEMES[scheme]
                t0 = time.perf_counter()
                r, err = exact2d.strip_errors(exact2d.strip_scene(angle, cell, degree, layer=layer))
                strip_rows.append({"scheme": scheme, "angle": angle, "cell": cell, "triangles": r.summary["table"]["triangles"],
                                   "steps": r.summary["steps"], "wall_s": time.perf_counter() - t0,
                                   "rel_l1_R_t1": err[0, 0], "rel_l1_R_t2": err[1, 0],
                                   "rel_l1_h_t1": err[0, 1], "rel_l1_h_t2": err[1, 1],
                                   "mass_balance": r.summary["mass_balance"], "min_R": r.summary["table"]["min_R"]})
                log.info("strip %s", strip_rows[-1])
    io.write_table(out, "strip", strip_rows)
    for scheme in ("fv", "dg-p0"):
        ladder = [row for row in strip_rows if row["angle"] == 30.0 and row["scheme"] == scheme]
        figures[f"strip_rate_t1_{scheme}"] = float(np.polyfit(np.log([r["cell"] for r in ladder]),
                                                              np.log([r["rel_l1_R_t1"] for r in ladder]), 1)[0])

    cone_rows = []
    cone_ladders = {"fv": (3.0, 2.12, 1.5, 1.06), "dg-p0": (3.0, 2.12, 1.5),
                    "dg-p1": (2.12, 1.5) if args.quick else (2.12, 1.5, 1.06)}
    for scheme, cells in cone_ladders.items():
        layer, degree = SCHEMES[scheme]
        for cell in cells:
            t0 = time.perf_counter()
            r, ref, errs, eh = exact2d.cone_errors(exact2d.cone_scene(cell, degree, layer=layer))
            cone_rows.append({"scheme": scheme, "cell": cell, "triangles": r.summary["table"]["triangles"],
                              "steps": r.summary["steps"], "wall_s": time.perf_counter() - t0,
                              **{f"rel_l1_R_{k}": e for k, e in enumerate(errs)},
                              "rel_l1_h_last": eh, "mass_balance": r.summary["mass_balance"]})
            log.info("cone %s", cone_rows[-1])
            if scheme == "fv":
                cone_last = (r, ref, cell)                # the pictured cone: the default, the finest cell
    io.write_table(out, "cone", cone_rows)
    figures["cone_times"] = [float(t) for t in cone_last[0].times]
    for scheme in cone_ladders:
        rows = [c for c in cone_rows if c["scheme"] == scheme]
        figures[f"cone_rates_{scheme}"] = [float(np.polyfit(np.log([c["cell"] for c in rows]),
                                                            np.log([c[f"rel_l1_R_{k}"] for c in rows]), 1)[0])
                                           for k in range(len(figures["cone_times"]))]

    rain_rows = []
    for scheme in ("fv", "dg-p0"):
        for cell in ((2.0,) if args.quick else (2.0, 1.41, 1.0)):
            t0 = time.perf_counter()
            res = table_run.run(_with_layer(exact2d.rain_scene(cell=cell), scheme))
            rain_rows.append({"scheme": scheme, "cell": cell, "triangles": res.summary["table"]["triangles"],
                              "steps": res.summary["steps"], "wall_s": time.perf_counter() - t0,
                              **exact2d.rain_equilibrium(res), "mass_balance": res.summary["mass_balance"]})
            log.info("rain %s", rain_rows[-1])
    io.write_table(out, "rain", rain_rows)
    figures["rain_well_balanced"] = exact2d.equilibrium_drift(
        table_run.run(exact2d.rain_scene()), duration=20.0)                 # L/(Γd), L = 20 d
    for scheme, cell in (("fv", 2.0), ("dg-p0", 2.0)):
        figures[f"poured_small_{scheme}_{cell:g}"] = exact2d.poured_equilibrium(
            table_run.run(_with_layer(exact2d.poured_scene(cell=cell), scheme)), source_radius=4.0)
    res = table_run.run(exact2d.poured_scene(cell=1.0))
    figures["poured_small"] = exact2d.poured_equilibrium(res, source_radius=4.0)
    figures["poured_well_balanced"] = exact2d.equilibrium_drift(res, duration=20.0)
    figures["poured_exact_start"] = _exact_start(res)
    figures["seeded"] = _seeded(out, (5.0, 2.5))
    log.info("well-balanced: rain %s, poured %s, from the exact state %s", figures["rain_well_balanced"],
             figures["poured_well_balanced"], figures["poured_exact_start"])

    if not args.quick:
        for name in ("cone", "pour_disc", "seeded_cone"):
            sc = table_scene.load(REPO / "runs" / f"{name}.toml")
            t0 = time.perf_counter()
            res = table_run.run(sc)
            s = res.summary
            figures[f"scene_{name}"] = {"triangles": s["table"]["triangles"], "steps": s["steps"],
                                        "wall_s": time.perf_counter() - t0, "mass_balance": s["mass_balance"],
                                        "min_R": s["table"]["min_R"], "outflow": s["table"]["outflow"],
                                        "t_final": s["t_reached"],
                                        "stage_evaluations": s["table"]["stage_evaluations"]}
            if name == "pour_disc":
                figures["pour_equilibrium"] = exact2d.poured_equilibrium(res, source_radius=6.0)
                figures["pour_well_balanced"] = exact2d.equilibrium_drift(res, duration=50.0)
            log.info("%s %s", name, figures[f"scene_{name}"])
    io.write_json(out / "figures.json", figures)
    _plot(out, strip_rows, cone_rows, cone_last)
    log.info("wrote %s", out)


SCHEMES = {"fv": ("fv", 0), "dg-p0": ("dg", 0), "dg-p1": ("dg", 1)}


def _with_layer(sc, scheme: str):
    import dataclasses

    layer, degree = SCHEMES[scheme]
    return dataclasses.replace(sc, scheme=dataclasses.replace(sc.scheme, layer=layer, degree=degree))


def _seeded(out: Path, cells) -> dict:
    """runs/seeded_cone.toml (the interpolated exchange, R0 = 10 d) on each cell size, with and without the
    drained set: R against the coupled radial reduction at every output time, the largest R in the drained
    apex r < v(0) t − 3 cells, and the frames of the two cell sizes against each other."""
    from fem.table import radial

    sc0 = table_scene.load(REPO / "runs" / "seeded_cone.toml")
    times = [float(t) for t in sc0.output.times]
    ref = radial.seeded_cone(sc0.table_model(), float(sc0.table.size[0]), times, 10.0, cells=4000)
    rows, frames = [], {}
    for cell in cells:
        for dead_zone in (True, False):
            sc = table_scene.load(REPO / "runs" / "seeded_cone.toml",
                                  [f"table.cell_size={cell}", f"scheme.dead_zone={'true' if dead_zone else 'false'}"])
            t0 = time.perf_counter()
            r = table_run.run(sc)
            s = r.surface
            c = s.X[s.cells_h].mean(axis=1)
            rc = np.hypot(c[:, 0], c[:, 1])
            means = [s.cell_means(R) for R in r.frames["R"]]
            if dead_zone:
                frames[cell] = (c, s.areas_cell, means)
            for k, (t, R) in enumerate(zip(times, means)):
                exact = ref.at(k, rc)
                rows.append({"cell": cell, "dead_zone": dead_zone, "t": t, "triangles": r.summary["table"]["triangles"],
                             "steps": r.summary["steps"], "wall_s": time.perf_counter() - t0,
                             "rel_l1_R": float(np.sum(s.areas_cell * np.abs(R - exact)) /
                                               max(np.sum(s.areas_cell * exact), 1e-300)),
                             "drained_apex_max_rel": float(np.max(R[rc < t - 3 * cell], initial=0.0) / max(R.max(), 1e-300)),
                             "mass_balance": r.summary["mass_balance"]})
            log.info("seeded %s", rows[-1])
    io.write_table(out, "seeded", rows)
    return {"rows": rows, "coarse_vs_fine": _frames_apart(frames[cells[0]], frames[cells[1]])}


def _frames_apart(coarse, fine) -> list:
    """The area-weighted L1 distance of the coarse frames from the fine ones (the fine triangles' means
    averaged over each coarse triangle's nearest centroids), each floored at 5% of the largest mass."""
    from scipy.spatial import cKDTree

    (cc, ca, cm), (fc, fa, fm) = coarse, fine
    owner = cKDTree(cc).query(fc)[1]
    top = max(float(np.sum(ca * m)) for m in cm)
    out = []
    for mc, mf in zip(cm, fm):
        mass = np.bincount(owner, fa * mf, len(cc))
        area = np.bincount(owner, fa, len(cc))
        fine_on_coarse = np.divide(mass, area, out=np.zeros(len(cc)), where=area > 0)
        out.append(float(np.sum(ca * np.abs(mc - fine_on_coarse)) / max(float(np.sum(ca * mc)), 0.05 * top)))
    return out


def _exact_start(res) -> dict:
    """The poured disc started at the exact equilibrium, run for L/(Γd): its distance to the scheme's
    equilibrium (where `res` ended) at the start and at the end."""
    sc, surf = res.scene, res.surface
    h0, R0 = exact2d.poured_exact_state(surf, sc, source_radius=4.0)
    st = table_stepper.TableStepper(surf, h0, R0, sc.scheme.step_fraction)
    st.advance_to(sc.table.size[0])
    h, R, _ = st.state
    h_eq, R_eq = res.frames["h"][-1], surf.cell_means(res.frames["R"][-1])
    d_h = [exact2d.rel_l1(surf.lumped, x, h_eq) for x in (h0, h)]
    d_R = [exact2d.rel_l1(surf.areas_cell, surf.cell_means(x), R_eq) for x in (R0, R)]
    return {"h_start": d_h[0], "h_end": d_h[1], "R_start": d_R[0], "R_end": d_R[1]}


def _plot(out: Path, strip_rows, cone_rows, cone_last) -> None:
    plt = io.pyplot()
    fig, ax = plt.subplots(1, 3, figsize=(16, 4.8), layout="constrained")
    for scheme, mark in (("fv", "o"), ("dg-p0", "s")):
        ladder = [r for r in strip_rows if r["angle"] == 30.0 and r["scheme"] == scheme]
        ax[0].loglog([r["cell"] for r in ladder], [r["rel_l1_R_t1"] for r in ladder], mark + ":",
                     label=f"strip 30° {scheme}, R at t1")
    for scheme, mark in (("fv", "o"), ("dg-p0", "s"), ("dg-p1", "^")):
        rows = [c for c in cone_rows if c["scheme"] == scheme]
        ax[0].loglog([c["cell"] for c in rows], [c["rel_l1_R_1"] for c in rows], mark + "-",
                     label=f"cone {scheme}, R at t1")
        ax[0].loglog([c["cell"] for c in rows], [c["rel_l1_R_3"] for c in rows], mark + "--",
                     label=f"cone {scheme}, R at t2 + (t_end − t2)/4")
    ax[0].axhline(0.02, color="grey", ls=":", label="2%")
    ax[0].set_xlabel("cell size [d]")
    ax[0].set_ylabel("rel. L1 error")
    ax[0].legend()
    ax[0].set_title("convergence (P1 h; R: the finite volume and the DG layers)")
    r, ref, cell = cone_last
    surf = r.surface
    c = surf.X[surf.cells_h].mean(axis=1)
    rc = np.hypot(c[:, 0], c[:, 1])
    for k, t in enumerate(r.times):
        line, = ax[1].plot(0.5 * (ref.edges[1:] + ref.edges[:-1]), ref.R[k], lw=1.2)
        ax[1].plot(rc[::7], surf.cell_means(r.frames["R"][k])[::7], ".", ms=2, color=line.get_color(),
                   label=f"t = {t:.3g}")
    ax[1].set_xlabel("r [d]")
    ax[1].set_ylabel("R [d]")
    ax[1].set_title(f"cone (finite volume, cell {cell:g} d): triangles (dots), radial reduction (lines)")
    ax[1].legend(fontsize=8)
    t = np.asarray(r.outflow_t)
    q = np.asarray(r.outflow_q)[:, 0]
    ax[2].plot(t[1:], np.diff(q) / np.diff(t), label="2-D, d(outflow)/dt")
    ax[2].plot(ref.outflow_t, ref.outflow_rate, label="radial reduction, 2πL Q(R(L))")
    ax[2].set_xlabel("t [1/Γ]")
    ax[2].set_ylabel("outflow rate [d²Γ]")
    ax[2].legend()
    ax[2].set_title("cone: the outflow over the rim")
    fig.savefig(out / "table_figures.png", dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    main()
