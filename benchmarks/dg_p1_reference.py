r"""A hand-written compiled DG-P1 stage of fem's scheme: the floor for `fem.open_cell.fused_stage`.

Not a dependency of fem: the reference loop that `benchmarks/stage_cost.py` times side by
side with the fused stage, for the saturated exchange E = v_uh and the linear velocity
v(R) = Γ(R + d).  It computes the same semi-discrete operator as `fem.core.forms.dg_residual`,
written out by hand.  On a cell K = [x_l, x_r] of size h, with nodal P1 values
(h̃_l, h̃_r) and (R_l, R_r), φ_l = 1 − s and φ_r = s:

* static phase, advective upwind, inflow h̃ = 0 at x = 0 (flow to +x):

      A_h,i = E (h̃_r − h̃_l)/2 + δ_il E (h̃_l − h̃⁻),   h̃⁻ = the left neighbour's h̃_r (0 at x = 0);

* rolling phase, ∂R/∂t − ∂Q/∂x = 0, Godunov flux Q̂ = Q(the right state) at each facet,
  Q(R_in = 0) = 0 at x = L and the interior trace at x = 0:

      A_R,i = ∫_K Q(R) φ_i' dx − (Q̂(x_r) φ_i(x_r) − Q̂(x_l) φ_i(x_l)),

  with ∫_K Q(R) dx by two-point Gauss (exact: Q is quadratic);
* b_h = −A_h, b_R = −A_R + A_h (the exchange), and u̇ = M⁻¹ b with M⁻¹ = (2/h)[[2, −1], [−1, 2]].

The state is in canonical order: cells sorted by x, per cell (h̃_l, h̃_r, R_l, R_r).
"""
from __future__ import annotations

import numba
import numpy as np

_G = 0.5 / np.sqrt(3.0)         # Gauss points 1/2 ∓ 1/(2√3) on the reference cell


@numba.njit(cache=True)
def stage(u, f, x, v_uh, gamma, d):
    """f ← M⁻¹ b(u) for all cells; returns the outflow rate Q(R(0)).  u, f: (cells, 4)."""
    n = u.shape[0]
    E = v_uh
    for K in range(n):
        hl, hr, Rl, Rr = u[K, 0], u[K, 1], u[K, 2], u[K, 3]
        size = x[K + 1] - x[K]
        h_in = u[K - 1, 1] if K > 0 else 0.0
        # the upwind (right) state at the right facet; R_in = 0 at x = L
        R_up = u[K + 1, 2] if K < n - 1 else 0.0
        Q_right = gamma * (0.5 * R_up * R_up + d * R_up)
        Q_left = gamma * (0.5 * Rl * Rl + d * Rl)      # at x_l the upwind state is K's own trace
        Ra = Rl + (0.5 - _G) * (Rr - Rl)
        Rb = Rl + (0.5 + _G) * (Rr - Rl)
        Q_mean = 0.5 * (gamma * (0.5 * Ra * Ra + d * Ra) + gamma * (0.5 * Rb * Rb + d * Rb))  # (1/h)∫Q
        A_h0 = E * (hr - hl) * 0.5 + E * (hl - h_in)
        A_h1 = E * (hr - hl) * 0.5
        A_R0 = -Q_mean + Q_left
        A_R1 = Q_mean - Q_right
        b_h0, b_h1 = -A_h0, -A_h1
        b_R0, b_R1 = -A_R0 + A_h0, -A_R1 + A_h1
        s = 2.0 / size
        f[K, 0] = s * (2.0 * b_h0 - b_h1)
        f[K, 1] = s * (2.0 * b_h1 - b_h0)
        f[K, 2] = s * (2.0 * b_R0 - b_R1)
        f[K, 3] = s * (2.0 * b_R1 - b_R0)
    R0 = u[0, 2]
    return gamma * (0.5 * R0 * R0 + d * R0)
