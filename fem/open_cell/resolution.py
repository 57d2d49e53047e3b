r"""Is an interpolated run resolved?  Two checks that a run makes of itself.

The interpolated model has no closed form, and its R = 0 state is unstable, so an
under-resolved run does not look wrong: smearing grows into a rolling layer that looks
real.  So every interpolated run checks itself twice, and warns with the resolution
that it needs:

* **The exact edge** (no inflow, R(L, t) = 0): R ≡ 0 above x_e(t) = x0 − v(0)t
  (`fem.open_cell.dead_zone`).  At each output time before the edge leaves the cell, the check
  finds the highest node with R > 10⁻⁶ R_max.  That node may lie at most δ = L/100
  above x_e (10 d in the paper's cell).  The offset of a lagging edge grows like h·t,
  so the cells needed scale with it.
* **A companion run** on every other vertex of the mesh, the same scheme and times:
  the largest floored relative L1 difference of R and h̃ over the frames estimates the
  error of the coarser run, so, at first order (the conservative assumption; measured
  1.5–1.7), it also bounds the error of this one.  Above 1%, the run warns and names
  the cells that would bring the estimate under 1%.
"""
from __future__ import annotations

import logging
import math

import numpy as np

from fem.open_cell import diagnostics

log = logging.getLogger(__name__)

EDGE_LEVEL = 1e-6          # R above this fraction of R_max counts as a rolling layer
EDGE_TOLERANCE = 0.01      # δ / L: the largest allowed offset of the edge
ERROR_TOLERANCE = 0.01     # the companion estimate's bar


def coarsen(vertices: np.ndarray) -> np.ndarray:
    """Every other vertex (both ends kept): the companion mesh."""
    keep = vertices[::2]
    return keep if keep[-1] == vertices[-1] else np.append(keep, vertices[-1])


def edge_offsets(times, node_x: np.ndarray, frames_R, edge, R_max: float) -> list[dict]:
    """Per output time before the edge leaves x = 0: how far above x_e(t) the layer reaches."""
    rows = []
    for t, R in zip(times, frames_R):
        xe = edge.at(t)
        if xe <= 0.0:
            break
        layer = node_x[R > EDGE_LEVEL * R_max]
        top = float(layer.max()) if layer.size else -math.inf
        rows.append({"t": float(t), "x_edge": float(xe), "offset": max(top - xe, 0.0)})
    return rows


def relative_l1_per_frame(a, b, name: str) -> list[float]:
    """Per frame, the floored relative L1 difference of field `name` of run a from run b,
    integrated on a's cells (b sampled there): fem's common error measure."""
    errs, norms = [], []
    for f, g in zip(a.frames[name], b.frames[name]):
        e, n, _ = diagnostics.l1_error(a.vertex_x, a.node_x, f,
                                       lambda x, g=g: diagnostics.sample(b.vertex_x, b.node_x, g, x))
        errs.append(e)
        norms.append(n)
    return diagnostics.floored_relative(errs, norms)


def frame_differences(fine, coarse) -> dict:
    """Largest floored relative L1 difference, over the frames, of each field (fine − coarse)."""
    return {name: float(max(relative_l1_per_frame(fine, coarse, name), default=0.0)) for name in ("R", "h_tilde")}


def assess(cells: int, L: float, edge_rows: list[dict] | None, differences: dict | None) -> dict:
    """The verdict, the figures behind it and the cells needed; warns if under-resolved."""
    verdict, needed, reasons = "resolved", cells, []
    if edge_rows:
        worst = max(edge_rows, key=lambda r: r["offset"])
        if worst["offset"] > EDGE_TOLERANCE * L:
            n = math.ceil(cells * worst["offset"] / (EDGE_TOLERANCE * L))
            needed = max(needed, n)
            reasons.append(f"R > {EDGE_LEVEL:g} R_max reaches {worst['offset']:.3g} above the exact edge "
                           f"x_e = {worst['x_edge']:.6g} at t = {worst['t']:.6g} (allowed {EDGE_TOLERANCE * L:.3g})")
    if differences:
        est = max(differences.values())
        if est > ERROR_TOLERANCE:
            n = math.ceil(cells * est / ERROR_TOLERANCE)
            needed = max(needed, n)
            reasons.append(f"a run on every other vertex differs by {est:.2%} (relative L1), more than "
                           f"{ERROR_TOLERANCE:.0%}")
    if reasons:
        verdict = "under-resolved"
        log.warning("under-resolved interpolated run: %s; about %d cells (now %d) are needed%s", "; ".join(reasons),
                    needed, cells, ", or turn on scheme.dead_zone" if edge_rows and reasons[0].startswith("R >")
                    else "")
    return {"verdict": verdict, "cells": cells, "cells_needed": needed, "reasons": reasons,
            "edge": edge_rows, "companion_difference": differences}
