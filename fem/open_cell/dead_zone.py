r"""The dead zone: where an exchange that vanishes with R makes R ≡ 0 exactly.

With E(0) = 0 (the interpolated exchange) the state R = 0 is invariant: along a
characteristic of the R equation, dx/dt = −v(R), the layer obeys dR/dt = E(R) ∂ₓh̃,
so a characteristic that carries R = 0 keeps it, moves at v(0), and the static
profile under it does not change.  Every other characteristic carries R > 0 and
moves faster, v(R) > v(0), away from it.  So with no inflow, R(L, t) = 0, and a
seed R₀(x) that is exactly zero above some x₀,

    R(x, t) = 0  and  h̃(x, t) = h̃(x, t_pass(x))   for  x > x_e(t) = x₀ − v(0) t,

an exact property of the equations, not a result of the numerics.

**Why it must be imposed.**  The zero state is linearly unstable where the heap is
steeper than θ_n: a small R grows like exp(γ ∂ₓh̃ t).  An upwind scheme smears the
edge into an exponential foot R ∝ exp(−κ(x − x_f)) with κ of order 1/h, and the
growth g = γ ∂ₓh̃ pulls that foot uphill: it moves at v(0) − g/κ instead of v(0),
like a pulled front.  The edge then lags by about g t h / (κh), an O(h·t) error that
erodes the heap where it should not.  In the delivered scene it lags 78 d at t₂ on
1000 cells, and the late frames converge at first order.

**The device.**  After every step, the cells that lie entirely above x_e(t) are set to
R = 0, and the mass they held (the smeared foot, material that in the exact solution
has already crossed the edge downhill) is added to the highest live cell as a constant
(or to the outflow once the edge has left the cell).  A dead cell then stays exactly
zero by itself for the explicit DG forms: its fluxes, its exchange and its h̃ rate
are exact floating-point zeros, so its h̃ no longer changes.  ∫(h̃ + R) dx is
unchanged to round-off, and R ≥ 0 is kept.  Every rank knows x_e(t) and all cell
vertices, and the transferred masses are summed in one global order, so a parallel
run equals the serial one bitwise.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI

from fem.core import compat

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Edge:
    """x_e(t) = x0 − speed · t: the uppermost characteristic that carries R = 0."""

    x0: float
    speed: float

    def at(self, t):
        return self.x0 - self.speed * t


def applies(model, R_in: float) -> bool:
    """The dead zone exists when the exchange vanishes with R and nothing flows in at x = L."""
    return float(model.exchange_rate(0.0)) == 0.0 and R_in == 0.0


def initial_edge(disc, owned_array: np.ndarray) -> Edge:
    """The edge of the initial layer: x0 is the top vertex of the highest cell where R(x, 0) is
    not exactly zero (collective)."""
    cell_R = disc.R_cell_dofs()
    xv = compat.cell_vertex_x(disc.mesh, disc.ncells)
    live = np.any(owned_array[cell_R] != 0.0, axis=1)
    local_top = float(xv[live, 1].max()) if live.any() else -np.inf
    x0 = disc.mesh.comm.allreduce(local_top, op=MPI.MAX)
    return Edge(x0 if np.isfinite(x0) else 0.0, float(disc.cell.model.speed(0.0)))


class DeadZone:
    """Zeroes the cells above the exact edge, conservatively (collective in `apply`)."""

    def __init__(self, disc, owned_array: np.ndarray):
        self.disc = disc
        comm = disc.mesh.comm
        self.comm = comm
        self.cell_R = disc.R_cell_dofs()                          # (ncells, k) W dofs, sorted by x
        xv = compat.cell_vertex_x(disc.mesh, disc.ncells)
        self.bottom = xv[:, 0].copy()
        self.width = xv[:, 1] - xv[:, 0]
        self.w = disc.weights[self.cell_R]                       # ∫φ of each R dof of each cell
        # every cell's bottom vertex, on every rank: the death events are global knowledge
        self.all_bottoms = np.sort(np.concatenate(comm.allgather(self.bottom)))
        self.global_index = np.searchsorted(self.all_bottoms, self.bottom)
        self.ncells_global = len(self.all_bottoms)
        self.edge = initial_edge(disc, owned_array)
        self.n_dead = self._dead_count(0.0)
        self.changed = False          # did the last `apply` change the state (same on every rank)
        self.moved = 0.0              # Σ |mass moved| over the run
        self.to_outflow = 0.0         # the part that left through x = 0
        log.info("dead zone: R ≡ 0 above x_e(t) = %.6g − %.6g t", self.edge.x0, self.edge.speed)

    def _dead_count(self, t: float) -> int:
        """How many cells (from the top) lie entirely above x_e(t)."""
        return int(self.ncells_global - np.searchsorted(self.all_bottoms, self.edge.at(t), side="left"))

    def restart_at(self, t: float) -> None:
        self.n_dead = self._dead_count(t)

    def apply(self, a: np.ndarray, t: float, every_step: bool) -> float:
        """Zero the dead cells of the owned array `a`; return the mass to add to the outflow.

        Explicit DG keeps dead cells exactly zero, so only the steps where the edge crosses
        a vertex need work (and communication); implicit solves pass `every_step`."""
        n_dead = self._dead_count(t)
        self.changed = False
        if n_dead == self.n_dead and not every_step:
            return 0.0
        self.n_dead = n_dead
        first_dead = self.ncells_global - n_dead                  # global index of the lowest dead cell
        dead = np.flatnonzero(self.global_index >= first_dead)
        vals = a[self.cell_R[dead]]
        nonzero = np.any(vals != 0.0, axis=1)
        dead, vals = dead[nonzero], vals[nonzero]
        mass = np.sum(vals * self.w[dead], axis=1)
        a[self.cell_R[dead]] = 0.0
        pairs = list(zip(self.global_index[dead].tolist(), mass.tolist()))
        if self.comm.size > 1:
            pairs = [p for part in self.comm.allgather(pairs) for p in part]
        self.changed = bool(pairs)             # the same on every rank
        total = 0.0
        for _, m in sorted(pairs, reverse=True):                   # from the top down, on every rank alike
            total += m
            self.moved += abs(m)
        if total == 0.0:
            return 0.0
        receiver = first_dead - 1
        if receiver < 0:
            self.to_outflow += total
            return total
        mine = np.flatnonzero(self.global_index == receiver)
        if len(mine):
            c = mine[0]
            a[self.cell_R[c]] += total / self.width[c]
        return 0.0

    def counters(self) -> dict:
        return {"dead_zone_moved": self.moved, "dead_zone_to_outflow": self.to_outflow}

    def restore(self, counters: dict) -> None:
        self.moved = float(counters.get("dead_zone_moved", 0.0))
        self.to_outflow = float(counters.get("dead_zone_to_outflow", 0.0))
