r"""The drained set of a table: where an exchange that vanishes with R makes R ≡ 0 exactly.

The 2-D form of fem.open_cell.dead_zone.  With E(0) = 0 (the interpolated exchange) and no source,
R = 0 is carried along the characteristics of the layer, dx/dt = v(0) s, and the heap under it does
not change; every characteristic that carries R > 0 moves faster, v(R) > v(0).  So a point is
drained once the slowest characteristic from a place where nothing flows in has reached it: from a
peak, or from a wall the heap rises towards.  The zero state is unstable where the heap is steeper
than θ_n (a small R grows like exp(E'(0)(|∇h| − θ_n) t)), so the smeared trailing edge of a scheme
grows back into erosion that is not there, unless the drained set is imposed.

**The drain time.**  T(x) is the time the R = 0 characteristic reaches x:  s·∇T = 1/v(0), T = 0 where
nothing flows in.  At a vertex i the characteristic comes from uphill, along u = ∇h_i/|∇h_i| (the
vertex-averaged gradient, the direction of the layer's fluxes): in the triangle at i whose sector
holds u, the ray from x_i meets the opposite edge at p (P1 h higher there than at i), and

    T_i = T(p) + |p − x_i| / v(0),        T(p) linear on the edge.

A vertex where no triangle holds an uphill ray, and which is the highest of its neighbours (a
peak, or the top of a wall), is a source: T_i = 0.  A vertex beside a peak that is not a vertex has
a higher neighbour but no uphill ray, or a ray onto an edge that no drain time has reached (the rays
of the vertices around such a peak cross each other's edges): its T_i is the smallest
T_j + |x_j − x_i|/v(0) over its higher neighbours j.  A plateau (no higher neighbour, none lower in the ray's sense) is a source too.  The update is a Jacobi sweep, one per step, from
the previous step's T: the information moves a ring of triangles per step, faster than the
drained edge, which moves v(0)Δt, a fraction of a triangle.  A vertex is drained once T_i ≤ t,
and stays so.

**The device.**  After every step, a triangle whose three vertices are drained has its layer
removed, and that mass (the smeared foot: grains that in the exact solution have crossed the
edge downhill) goes to its neighbours across its outflow facets, in proportion to |e| (s·n)⁺
(through an open edge, to that side's outflow).  A drained triangle then stays exactly zero by
itself: its limited reconstruction is 0 (its mean is the smallest of its neighbours', so the
limiter flattens it), its upstream neighbours are drained, and the exchange gives an empty
triangle nothing.  The balance holds to round-off, and R ≥ 0.

**The heap under it.**  A drained vertex has no exchange from then on (`TableScheme.freeze`):
exactly, the heap does not change once the layer has gone (R ≡ 0 and E(0) = 0).  Without that, a
drained vertex beside a triangle that the trailing edge crosses reads that triangle's layer and goes
on eroding; on the seeded cone that made R's error against the radial reduction 1.5–2× larger at t = 50–75.

On several ranks, each triangle's candidate drain times of its corners are reduced by a minimum
(exact), and each receiver adds what its neighbours send in its own facet order.
"""
from __future__ import annotations

import math

import numba
import numpy as np
from mpi4py import MPI

from fem import model as M
from fem.core import compat

_law_speed = numba.njit(cache=True, inline="always")(M.law_speed)


def applies(surface, has_source: bool) -> bool:
    """The device applies to the finite-volume layer under an exchange that vanishes with R, and no source."""
    return surface.fv is not None and float(surface.smodel.model.exchange_rate(0.0)) == 0.0 and not has_source


@numba.njit(cache=True)
def drain_candidates(X, cells, h, g, node_of_vertex, T_old, speed0, cand, found, not_top, cand_edge):
    """Each owned triangle's candidates for its corners' drain times (module doc): cand[i] ← min over
    the triangles at i of T(p) + |p − x_i|/v(0); found[i] ← 1 where some triangle holds an uphill ray;
    not_top[i] ← 1 where some neighbour is higher, and cand_edge[i] ← min over the higher neighbours j
    of T_j + |x_j − x_i|/v(0)."""
    for c in range(cells.shape[0]):
        for k in range(3):
            i, j, l = cells[c, k], cells[c, (k + 1) % 3], cells[c, (k + 2) % 3]
            for n in (j, l):
                if h[n] > h[i]:
                    not_top[i] = 1.0
                    if np.isfinite(T_old[n]):
                        dist = math.sqrt((X[n, 0] - X[i, 0]) ** 2 + (X[n, 1] - X[i, 1]) ** 2)
                        cand_edge[i] = min(cand_edge[i], T_old[n] + dist / speed0)
            gx, gy = g[node_of_vertex[i], 0], g[node_of_vertex[i], 1]
            norm = math.sqrt(gx * gx + gy * gy)
            if norm <= 0.0:
                continue
            dx, dy = gx / norm, gy / norm
            ux, uy = X[j, 0] - X[i, 0], X[j, 1] - X[i, 1]
            wx, wy = X[l, 0] - X[i, 0], X[l, 1] - X[i, 1]
            orient = ux * wy - uy * wx
            if (ux * dy - uy * dx) * orient < 0.0 or (dx * wy - dy * wx) * orient < 0.0:
                continue
            ex, ey = wx - ux, wy - uy                      # the opposite edge, from j to l
            det = ex * dy - dx * ey
            if det == 0.0:
                continue
            tau = (ex * uy - ux * ey) / det
            lam = min(max((dx * uy - dy * ux) / det, 0.0), 1.0)
            if tau <= 0.0 or (1.0 - lam) * h[j] + lam * h[l] <= h[i]:
                continue
            found[i] = 1.0
            Tj, Tl = T_old[j], T_old[l]
            if (lam < 1.0 and not np.isfinite(Tj)) or (lam > 0.0 and not np.isfinite(Tl)):
                continue
            Tp = (1.0 - lam) * Tj + lam * Tl if 0.0 < lam < 1.0 else (Tj if lam == 0.0 else Tl)
            cand[i] = min(cand[i], Tp + tau / speed0)


