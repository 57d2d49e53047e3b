"""Where the 2-D error of R lies, for each Hamiltonian: the strip's along and across it, the cone's by radius.

    .venv/bin/python benchmarks/table_error_parts.py --out results/table_error_parts
        [--strip-cells 21,40,80] [--cone-cells 38,54,76] [--hamiltonians corrected,fitted]

The rel. L1 error of R at t₁ (triangles' means against the exact values at their centroids, weights their
areas, as `fem convergence` measures it), split into parts that add up to it or bound it:

* **the 30° strip** (`runs/strip30.toml`): the exact R is the open cell's along the strip and does not vary
  across it.  *along*: the area-mean of R − R_exact over each of `cells` bins of the distance to the open
  edge; *across*: what is left, R − R_exact minus its bin's mean, the part that varies across the strip;
  and *across* by tenths of the strip's width (the walls' tenths first and last).  |along| + |across|
  bound the error.
* **the cone** (`runs/cone40.toml`, the radial reduction): the error by tenths of the radius (they add up
  to it) and the imprint of each ring (fem.table.imprint).

The finite volume, one rank, the Hamiltonians in turn at each cell size; errors only (no times).
`--exact-direction` adds the strip's runs with the layer rolling along the exact direction (down the
strip) in place of the heap's −∇h/|∇h| (petsc4py's callback, the heap as computed): a study of what the
direction costs, not a scheme.  Writes table_error_parts.csv/.json and .png.
"""
from __future__ import annotations

import dataclasses
import logging

import numpy as np

from prologue import ROOT, parser  # noqa: E402  (first: the checkout's fem)

TENTHS = 10


def strip_parts(ref, P, w, R, k: int, cells: int) -> dict:
    """The strip's error at output time k and its along and across parts (module doc)."""
    exact = ref.R(P, k)
    norm = float(np.sum(w * np.abs(exact)))
    b = np.clip((ref.distance(P) / ref.L * cells).astype(np.int64), 0, cells - 1)
    wb = np.bincount(b, w, cells)
    mean = np.bincount(b, w * (R - exact), cells) / np.where(wb > 0, wb, 1.0)
    across = np.abs(R - exact - mean[b]) * w
    y = (P @ ref.back.T)[:, 0]
    half = 0.5 * float(ref.scene.table.size[0])
    yb = np.clip(((y + half) / (2 * half) * TENTHS).astype(np.int64), 0, TENTHS - 1)
    return {"rel_l1_R": float(np.sum(w * np.abs(R - exact)) / norm),
            "along": float(np.sum(wb * np.abs(mean)) / norm), "across": float(np.sum(across) / norm),
            "parts": (np.bincount(yb, across, TENTHS) / norm).tolist()}


def cone_parts(ref, P, w, R, k: int) -> dict:
    """The cone's error at output time k by tenths of the radius, and each ring's imprint."""
    from fem.table.imprint import imprint

    exact = ref.R(P, k)
    norm = float(np.sum(w * np.abs(exact)))
    rb = np.clip((np.hypot(P[:, 0], P[:, 1]) / ref.L * TENTHS).astype(np.int64), 0, TENTHS - 1)
    found = imprint(P, w, R, exact, ref.L)
    return {"rel_l1_R": float(np.sum(w * np.abs(R - exact)) / norm),
            "parts": (np.bincount(rb, w * np.abs(R - exact), TENTHS) / norm).tolist(),
            "imprint_rings": [float(v) for v in found.ring], "imprint_r": found.r_inner.tolist()}


def _along_the_strip(uphill: np.ndarray):
    """A context in which every TableScheme's layer rolls down the unit vector `uphill` (the study): its
    direction s = −∇h/|∇h| reads ∇h = |∇h| uphill."""
    import contextlib

    from table_native_rhs import python_callback

    from fem.table.scheme import TableScheme

    @contextlib.contextmanager
    def context():
        exchange = TableScheme.exchange

        def exact(self, dh):
            exchange(self, dh)
            g = self.grad_h.x.array.reshape(-1, 2)
            g[:] = np.hypot(g[:, 0], g[:, 1])[:, None] * uphill[None, :]
        TableScheme.exchange = exact
        try:
            with python_callback():
                yield
        finally:
            TableScheme.exchange = exchange
    return context()


