r"""The steady solve of a pouring scene: the equilibrium, marched to in pseudo-time with each unknown's own step.

Under a source f > 0 on every triangle of a table with an open side, the heap's equilibrium is unique
(h = θ_n δ, the flux equal to the source collected along the uphill ray: docs/2d.md), whatever the
path to it.  So the path may be changed: the steady solve integrates

    dy/dτ = D f(y),

with f the finite volume's rates (fem.table.scheme) and D a positive diagonal, to f(y) = 0.  Each
unknown steps at its own forward-Euler bound instead of the table's smallest: a triangle's layer at

    1 / (3 max_e |e| v(R_top) / |T| + E θ_n / d_dep),

the finite volume's positivity bound (fem.table.finite_volume) with every facet taken as an outflow
and R_top the largest mean of the triangle and its face neighbours (its midpoint values lie within
them), so that a stage which turns the flow onto another facet stays within it; a vertex's heap at
its own altitude bound a_i / E_max (a_i the smallest altitude of its triangles, over every rank).
The time-stepped run steps every unknown at the table's smallest bound.
Every stage is the time-accurate scheme's stage, scaled component by component, so each unknown's
update stays the convex combination of forward-Euler steps within its own bound that keeps R ≥ 0 and
the heap monotone; the steady states of the two runs are the same discrete equations.  What is lost is
the transient: pseudo-time is not time, and only the equilibrium is written.

**When it is settled.**  The raw rates f at each accepted state (the step bound's evaluation) give

- the flux balance |Σ_sides q − S| / S, q the outflow rate of each open side and S = Σ |T| f_T the
  source's total: the steady state's mass balance;
- the residual (Σ m_i |dh_i/dt| + Σ |T| |dR_T/dt|) / S, the L1 rate of change of the whole state.

The solve stops when both are below their tolerances for `window` steps in a row.  Neither alone is
enough: deposition moves R into h with no net change of mass, so the flux balance can hold while the
heap still grows; and the residual has a floor where the discrete equilibrium chatters (the L-shape's
re-entrant corner, where the flux converges to a point: 1.9e-3 on 5 d cells, as in the time-accurate
run).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from mpi4py import MPI

from fem import model as M


@dataclass(frozen=True)
class SteadySpec:
    """[steady]: solve for the equilibrium of a pouring scene instead of the transient (module doc)."""
    tolerance: float = 1e-4          # the section makes the run a steady solve (fem.table.steady: the finite
                                     # volume, a source > 0 everywhere and constant in time, no output.times;
                                     # one frame); it settles when |Σ outflow − source| / source ≤ tolerance
    residual: float = 1e-2           # and (Σ m|dh/dt| + Σ |T||dR/dt|) / source ≤ residual (the state's L1 rate)
    window: int = 10                 # both held for this many steps in a row
    max_steps: int = 100_000         # a solve that has not settled by then stops with an error


class LocalSteps:
    """The diagonal D of the pseudo-time solve and its settling test, for a TableScheme with the finite volume."""

    def __init__(self, surf, spec: SteadySpec, source_total: float):
        self.surf, self.spec, self.source_total = surf, spec, float(source_total)
        E = surf.smodel.model.exchange.max_rate()
        from fem.core import compat         # (dolfinx: not needed to read a scene)

        rate = compat.function(surf.Vh, "heap_rate")         # E / a_i, the largest over every rank's triangles
        r = rate.x.array
        r[:] = 0.0
        for k in range(3):
            np.maximum.at(r, surf.cells_h[:, k], E / surf.altitudes)
        compat.ghost_reduce(rate, "max")
        self.heap_bound = 1.0 / r[: surf.nh]                 # each owned vertex's forward-Euler bound
        self.facet_rate = 6.0 / surf.altitudes               # 3 max_e |e| / |T| (|T| = max_e |e| × altitude / 2)
        self.D_h = np.ones(surf.nh)
        self.D_R = np.ones(surf.nR)
        self.balance = self.residual = np.inf
        self.held = 0
        self.outflow_rate = np.zeros(0)
        self.history: list[tuple[int, float, float]] = []      # (step, flux balance, residual) of each state

    def update(self, f_h: np.ndarray, f_R: np.ndarray, outflow: np.ndarray) -> float:
        """From the raw rates of the accepted state (after the step bound's evaluation, which left the
        state in the scheme's Functions): the settling figures, the new D, and the forward-Euler bound
        of the step (the smallest over every unknown; collective).  `outflow`: the outflow rate of each
        open side (rank 0; empty elsewhere)."""
        surf, fv, comm = self.surf, self.surf.fv, self.surf.comm
        self.outflow_rate = np.array(outflow)
        outflow_total = comm.bcast(float(np.sum(outflow)), root=0)
        S = self.source_total
        local = float(surf.lumped @ np.abs(f_h[: surf.nh]) + surf.areas_cell @ np.abs(surf.cell_means(f_R)))
        self.residual = comm.allreduce(local) / S
        self.balance = abs(outflow_total - S) / S
        ok = self.balance <= self.spec.tolerance and self.residual <= self.spec.residual
        self.held = self.held + 1 if ok else 0
        self.history.append((len(self.history), self.balance, self.residual))
        # each triangle's bound whatever the direction ((s·n)⁺ ≤ 1 on every facet) at the largest layer
        # of it and its neighbours (its midpoint values lie within those means): a stage that turns the
        # flow onto another facet stays within it
        means = surf.R.x.array[fv.rdof]
        top = means[: fv.owned].copy()
        for k in range(3):
            nb = fv.nbr[:, k]
            inside = nb >= 0
            top[inside] = np.maximum(top[inside], means[nb[inside]])
        law = fv.law
        speed = M.law_speed(law[0], law[1], law[2], np.maximum(top, 0.0))
        bound_R = 1.0 / (self.facet_rate * speed + fv.dep_rate)
        base = comm.allreduce(float(min(np.min(bound_R, initial=np.inf), np.min(self.heap_bound, initial=np.inf))),
                              op=MPI.MIN)
        self.D_R[fv.rdof[: fv.owned]] = bound_R / base
        np.divide(self.heap_bound, base, out=self.D_h)
        return base

    @property
    def settled(self) -> bool:
        return self.held >= self.spec.window

    def scale(self, f_h: np.ndarray, f_R: np.ndarray) -> None:
        """f ← D f (owned entries)."""
        f_h *= self.D_h
        f_R *= self.D_R