@numba.njit(cache=True)
def drain_times(cand, found, not_top, cand_edge, T):
    """T ← the candidates; sources (no uphill ray, the highest of their neighbours) 0; a vertex with a
    higher neighbour but no uphill ray (beside a peak that is not a vertex): along its higher edges."""
    for i in range(T.shape[0]):
        if found[i] > 0.0 and np.isfinite(cand[i]):
            T[i] = cand[i]
        elif found[i] > 0.0 or not_top[i] > 0.0:      # no ray reaches a drained time yet: along the edges
            T[i] = cand_edge[i]
        elif not_top[i] == 0.0:
            T[i] = 0.0
        else:
            T[i] = cand_edge[i]


@numba.njit(cache=True)
def outflow_shares(cells, drained_vertex, R, rdof, area, nbr, fnormal_cell, flength_cell, g, fvert_cell, eps2,
                   owned, sent, to_outflow, moved):
    """sent[c, k] ← the mass drained triangle c sends across its facet k; to_outflow[side] += what it sends
    through open sides; its R ← 0.  A drained triangle without an outflow facet keeps its layer."""
    for c in range(owned):
        for k in range(3):
            sent[c, k] = 0.0
        if not (drained_vertex[cells[c, 0]] and drained_vertex[cells[c, 1]] and drained_vertex[cells[c, 2]]):
            continue
        r = R[rdof[c]]
        if r == 0.0:
            continue
        total = 0.0
        w = np.zeros(3)
        for k in range(3):
            if nbr[c, k] == -1:                           # a wall
                continue
            i, j = fvert_cell[c, k, 0], fvert_cell[c, k, 1]
            gx, gy = 0.5 * (g[i, 0] + g[j, 0]), 0.5 * (g[i, 1] + g[j, 1])
            inv = 1.0 / math.sqrt(gx * gx + gy * gy + eps2)
            sn = -(gx * fnormal_cell[c, k, 0] + gy * fnormal_cell[c, k, 1]) * inv
            w[k] = flength_cell[c, k] * max(sn, 0.0)
            total += w[k]
        if total <= 0.0:
            continue
        mass = r * area[c]
        for k in range(3):
            share = mass * (w[k] / total)
            nb = nbr[c, k]
            if nb >= 0:
                sent[c, k] = share
            elif nb <= -2:
                to_outflow[-2 - nb] += share
        R[rdof[c]] = 0.0
        moved[0] += mass


@numba.njit(cache=True)
def receive(nbr, back, sent, R, rdof, inv_area, owned):
    """R of every owned triangle += what its neighbours sent it, in its own facet order."""
    for c in range(owned):
        total = 0.0
        for k in range(3):
            nb = nbr[c, k]
            if nb >= 0:
                total += sent[nb, back[c, k]]
        if total != 0.0:
            R[rdof[c]] += total * inv_area[c]


