r"""A hand-written compiled DG-P1 stage of fem's table scheme: the floor for the 2-D stage.

Not a dependency of fem: the loop that `benchmarks/table_stage_cost.py` times beside
`fem.table.scheme.TableScheme.rates`, for the saturated exchange E = v_uh (deposition switched off below one
grain), the linear velocity Q(R) = Γ(R²/2 + dR), the vertex direction, the curvature-corrected
Hamiltonian and open edges all round (the cone's disc).  It computes the same semi-discrete
operator as fem, written out by hand over one table, without DOLFINx, UFL or numpy temporaries:

1. one pass over the triangles: each triangle's mean layer, the vertex bounds of the limiter, the
   vertex sums of |T| max(R̄_T, 0) and of |T| ∇h_T;
2. one pass: the vertex-based limiter of R (each triangle's values pulled towards its mean);
3. the vertex gradients g_i and mean layers R̄_i; the corrected 1-ring Hopf–Lax descent Ĥ_i (fem's
   `sector_descent` and `curvature_correction`, the compiled primitives of fem.table.scheme, inlined);
4. the vertex exchange: dh_i, and the erosion and deposition rates;
5. per triangle: the exchange source, and the cell integral ∫_T Q(R) s·∇φ_k at the quadrature
   points FFCx uses (UFL's estimated degree: 7 for DG-P1, a 15-point rule), with R and g the P1
   interpolants and s = −g/(|g|² + ε²)^{1/2};
6. per edge: the upwind flux Q(R_up) s·n at the Gauss points FFCx uses on facets (degree 8: five
   points), added to both triangles; the open edges let Q(R) max(s·n, 0) out, summed into the
   outflow;
7. the inverse P1 mass block of each triangle, |T|⁻¹ (12 I − 3·11ᵀ).

The geometry (areas, basis gradients, edges, normals and lengths, the quadrature points in each
triangle's barycentric coordinates) is built once, as a hand-written code would.  The state is in
this module's own order: h by vertex, R as (triangle, local vertex).  `table_stage_cost.py`
checks the loop against fem's stage (the same numbers to round-off) before it times either.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from fem.table.scheme import curvature_correction, sector_descent


def quadrature(degree: int):
    """(barycentric points, weights) on the reference triangle and (points in [0, 1], weights) on an
    edge: basix's default rules, the ones FFCx takes for that degree."""
    import basix

    p, w = basix.make_quadrature(basix.CellType.triangle, degree)
    bary = np.column_stack([1.0 - p[:, 0] - p[:, 1], p[:, 0], p[:, 1]])
    q, v = basix.make_quadrature(basix.CellType.interval, degree)
    return np.ascontiguousarray(bary), 2.0 * np.asarray(w), np.ascontiguousarray(q[:, 0]), np.asarray(v)


class Table:
    """The geometry of one triangulated table, built once: vertices X (n, 2), triangles (m, 3)."""

    def __init__(self, X: np.ndarray, cells: np.ndarray, fixed: np.ndarray):
        self.X = np.ascontiguousarray(X[:, :2], dtype=float)
        self.cells = np.ascontiguousarray(cells, dtype=np.int64)
        x = self.X[self.cells]                                      # (m, 3, 2)
        e1, e2 = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        self.area = 0.5 * np.abs(det)
        # ∇φ_k of the P1 basis: rotate the opposite edge (x_{k+2} − x_{k+1}) by −90°, over 2·signed area
        grad = np.empty((len(cells), 3, 2))
        for k in range(3):
            a, b = x[:, (k + 1) % 3], x[:, (k + 2) % 3]
            grad[:, k, 0] = -(b[:, 1] - a[:, 1]) / det
            grad[:, k, 1] = (b[:, 0] - a[:, 0]) / det
        self.grad = np.ascontiguousarray(grad)
        # the edges: (triangle, local edge k = the edge opposite vertex k) of each side
        m = len(cells)
        a = np.concatenate([self.cells[:, (k + 1) % 3] for k in range(3)])
        b = np.concatenate([self.cells[:, (k + 2) % 3] for k in range(3)])
        owner = np.tile(np.arange(m), 3)
        local = np.repeat(np.arange(3), m)
        key = np.minimum(a, b) * len(X) + np.maximum(a, b)
        order = np.argsort(key, kind="stable")
        key_s = key[order]
        first = np.flatnonzero(np.r_[True, key_s[1:] != key_s[:-1]])
        count = np.diff(np.r_[first, len(key_s)])
        if np.any(count > 2):
            raise ValueError("an edge with more than two triangles")
        pairs = first[count == 2]
        self.interior = np.stack([owner[order[pairs]], local[order[pairs]], owner[order[pairs + 1]],
                                  local[order[pairs + 1]]], axis=1).astype(np.int64)
        ends = first[count == 1]
        self.boundary = np.stack([owner[order[ends]], local[order[ends]]], axis=1).astype(np.int64)
        self.weight = np.zeros(len(X))
        np.add.at(self.weight, self.cells.ravel(), np.repeat(self.area, 3))
        self.fixed = np.zeros(len(X), dtype=np.bool_)
        self.fixed[fixed] = True