def run(scene: str, cells: int, hamiltonian: str, exact_direction: bool = False) -> dict:
    import contextlib

    from mpi4py import MPI

    from fem.reports.convergence import TableReference
    from fem.table import run as table_run, scene as table_scene

    sc = table_scene.load(ROOT / "runs" / f"{scene}.toml")
    ref = TableReference(sc)
    sc = dataclasses.replace(
        sc, table=dataclasses.replace(sc.table, cell_size=ref.L / cells),
        scheme=dataclasses.replace(sc.scheme, layer="fv", degree=0, hamiltonian=hamiltonian),
        output=dataclasses.replace(sc.output, times=tuple(repr(float(t)) for t in ref.times), fields=False))
    with _along_the_strip(ref.back[1]) if exact_direction else contextlib.nullcontext():
        result = table_run.run(sc, comm=MPI.COMM_SELF)
    surf = result.surface
    P = surf.X[surf.cells_h].mean(axis=1)
    R = surf.cell_means(result.frames["R"][ref.i1])
    row = {"scene": scene, "hamiltonian": hamiltonian + (" (exact direction)" if exact_direction else ""), "cells": cells, "cell_size": ref.L / cells,
           "triangles": int(surf.ncells), "t1": ref.times[ref.i1]}
    if ref.kind == "strip":
        row.update(strip_parts(ref, P, surf.areas_cell, R, ref.i1, cells))
    else:
        row.update(cone_parts(ref, P, surf.areas_cell, R, ref.i1))
    return row


def _line(r: dict) -> str:
    head = f"{r['scene']:8s} {r['hamiltonian']:10s} {r['cells']:4d} cells ({r['triangles']} triangles): R at t1 {r['rel_l1_R']:.3e}"
    parts = " ".join(f"{v:.1e}" for v in r["parts"])
    if r["scene"] == "strip30":
        return f"{head} = along {r['along']:.3e} (+) across {r['across']:.3e}; across by tenths of the width: {parts}"
    rings = " ".join("-" if not np.isfinite(v) else f"{100 * v:.2f}" for v in r["imprint_rings"])
    return f"{head}; by tenths of the radius: {parts}; imprint by ring [%]: {rings}"


def main(argv=None) -> list[dict]:
    ap = parser(__doc__, "table_error_parts")
    ap.add_argument("--strip-cells", default="21,40,80")
    ap.add_argument("--cone-cells", default="38,54,76")
    ap.add_argument("--hamiltonians", default="corrected,fitted")
    ap.add_argument("--exact-direction", action="store_true", help="also the strip with the exact direction")
    args = ap.parse_args(argv)
    from fem.core.output import pyplot, write_table

    hams = args.hamiltonians.split(",")
    rows = []
    for scene, ladder in (("strip30", args.strip_cells), ("cone40", args.cone_cells)):
        for cells in [int(c) for c in ladder.split(",")]:
            for ham in hams:
                rows.append(run(scene, cells, ham))
                print(_line(rows[-1]), flush=True)
                if scene == "strip30" and args.exact_direction:
                    rows.append(run(scene, cells, ham, exact_direction=True))
                    print(_line(rows[-1]), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    flat = []
    for r in rows:
        f = {k: v for k, v in r.items() if k not in ("parts", "imprint_rings", "imprint_r")}
        f.update({f"part_{j}": v for j, v in enumerate(r["parts"])})
        flat.append(f)
    write_table(args.out, "table_error_parts", flat, json_data=rows)
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4), layout="constrained")
    for ham, colour in zip(hams, ("C0", "C1", "C2")):
        mine = [r for r in rows if r["hamiltonian"] == ham and r["scene"] == "strip30"]
        size = [r["cell_size"] for r in mine]
        a1.loglog(size, [r["rel_l1_R"] for r in mine], "o-", color=colour, label=f"{ham}: R at t₁")
        a1.loglog(size, [r["along"] for r in mine], "s--", color=colour, label=f"{ham}: along the strip")
        a1.loglog(size, [r["across"] for r in mine], "^:", color=colour, label=f"{ham}: across it")
        for r, ls in zip([r for r in rows if r["hamiltonian"] == ham and r["scene"] == "cone40"], ("-", "--", ":")):
            a2.semilogy((np.arange(TENTHS) + 0.5) / TENTHS, r["parts"], ls, color=colour,
                        label=f"{ham}, {r['cells']} cells")
    a1.set_xlabel("cell [d]")
    a1.set_ylabel("rel. L1 error of R at t₁")
    a1.set_title("the 30° strip: the error along and across")
    a1.legend(fontsize=7)
    a2.set_xlabel("r / L")
    a2.set_ylabel("its share of the rel. L1 error of R at t₁")
    a2.set_title("the cone: the error by tenths of the radius")
    a2.legend(fontsize=7)
    fig.savefig(args.out / "table_error_parts.png", dpi=110)
    plt.close(fig)
    return rows


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    main()