class DrainedSet:
    """The drained set of a table's finite-volume layer (module doc): the drain times of the vertices,
    the drained vertices, and the post-step device."""

    def __init__(self, surface):
        self.surface = s = surface
        fv = s.fv
        law = s.smodel.model.velocity.speed_law()
        self.speed0 = float(M.law_speed(*law, 0.0))
        self._Tf = compat.function(s.Vh, "drain_time")
        self.T = self._Tf.x.array
        self.T[:] = np.inf
        self.drained = np.zeros(len(self.T), dtype=np.bool_)
        self.area = 1.0 / fv.inv_area
        self._cand = compat.function(s.Vh, "drain_time_candidate")        # −T, for a max-reduction
        self._found = compat.function(s.Vh, "uphill_ray")
        self._not_top = compat.function(s.Vh, "not_top")
        self._cand_edge = compat.function(s.Vh, "drain_time_along_edges")
        owned = s.ncells
        cells = fv.cells_all[:owned]
        # each owned triangle's facets: outward normal, length, vertices (vector rows), as FiniteVolumeLayer
        P = s.X[cells]
        self.fnormal = np.zeros((owned, 3, 2))
        self.flength = np.zeros((owned, 3))
        self.fvert = np.zeros((owned, 3, 2), np.int64)
        for k in range(3):
            a, b, o = P[:, (k + 1) % 3], P[:, (k + 2) % 3], P[:, k]
            t = b - a
            length = np.linalg.norm(t, axis=1)
            n = np.stack([t[:, 1], -t[:, 0]], axis=1) / length[:, None]
            n[np.einsum("ij,ij->i", n, 0.5 * (a + b) - o) < 0] *= -1.0
            self.fnormal[:, k], self.flength[:, k] = n, length
            self.fvert[:, k, 0] = s._node_of_vertex[cells[:, (k + 1) % 3]]
            self.fvert[:, k, 1] = s._node_of_vertex[cells[:, (k + 2) % 3]]
        # back[c, k]: the local facet of neighbour nbr[c, k] that faces c
        c2f, _, _ = compat.cell_facet_topology(s.mesh)
        self.back = np.zeros((owned, 3), np.int64)
        for k in range(3):
            nb = fv.nbr[:, k]
            has = nb >= 0
            facet = c2f[np.arange(owned), k]
            match = c2f[np.where(has, nb, 0)] == facet[:, None]
            self.back[has, k] = np.argmax(match[has], axis=1)
        ncl = len(fv.cells_all)
        self.sent = np.zeros((ncl, 3))
        self.to_outflow = np.zeros(max(len(s.sides.open_tags), 1))
        self.moved = np.zeros(1)
        if s.comm.size > 1:
            self._sentf = compat.function(compat.space_on(s.mesh, "DG", 0, shape=(3,)), "drained_sent")
            self._sdofs = np.ascontiguousarray(compat.cell_dofs(self._sentf.function_space)[:, 0], dtype=np.int64)

    def restore(self, T_owned: np.ndarray, drained_owned: np.ndarray) -> None:
        """The drain times and drained flags of the owned vertices from a checkpoint (ghosts updated)."""
        s = self.surface
        self.T[: s.nh] = T_owned
        compat.scatter_forward(self._Tf)
        flag = compat.function(s.Vh, "drained")
        flag.x.array[: s.nh] = drained_owned
        compat.scatter_forward(flag)
        self.drained[:] = flag.x.array > 0.5
        s.freeze(self.drained)

    def update_times(self, t: float) -> None:
        """The Jacobi sweep of the drain times (from the loaded heap and its vertex gradients), and the
        vertices drained by time t (collective)."""
        s = self.surface
        cand, found, not_top = self._cand.x.array, self._found.x.array, self._not_top.x.array
        edge = self._cand_edge.x.array
        cand[:] = np.inf
        edge[:] = np.inf
        found[:] = 0.0
        not_top[:] = 0.0
        drain_candidates(s.X, s.cells_h, s.h.x.array, s.grad_h.x.array.reshape(-1, 2), s._node_of_vertex, self.T,
                         self.speed0, cand, found, not_top, edge)
        if s.comm.size > 1:
            for f in (self._cand, self._cand_edge):
                np.negative(f.x.array, out=f.x.array)
                compat.ghost_reduce(f, "max")
                np.negative(f.x.array, out=f.x.array)
            compat.ghost_reduce(self._found, "max")
            compat.ghost_reduce(self._not_top, "max")
        drain_times(cand, found, not_top, edge, self.T)
        self.drained |= self.T <= t
        s.freeze(self.drained)

    def apply(self, t: float, h: np.ndarray, R: np.ndarray, outflow: np.ndarray) -> float:
        """After an accepted step at time t: the drain times, then the drained triangles' layers moved
        downhill (R and, on rank 0, the cumulative outflow of each open side, in place).  Returns the
        mass moved on this rank."""
        s, fv = self.surface, self.surface.fv
        s.load(h, R)
        s.update_direction()
        self.update_times(t)
        self.to_outflow[:] = 0.0
        self.moved[:] = 0.0
        Rf = s.R.x.array
        Rf[: s.nR] = R[: s.nR]
        outflow_shares(fv.cells_all, self.drained, Rf, fv.rdof, self.area, fv.nbr, self.fnormal, self.flength,
                       s.grad_h.x.array.reshape(-1, 2), self.fvert, fv.eps2, s.ncells, self.sent, self.to_outflow,
                       self.moved)
        if s.comm.size > 1:
            sf = self._sentf.x.array.reshape(-1, 3)
            sf[self._sdofs[: s.ncells]] = self.sent[: s.ncells]
            compat.scatter_forward(self._sentf)
            self.sent[:] = sf[self._sdofs]
        receive(fv.nbr, self.back, self.sent, Rf, fv.rdof, fv.inv_area, s.ncells)
        R[: s.nR] = Rf[: s.nR]
        if len(s.sides.open_tags):
            total = np.empty(len(s.sides.open_tags))
            s.comm.Allreduce(self.to_outflow[: len(total)], total, op=MPI.SUM)
            if len(outflow):
                outflow[:] += total[: len(outflow)]
        return float(self.moved[0])
