"""The imprint measure of a cone (fem.table.imprint): zero for a radial field, the peak-to-peak of an
angular wave where there is one, and the rings it counts."""
from __future__ import annotations

import numpy as np

from fem.table.imprint import imprint


def _cells(L=40.0, n=400):
    x = (np.arange(n) + 0.5) / n * 2 * L - L
    X, Y = np.meshgrid(x, x)
    P = np.stack([X.ravel(), Y.ravel()], axis=1)
    keep = np.hypot(P[:, 0], P[:, 1]) < L
    return P[keep], np.full(keep.sum(), (2 * L / n) ** 2)


def test_a_radial_field_has_no_imprint():
    P, a = _cells()
    r = np.hypot(P[:, 0], P[:, 1])
    ref = np.maximum(40.0 - r, 0.0) ** 0.5
    found = imprint(P, a, 1.03 * ref, ref, 40.0)            # a radial error is not an imprint
    # (to the sampling of each sector's radii by the grid's cells: 1e-4 of the 3% error here)
    assert found.median < 1e-4 and found.worst < 3e-4
    assert np.isfinite(found.ring).sum() == 17


def test_an_angular_wave_is_measured_peak_to_peak():
    """R = R_ref (1 + ε cos 5φ): each ring's imprint is ε times the peak-to-peak of the cosine's exact
    means over the 36 sectors of 10° (0.0950 for ε = 0.05), to 2% (the grid's sampling)."""
    P, a = _cells()
    r, phi = np.hypot(P[:, 0], P[:, 1]), np.arctan2(P[:, 1], P[:, 0])
    ref = 1.0 + 0.0 * r
    found = imprint(P, a, ref * (1 + 0.05 * np.cos(5 * phi)), ref, 40.0)
    edges = np.radians(np.arange(37) * 10.0)
    means = (np.sin(5 * edges[1:]) - np.sin(5 * edges[:-1])) / (5 * np.diff(edges))
    expected = 0.05 * (means.max() - means.min())
    assert abs(found.median - expected) <= 0.02 * expected and found.worst <= 1.02 * expected, (found, expected)


def test_thin_rings_are_not_counted():
    """Rings whose mean of R_ref is below 10% of the largest ring's are left out."""
    P, a = _cells()
    r, phi = np.hypot(P[:, 0], P[:, 1]), np.arctan2(P[:, 1], P[:, 0])
    ref = np.where(r < 20.0, 1.0, 0.01)
    found = imprint(P, a, ref * (1 + 0.05 * np.cos(3 * phi)), ref, 40.0)
    counted = np.isfinite(found.ring)
    assert np.all(found.r_inner[counted] < 20.0) and counted.sum() == 8
