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
