"""The compiled kernels on the P1 heap's triangles and vertices that the Hamiltonians share
(fem.table.scheme's Hopf–Lax and corrected ones, fem.table.fitted's): a triangle's gradient, the steepest
descent inside one triangle's sector, the minmod of three estimates, the fixed corner geometry, and the
vertex sums."""
from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def p1_gradient(X, cells, h, c):
    """∇h on triangle c of the P1 field h."""
    a, b, e = cells[c, 0], cells[c, 1], cells[c, 2]
    x1, y1 = X[b, 0] - X[a, 0], X[b, 1] - X[a, 1]
    x2, y2 = X[e, 0] - X[a, 0], X[e, 1] - X[a, 1]
    inv = 1.0 / (x1 * y2 - x2 * y1)
    d1, d2 = h[b] - h[a], h[e] - h[a]
    return (d1 * y2 - d2 * y1) * inv, (x1 * d2 - x2 * d1) * inv


@numba.njit(cache=True, inline="always")
def sector_descent(ux, uy, wx, wy, dj, dl):
    """The steepest descent from a vertex inside one triangle's sector, the triangle's other vertices
    at (u, dj) and (w, dl) relative to it: the plane's |∇| when −∇ points into the sector, else the
    larger of the two edge slopes."""
    orient = ux * wy - uy * wx
    gx, gy = (dj * wy - dl * uy) / orient, (ux * dl - wx * dj) / orient
    val = max(-dj / math.sqrt(ux * ux + uy * uy), -dl / math.sqrt(wx * wx + wy * wy))
    cu = -(ux * gy - uy * gx)                       # u × (−∇)
    cw = -(gx * wy - gy * wx)                       # (−∇) × w
    if cu * orient >= 0.0 and cw * orient >= 0.0:   # −∇ points into the sector
        val = max(val, math.sqrt(gx * gx + gy * gy))
    return val


@numba.njit(cache=True, inline="always")
def sector_descent_pre(ux, uy, wx, wy, dj, dl, inv_u, inv_w, inv_orient):
    """`sector_descent` with the triangle's precomputed 1/|u|, 1/|w| and 1/(u × w)."""
    gx, gy = (dj * wy - dl * uy) * inv_orient, (ux * dl - wx * dj) * inv_orient
    val = max(-dj * inv_u, -dl * inv_w)
    cu = -(ux * gy - uy * gx)                       # u × (−∇)
    cw = -(gx * wy - gy * wx)                       # (−∇) × w
    g2 = gx * gx + gy * gy
    inside = (cu * inv_orient >= 0.0) & (cw * inv_orient >= 0.0) & ((g2 > val * val) | (val < 0.0))
    plane = math.sqrt(g2)                           # computed always: a select, not a branch
    return plane if inside else val


@numba.njit(cache=True)
def vertex_gradient_sums(X, cells, cells_g, areas, h, out):
    """out[j] ← Σ |T| ∇h_T over the triangles T at the vertex whose vector node is j (divide by Σ |T|)."""
    out[:] = 0.0
    for c in range(cells.shape[0]):
        gx, gy = p1_gradient(X, cells, h, c)
        for k in range(3):
            j = cells_g[c, k]
            out[j, 0] += areas[c] * gx
            out[j, 1] += areas[c] * gy


@numba.njit(cache=True)
def vertex_sums(cells, values, out):
    """out[i] ← Σ values[T] over the triangles T at vertex i."""
    out[:] = 0.0
    for c in range(cells.shape[0]):
        for k in range(3):
            out[cells[c, k]] += values[c]


def corner_geometry(X, cells) -> tuple[np.ndarray, np.ndarray]:
    """(1/the length of the edge opposite each corner, 1/(twice the signed area)) of every triangle: the
    fixed geometry `vertex_descent` reads."""
    P = X[cells]
    inv_len = np.ascontiguousarray(1.0 / np.stack(
        [np.linalg.norm(P[:, (k + 2) % 3] - P[:, (k + 1) % 3], axis=1) for k in range(3)], axis=1))
    inv_orient = 1.0 / ((P[:, 1, 0] - P[:, 0, 0]) * (P[:, 2, 1] - P[:, 0, 1])
                        - (P[:, 1, 1] - P[:, 0, 1]) * (P[:, 2, 0] - P[:, 0, 0]))
    return inv_len, inv_orient


@numba.njit(cache=True)
def cell_layers(cells, areas, cells_R, R, layer, means):
    """layer[i] ← Σ |T| max(R̄_T, 0) over the triangles at vertex i (divide by Σ |T| for the mean layer
    at i), means[c] ← R̄_T."""
    layer[:] = 0.0
    m = cells_R.shape[1]
    for c in range(cells.shape[0]):
        total = 0.0
        for k in range(m):
            total += R[cells_R[c, k]]
        mean = total / m
        means[c] = mean
        w = areas[c] * max(mean, 0.0)
        for k in range(3):
            layer[cells[c, k]] += w


@numba.njit(cache=True, inline="always")
def minmod3(a, b, c):
    """The smallest of three numbers of one sign, else 0 (selects, no branches)."""
    lo = min(a, min(b, c))
    hi = max(a, max(b, c))
    return lo if lo > 0.0 else (hi if hi < 0.0 else 0.0)