# fused multiply-adds allowed, as in fem's table kernels (compat.NATIVE_JIT_FLAGS)
FMA = {"contract"}


@numba.njit(cache=True, inline="always", fastmath=FMA)
def _flux(r, gamma, d):
    return gamma * (0.5 * r * r + d * r)


@numba.njit(cache=True, inline="always", fastmath=FMA)
def _direction(gx, gy, eps2):
    inv = 1.0 / math.sqrt(gx * gx + gy * gy + eps2)
    return -gx * inv, -gy * inv


@numba.njit(cache=True, fastmath=FMA)
def stage(h, R, dh, dR, X, cells, area, grad, interior, boundary, weight, fixed, qbary, qw, ep, ew, v_uh, gamma, d,
          theta_n, eps, d_deposit, Rl, means, lo, hi, mean_v, g, H, ero, dep):
    """dh, dR ← the rates of (h, R), R as (triangles, 3); returns the outflow over the open edges.
    Rl … dep: work arrays (the limited layer, triangle means, vertex bounds and fields)."""
    nv, nc = X.shape[0], cells.shape[0]
    eps2 = eps * eps
    for i in range(nv):
        lo[i], hi[i] = np.inf, -np.inf
        mean_v[i] = 0.0
        g[i, 0] = 0.0
        g[i, 1] = 0.0
        H[i] = 0.0
    # 1. means, bounds, the vertex sums of the layer and of the gradients
    for c in range(nc):
        a, b, e = cells[c, 0], cells[c, 1], cells[c, 2]
        m = (R[c, 0] + R[c, 1] + R[c, 2]) / 3.0
        means[c] = m
        gx = grad[c, 0, 0] * h[a] + grad[c, 1, 0] * h[b] + grad[c, 2, 0] * h[e]
        gy = grad[c, 0, 1] * h[a] + grad[c, 1, 1] * h[b] + grad[c, 2, 1] * h[e]
        w = area[c]
        rp = w * max(m, 0.0)
        for k in range(3):
            i = cells[c, k]
            lo[i] = min(lo[i], m)
            hi[i] = max(hi[i], m)
            mean_v[i] += rp
            g[i, 0] += w * gx
            g[i, 1] += w * gy
    # 2. the vertex-based limiter
    for c in range(nc):
        m = means[c]
        alpha = 1.0
        for k in range(3):
            i = cells[c, k]
            dv = R[c, k] - m
            if dv > 1e-300:
                alpha = min(alpha, (hi[i] - m) / dv)
            elif dv < -1e-300:
                alpha = min(alpha, (lo[i] - m) / dv)
        for k in range(3):
            Rl[c, k] = m + alpha * (R[c, k] - m) if alpha < 1.0 else R[c, k]
    # 3. vertex gradients and mean layers; the corrected descent
    for i in range(nv):
        inv = 1.0 / weight[i]
        g[i, 0] *= inv
        g[i, 1] *= inv
        mean_v[i] *= inv
    for c in range(nc):
        for k in range(3):
            i, j, l = cells[c, k], cells[c, (k + 1) % 3], cells[c, (k + 2) % 3]
            ux, uy = X[j, 0] - X[i, 0], X[j, 1] - X[i, 1]
            wx, wy = X[l, 0] - X[i, 0], X[l, 1] - X[i, 1]
            dj = h[j] - h[i] - curvature_correction(h, g, i, j, ux, uy)
            dl = h[l] - h[i] - curvature_correction(h, g, i, l, wx, wy)
            H[i] = max(H[i], sector_descent(ux, uy, wx, wy, dj, dl))
    # 4. the exchange at the vertices
    for i in range(nv):
        excess = H[i] - theta_n
        ero[i], dep[i] = 0.0, 0.0
        if not fixed[i]:
            if excess > 0.0:
                ero[i] = v_uh * excess
            elif excess < 0.0:
                dep[i] = -v_uh * min(1.0, mean_v[i] / d_deposit) * excess
        dh[i] = dep[i] - ero[i]
    # 5. per triangle: the exchange source and the cell integral
    for c in range(nc):
        r = max(means[c], 0.0)
        source = 0.0
        for k in range(3):
            i = cells[c, k]
            share = r / mean_v[i] if mean_v[i] > 0.0 else 0.0
            source += ero[i] / 3.0 - dep[i] * share / 3.0
        w = area[c]
        b0 = b1 = b2 = source * w / 3.0
        for q in range(qw.shape[0]):
            l0, l1, l2 = qbary[q, 0], qbary[q, 1], qbary[q, 2]
            rq = l0 * Rl[c, 0] + l1 * Rl[c, 1] + l2 * Rl[c, 2]
            i0, i1, i2 = cells[c, 0], cells[c, 1], cells[c, 2]
            gx = l0 * g[i0, 0] + l1 * g[i1, 0] + l2 * g[i2, 0]
            gy = l0 * g[i0, 1] + l1 * g[i1, 1] + l2 * g[i2, 1]
            sx, sy = _direction(gx, gy, eps2)
            f = qw[q] * w * _flux(rq, gamma, d)
            b0 += f * (sx * grad[c, 0, 0] + sy * grad[c, 0, 1])
            b1 += f * (sx * grad[c, 1, 0] + sy * grad[c, 1, 1])
            b2 += f * (sx * grad[c, 2, 0] + sy * grad[c, 2, 1])
        dR[c, 0], dR[c, 1], dR[c, 2] = b0, b1, b2
    # 6. the edges: the upwind flux, and what leaves over the open edges
    for f_ in range(interior.shape[0]):
        cp, kp, cm, km = interior[f_, 0], interior[f_, 1], interior[f_, 2], interior[f_, 3]
        a, b = cells[cp, (kp + 1) % 3], cells[cp, (kp + 2) % 3]      # the edge a → b
        ja, jb = (km + 1) % 3, (km + 2) % 3                           # a and b in the "−" triangle
        if cells[cm, ja] != a:
            ja, jb = jb, ja
        tx, ty = X[b, 0] - X[a, 0], X[b, 1] - X[a, 1]
        length = math.sqrt(tx * tx + ty * ty)
        nx, ny = -grad[cp, kp, 0], -grad[cp, kp, 1]                  # outward of "+": −∇φ_k, normalised
        nn = math.sqrt(nx * nx + ny * ny)
        nx, ny = nx / nn, ny / nn
        kpa, kpb = (kp + 1) % 3, (kp + 2) % 3
        for q in range(ew.shape[0]):
            t = ep[q]
            gx = (1.0 - t) * g[a, 0] + t * g[b, 0]
            gy = (1.0 - t) * g[a, 1] + t * g[b, 1]
            sx, sy = _direction(gx, gy, eps2)
            sn = sx * nx + sy * ny
            rp = (1.0 - t) * Rl[cp, kpa] + t * Rl[cp, kpb]
            rm = (1.0 - t) * Rl[cm, ja] + t * Rl[cm, jb]
            F = ew[q] * length * (_flux(rp, gamma, d) * max(sn, 0.0) + _flux(rm, gamma, d) * min(sn, 0.0))
            dR[cp, kpa] -= F * (1.0 - t)
            dR[cp, kpb] -= F * t
            dR[cm, ja] += F * (1.0 - t)
            dR[cm, jb] += F * t
    outflow = 0.0
    for f_ in range(boundary.shape[0]):
        c, k = boundary[f_, 0], boundary[f_, 1]
        ka, kb = (k + 1) % 3, (k + 2) % 3
        a, b = cells[c, ka], cells[c, kb]
        tx, ty = X[b, 0] - X[a, 0], X[b, 1] - X[a, 1]
        length = math.sqrt(tx * tx + ty * ty)
        nx, ny = -grad[c, k, 0], -grad[c, k, 1]
        nn = math.sqrt(nx * nx + ny * ny)
        nx, ny = nx / nn, ny / nn
        for q in range(ew.shape[0]):
            t = ep[q]
            gx = (1.0 - t) * g[a, 0] + t * g[b, 0]
            gy = (1.0 - t) * g[a, 1] + t * g[b, 1]
            sx, sy = _direction(gx, gy, eps2)
            r = (1.0 - t) * Rl[c, ka] + t * Rl[c, kb]
            F = ew[q] * length * _flux(r, gamma, d) * max(sx * nx + sy * ny, 0.0)
            dR[c, ka] -= F * (1.0 - t)
            dR[c, kb] -= F * t
            outflow += F
    # 7. the inverse P1 mass block
    for c in range(nc):
        total = (dR[c, 0] + dR[c, 1]) + dR[c, 2]
        inv = 1.0 / area[c]
        for k in range(3):
            dR[c, k] = (12.0 * dR[c, k] - 3.0 * total) * inv
    return outflow


class ReferenceStage:
    """The hand-written stage on one table, with its work arrays."""

    def __init__(self, table: Table, v_uh: float, gamma: float, d: float, theta_n: float, eps: float,
                 d_deposit: float, cell_degree: int, facet_degree: int):
        self.t = table
        self.params = (v_uh, gamma, d, theta_n, eps, d_deposit)
        qb, qw, _, _ = quadrature(cell_degree)
        _, _, ep, ew = quadrature(facet_degree)
        self.quad = (qb, qw, ep, ew)
        nv, nc = len(table.X), len(table.cells)
        self.work = (np.zeros((nc, 3)), np.zeros(nc), np.zeros(nv), np.zeros(nv), np.zeros(nv), np.zeros((nv, 2)),
                     np.zeros(nv), np.zeros(nv), np.zeros(nv))

    def __call__(self, h, R, dh, dR) -> float:
        t = self.t
        return stage(h, R, dh, dR, t.X, t.cells, t.area, t.grad, t.interior, t.boundary, t.weight, t.fixed,
                     *self.quad, *self.params, *self.work)
