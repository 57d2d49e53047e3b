r"""The radial reduction of a conical heap on an open disc: the reference of the 2-D cone.

A cone h₀ = θ_max (L − r) on the open disc r ≤ L stays radially symmetric.  With the
saturated exchange the static heap is the open cell's in x = L − r (the Hopf–Lax erosion of
a peak keeps the peak sharp): h = θ_n (L − r) + h̃(L − r, t), so the exchange is
v_uh η H(L − r − v_uh t), and the rolling layer obeys

    ∂R/∂t + r⁻¹ ∂(r Q(R))/∂r = v_uh η H(L − r − v_uh t),    R(r, 0) = 0,

with the grains leaving at r = L.  It is solved here by finite volumes on annuli
(exact areas, upwind outward flux, the source averaged exactly over each annulus) with
SSP-RK3, on a fine grid: first order, so the test halves the grid to show it converged.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np


@dataclass(frozen=True)
class ConeReference:
    """R(r, t) at the requested times, and the outflow rate 2πL Q(R(L)) against time."""

    edges: np.ndarray
    times: np.ndarray
    R: np.ndarray               # (times, cells)
    outflow_t: np.ndarray
    outflow_rate: np.ndarray

    def at(self, k: int, r: np.ndarray) -> np.ndarray:
        """R at radii r at output time k (the annulus value)."""
        j = np.clip(np.searchsorted(self.edges, r, side="right") - 1, 0, len(self.edges) - 2)
        return self.R[k][j]


@numba.njit(cache=True)
def _rates(R, edges, area, t, L, v_uh, eta, c, delta, alpha, out):
    n = R.shape[0]
    front = L - v_uh * t
    a1 = alpha + 1.0
    q_in = 0.0
    for j in range(n):
        r = max(R[j], 0.0)
        q = c * ((r + delta) ** a1 - delta ** a1) / a1
        q_out = 2.0 * math.pi * edges[j + 1] * q
        lo, hi = edges[j], edges[j + 1]
        wet = min(max(front, lo), hi)
        src = v_uh * eta * math.pi * (wet * wet - lo * lo)
        out[j] = (q_in - q_out + src) / area[j]
        q_in = q_out
    return q_in


@numba.njit(cache=True)
def _integrate(edges, area, dr, t_out, L, v_uh, eta, c, delta, alpha, cfl, R_out, qt, qr):
    n = edges.shape[0] - 1
    R = np.zeros(n)
    k1 = np.zeros(n)
    u1 = np.zeros(n)
    t = 0.0
    rec = 0
    for k in range(t_out.shape[0]):
        while t < t_out[k] * (1.0 - 1e-14):
            rmax = 0.0
            for j in range(n):
                rmax = max(rmax, R[j])
            vmax = c * (rmax + delta) ** alpha
            dt = cfl * dr / vmax
            if t + dt > t_out[k]:
                dt = t_out[k] - t
            q = _rates(R, edges, area, t, L, v_uh, eta, c, delta, alpha, k1)
            for j in range(n):
                u1[j] = R[j] + dt * k1[j]
            _rates(u1, edges, area, t + dt, L, v_uh, eta, c, delta, alpha, k1)
            for j in range(n):
                u1[j] = 0.75 * R[j] + 0.25 * (u1[j] + dt * k1[j])
            _rates(u1, edges, area, t + 0.5 * dt, L, v_uh, eta, c, delta, alpha, k1)
            for j in range(n):
                R[j] = R[j] / 3.0 + 2.0 / 3.0 * (u1[j] + dt * k1[j])
            t += dt
            if rec < qt.shape[0]:
                qt[rec] = t
                qr[rec] = q
                rec += 1
        R_out[k, :] = R
    return rec


def cone(smodel, L: float, times, cells: int = 4000, cfl: float = 0.9, records: int = 200000) -> ConeReference:
    """The converged radial reference of the cone h₀ = (θ_n + η)(L − r) (saturated exchange)."""
    m = smodel.model
    if not m.saturated:
        raise ValueError("the radial cone reference is for the saturated exchange")
    c, delta, alpha = m.velocity.speed_law()
    edges = np.linspace(0.0, L, cells + 1)
    area = math.pi * (edges[1:] ** 2 - edges[:-1] ** 2)
    times = np.asarray(times, float)
    R = np.zeros((len(times), cells))
    qt, qr = np.zeros(records), np.zeros(records)
    n = _integrate(edges, area, L / cells, times, L, m.exchange.v_uh, m.eta, c, delta, alpha, cfl, R, qt, qr)
    return ConeReference(edges, times, R, qt[:n], qr[:n])


# -- the coupled reduction: the heap and the layer together (any exchange, a seeded layer) ---------------
@numba.njit(cache=True)
def _coupled_rates(h, R, nodes, edges, area, node_area, theta_n, v_uh, xi_prime, saturated, d_dep, c, delta, alpha,
                   dh, dR):
    """dh/dt at the nodes and dR/dt on the annuli of the radial heap (h falls with r; h(L) = 0):

        ∂h/∂t = −E(R)(S − θ_n),   ∂R/∂t + r⁻¹ ∂(r Q(R))/∂r = E(R)(S − θ_n),

    S = −∂h/∂r the slope, upwind for the uphill wave (the annulus below the node), E at the node the
    rate of the mean layer of its two annuli.  The exchange of annulus j is its inner node's, so that
    Σ node_area·h + Σ area·R changes only by the outflow.  Returns the outflow rate 2πL Q(R)."""
    n = R.shape[0]
    a1 = alpha + 1.0
    q_in = 0.0
    for j in range(n):
        r = max(R[j], 0.0)
        q = c * ((r + delta) ** a1 - delta ** a1) / a1 if alpha != 1.0 else c * (0.5 * r * r + delta * r)
        q_out = 2.0 * math.pi * edges[j + 1] * q
        dR[j] = (q_in - q_out) / area[j]
        q_in = q_out
    for i in range(n):                                  # node i, the inner edge of annulus i
        S = (h[i] - h[i + 1]) / (nodes[i + 1] - nodes[i])
        mean = 0.5 * (max(R[i - 1], 0.0) + max(R[i], 0.0)) if i > 0 else max(R[0], 0.0)
        if saturated:
            e = v_uh if S > theta_n else v_uh * min(1.0, mean / d_dep)
        else:
            e = v_uh * mean / (mean + xi_prime)
        rate = e * (S - theta_n)
        dh[i] = -rate
        dR[i] += rate * node_area[i] / area[i]
    dh[n] = 0.0
    return q_in


@numba.njit(cache=True)
def _drain(R, edges, area, t, speed0):
    """The drained disc r < v(0) t: every annulus inside it emptied, its mass added to the first live one."""
    front = speed0 * t
    moved = 0.0
    for j in range(R.shape[0]):
        if edges[j + 1] <= front:
            moved += R[j] * area[j]
            R[j] = 0.0
        else:
            R[j] += moved / area[j]
            break


@numba.njit(cache=True)
def _integrate_coupled(h, R, nodes, edges, area, node_area, t_out, theta_n, v_uh, xi_prime, saturated, d_dep, c,
                       delta, alpha, drained, cfl, h_out, R_out):
    n = R.shape[0]
    dh, dR = np.zeros(n + 1), np.zeros(n)
    h1, R1 = np.zeros(n + 1), np.zeros(n)
    dr = nodes[1] - nodes[0]
    speed0 = c * delta ** alpha
    t = 0.0
    for k in range(t_out.shape[0]):
        while t < t_out[k] * (1.0 - 1e-14):
            rmax = 0.0
            for j in range(n):
                rmax = max(rmax, R[j])
            v = c * (rmax + delta) ** alpha
            dt = cfl / (v / dr + v_uh / dr + v_uh * theta_n / min(xi_prime if not saturated else d_dep, 1e300))
            if t + dt > t_out[k]:
                dt = t_out[k] - t
            _coupled_rates(h, R, nodes, edges, area, node_area, theta_n, v_uh, xi_prime, saturated, d_dep, c, delta,
                           alpha, dh, dR)
            for j in range(n + 1):
                h1[j] = h[j] + dt * dh[j]
            for j in range(n):
                R1[j] = R[j] + dt * dR[j]
            _coupled_rates(h1, R1, nodes, edges, area, node_area, theta_n, v_uh, xi_prime, saturated, d_dep, c, delta,
                           alpha, dh, dR)
            for j in range(n + 1):
                h1[j] = 0.75 * h[j] + 0.25 * (h1[j] + dt * dh[j])
            for j in range(n):
                R1[j] = 0.75 * R[j] + 0.25 * (R1[j] + dt * dR[j])
            _coupled_rates(h1, R1, nodes, edges, area, node_area, theta_n, v_uh, xi_prime, saturated, d_dep, c, delta,
                           alpha, dh, dR)
            for j in range(n + 1):
                h[j] = h[j] / 3.0 + 2.0 / 3.0 * (h1[j] + dt * dh[j])
            for j in range(n):
                R[j] = R[j] / 3.0 + 2.0 / 3.0 * (R1[j] + dt * dR[j])
            t += dt
            if drained:
                _drain(R, edges, area, t, speed0)
        h_out[k, :] = h
        R_out[k, :] = R


@dataclass(frozen=True)
class CoupledConeReference:
    """h(r, t) at the nodes and R(r, t) on the annuli at the requested times."""

    nodes: np.ndarray
    times: np.ndarray
    h: np.ndarray               # (times, nodes)
    R: np.ndarray               # (times, annuli)

    def at(self, k: int, r: np.ndarray) -> np.ndarray:
        """R at radii r at output time k (the annulus value)."""
        j = np.clip(np.searchsorted(self.nodes, r, side="right") - 1, 0, len(self.nodes) - 2)
        return self.R[k][j]

    def h_at(self, k: int, r: np.ndarray) -> np.ndarray:
        return np.interp(r, self.nodes, self.h[k])


def seeded_cone(smodel, L: float, times, R0: float, cells: int = 4000, cfl: float = 0.9,
                deposit_scale: float | None = None) -> CoupledConeReference:
    """The radial reduction of the cone h₀ = (θ_n + η)(L − r) seeded with a layer R0 everywhere, the heap
    and the layer solved together (`_coupled_rates`: finite volumes on annuli, upwind, SSP-RK3).  With an
    exchange that vanishes with R, the drained disc r < v(0) t is imposed exactly (fem.table.drained's
    device in one dimension: nothing flows in at the apex)."""
    m = smodel.model
    c, delta, alpha = m.velocity.speed_law()
    nodes = np.linspace(0.0, L, cells + 1)
    edges = nodes
    area = math.pi * (edges[1:] ** 2 - edges[:-1] ** 2)
    # the node's share: the inner half of its own annulus and the outer half of the one inside it
    mid = 0.5 * (edges[1:] + edges[:-1])
    node_area = np.empty(cells)
    node_area[0] = math.pi * mid[0] ** 2
    node_area[1:] = math.pi * (mid[1:] ** 2 - mid[:-1] ** 2)
    h = (smodel.theta_n + m.eta) * (L - nodes)
    R = np.full(cells, float(R0))
    times = np.asarray(times, float)
    h_out, R_out = np.zeros((len(times), cells + 1)), np.zeros((len(times), cells))
    saturated = m.saturated
    xi = 1.0 if saturated else m.exchange.xi_prime
    d_dep = deposit_scale if deposit_scale is not None else smodel.deposit_scale
    drained = float(m.exchange_rate(0.0)) == 0.0
    _integrate_coupled(h, R, nodes, edges, area, node_area, times, smodel.theta_n, m.exchange.v_uh, xi, saturated,
                       d_dep, c, delta, alpha, drained, cfl, h_out, R_out)
    return CoupledConeReference(nodes, times, h_out, R_out)
