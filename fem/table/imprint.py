r"""The mesh's imprint on a cone: how much R varies with the angle where the exact R does not.

A cone on an open disc of radius L is radially symmetric, so any variation of the error R − R_ref
with the angle is the discretisation's, the mesh's seams or the grid's axes.  The measure:

* rings of width L/20 between 0.1 L and 0.95 L, each cut into 36 sectors of 10°;
* a ring's imprint is (max − min over its sectors of the area-mean of R − R_ref) divided by the
  ring's area-mean of R_ref;
* the rings counted are those whose mean of R_ref is at least 10% of the largest ring's (where the
  layer is thin, a ratio means nothing).

The summary of a frame is the median and the largest imprint over the counted rings.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RING_RANGE = (0.1, 0.95)
RING_WIDTH = 1.0 / 20.0
SECTORS = 36
COUNTED = 0.1


@dataclass(frozen=True)
class Imprint:
    """The imprint of one frame: each ring's inner radius, its mean of R_ref and its imprint (NaN where the
    ring is not counted), and the median and worst over the counted rings."""

    r_inner: np.ndarray
    ref_mean: np.ndarray
    ring: np.ndarray
    median: float
    worst: float


def imprint(points: np.ndarray, area: np.ndarray, R: np.ndarray, R_ref: np.ndarray, L: float) -> Imprint:
    """The measure of the module doc for cells at `points` (centroids) with areas `area`, layer R and
    reference R_ref (both cell values); one rank's cells (the caller gathers them)."""
    r = np.hypot(points[:, 0], points[:, 1])
    phi = np.mod(np.arctan2(points[:, 1], points[:, 0]), 2 * np.pi)
    lo, hi = RING_RANGE[0] * L, RING_RANGE[1] * L
    nrings = int(round((RING_RANGE[1] - RING_RANGE[0]) / RING_WIDTH))
    ring = np.floor((r - lo) / (RING_WIDTH * L)).astype(np.int64)
    inside = (r >= lo) & (r < hi) & (ring >= 0) & (ring < nrings)
    sector = np.minimum((phi / (2 * np.pi) * SECTORS).astype(np.int64), SECTORS - 1)
    ring, sector = ring[inside], sector[inside]
    a, err, ref = area[inside], (R - R_ref)[inside], R_ref[inside]
    ring_area = np.bincount(ring, a, nrings)
    ref_mean = np.bincount(ring, a * ref, nrings) / np.where(ring_area > 0, ring_area, 1.0)
    key = ring * SECTORS + sector
    sec_area = np.bincount(key, a, nrings * SECTORS).reshape(nrings, SECTORS)
    sec_err = np.bincount(key, a * err, nrings * SECTORS).reshape(nrings, SECTORS)
    out = np.full(nrings, np.nan)
    top = float(np.max(ref_mean, initial=0.0))
    for k in range(nrings):
        have = sec_area[k] > 0
        if top <= 0 or ref_mean[k] < COUNTED * top or not have.any():
            continue
        means = sec_err[k, have] / sec_area[k, have]
        out[k] = (means.max() - means.min()) / ref_mean[k]
    counted = out[np.isfinite(out)]
    return Imprint(lo + RING_WIDTH * L * np.arange(nrings), ref_mean, out,
                   float(np.median(counted)) if len(counted) else float("nan"),
                   float(np.max(counted)) if len(counted) else float("nan"))
