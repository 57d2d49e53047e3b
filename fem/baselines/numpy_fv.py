r"""numpy finite-volume baselines for the saturated open cell: what a user would write instead.

Conservative variables q = (h̃, R) and, for the saturated exchange E = v_uh,

    ∂ₜh̃ + ∂ₓ(E h̃) = 0,        ∂ₜR + ∂ₓ(−Q(R) − E h̃) = 0,

so ∂ₜ(h̃ + R) = ∂ₓQ(R): the total is conserved up to the outflow at x = 0.  The flux
Jacobian has the eigenvalues −v(R) < 0 (the rolling layer, eigenvector (0, 1)) and
E > 0 (the static wave), which never change sign.  The exact Riemann solution at an
interface therefore has one wave on each side of it, and the Godunov state q* is
h̃* = h̃_L (the left-going wave does not change h̃) and, across the right-going
contact, Q(R*) + E R* = Q(R_R) + E R_R + E (h̃_R − h̃_L).

Boundaries: h̃ = 0 enters at x = 0 and R = 0 at x = L (ghost states); the other
field leaves (extrapolated ghosts).

* ``numpy-godunov``: first-order Godunov with forward Euler, CFL 0.9;
* ``numpy-muscl``: MUSCL with minmod-limited slopes of (h̃, R) and SSP-RK2 (Heun), CFL 0.45.

Δt = CFL Δx / max(v(max R), E), cut to land on every output time.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from fem.model import ConstantVelocity, LinearVelocity, OpenCell

METHODS = {"numpy-godunov": 0.9, "numpy-muscl": 0.45}


@dataclass
class BaselineResult:
    """Cell averages of R and h̃ at the output times, with the wall time to each of them."""

    edges: np.ndarray
    times: list
    R: list = field(default_factory=list)
    h_tilde: list = field(default_factory=list)
    wall_at: list = field(default_factory=list)   # solve time (s) from t = 0 to each output time
    steps_at: list = field(default_factory=list)
    setup_s: float = 0.0


def star_R(cell: OpenCell, rhs: np.ndarray) -> np.ndarray:
    """R* solving Q(R*) + E R* = rhs (closed forms for the linear and constant velocity)."""
    vel, E = cell.model.velocity, cell.v_uh
    if isinstance(vel, LinearVelocity):
        b = vel.d + E / vel.gamma
        return -b + np.sqrt(np.maximum(b * b + 2.0 * rhs / vel.gamma, 0.0))
    if isinstance(vel, ConstantVelocity):
        return rhs / (vel.v0 + E)
    R = np.maximum(rhs / (cell.model.speed(0.0) + E), 0.0)     # Newton on a convex, increasing map
    for _ in range(30):
        step = (cell.model.flux(R) + E * R - rhs) / (cell.model.speed(R) + E)
        R = np.maximum(R - step, -0.5 * cell.d)
        if np.max(np.abs(step)) < 1e-14 * max(1.0, float(np.max(np.abs(R)))):
            break
    return R


def godunov_flux(cell: OpenCell, hL, RL, hR, RR):
    """Exact Godunov fluxes (F_h, F_R) at interfaces with left/right states."""
    E = cell.v_uh
    Rs = star_R(cell, cell.model.flux(RR) + E * RR + E * (hR - hL))
    Fh = E * hL
    return Fh, -cell.model.flux(Rs) - Fh


def minmod(a, b):
    return np.where(a * b > 0.0, np.sign(a) * np.minimum(np.abs(a), np.abs(b)), 0.0)


class FiniteVolume:
    """The semi-discrete operator dq/dt = −(F_{i+1/2} − F_{i−1/2})/Δx on a uniform mesh."""

    def __init__(self, cell: OpenCell, cells: int, muscl: bool):
        if not cell.model.saturated:
            raise ValueError("the numpy baselines solve the saturated exchange only")
        self.cell, self.n, self.muscl = cell, cells, muscl
        self.dx = cell.L / cells
        self.edges = np.linspace(0.0, cell.L, cells + 1)

    def rhs(self, h, R):
        if self.muscl:
            # ghosts for the boundary cells' slopes: mirrored about the inflow values h̃ = 0 at
            # x = 0 and R = 0 at x = L, linear extrapolation of what leaves; the boundary face
            # states below are the inflow values themselves
            hg = np.concatenate(([-h[0]], h, [2 * h[-1] - h[-2]]))
            Rg = np.concatenate(([2 * R[0] - R[1]], R, [-R[-1]]))
            sh = minmod(hg[1:-1] - hg[:-2], hg[2:] - hg[1:-1])
            sR = minmod(Rg[1:-1] - Rg[:-2], Rg[2:] - Rg[1:-1])
            hL = np.concatenate(([0.0], h + 0.5 * sh))           # left state at faces 0..n
            RL = np.concatenate(([R[0] - 0.5 * sR[0]], R + 0.5 * sR))
            hR = np.concatenate((h - 0.5 * sh, [h[-1] + 0.5 * sh[-1]]))
            RR = np.concatenate((R - 0.5 * sR, [0.0]))
        else:
            hL = np.concatenate(([0.0], h))
            RL = np.concatenate(([R[0]], R))
            hR = np.concatenate((h, [h[-1]]))
            RR = np.concatenate((R, [0.0]))
        Fh, FR = godunov_flux(self.cell, hL, RL, hR, RR)
        return -np.diff(Fh) / self.dx, -np.diff(FR) / self.dx, -FR[0]   # last: the outflow Q at x = 0

    def max_speed(self, R) -> float:
        return max(float(self.cell.model.speed(max(float(R.max()), 0.0))), self.cell.v_uh)


def solve(cell: OpenCell, cells: int, times, method: str = "numpy-muscl",
          cfl: float | None = None) -> BaselineResult:
    """Run one baseline from the paper's initial state (h̃ = ηx, R = 0) through the output times."""
    if method not in METHODS:
        raise ValueError(f"unknown numpy baseline {method!r}; choose from {sorted(METHODS)}")
    cfl = METHODS[method] if cfl is None else cfl
    t_setup = time.perf_counter()
    fv = FiniteVolume(cell, cells, muscl=(method == "numpy-muscl"))
    x0 = fv.edges
    h = cell.eta * 0.5 * (x0[1:] + x0[:-1])                 # exact cell averages of ηx
    R = np.zeros(cells)
    out = BaselineResult(edges=fv.edges, times=list(times), setup_s=time.perf_counter() - t_setup)
    t, steps, start = 0.0, 0, time.perf_counter()
    for t_goal in times:
        while t < t_goal * (1 - 1e-14):
            dt = min(cfl * fv.dx / fv.max_speed(R), t_goal - t)
            dh, dR, _ = fv.rhs(h, R)
            h1, R1 = h + dt * dh, R + dt * dR
            if fv.muscl:
                dh, dR, _ = fv.rhs(h1, R1)
                h1 = 0.5 * (h + h1 + dt * dh)
                R1 = 0.5 * (R + R1 + dt * dR)
            h, R = h1, R1
            t += dt
            steps += 1
            if not np.isfinite(R[0]):
                raise FloatingPointError(f"{method}: non-finite R at t = {t:.6g}")
        out.R.append(R.copy())
        out.h_tilde.append(h.copy())
        out.wall_at.append(time.perf_counter() - start)
        out.steps_at.append(steps)
    return out
