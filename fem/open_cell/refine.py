r"""Adaptive meshes of the open cell: refine on a criterion, transfer conservatively.

The error of every scheme sits at a few kinks of the solution (the uphill front, the
downhill edge of the rolling layer, the crest).  Here the mesh follows them, in the way
of AMRClaw's patches and Basilisk's tree:

* **Hierarchy.**  A uniform base mesh of N₀ cells of size h₀ on [0, L]; base cell i is
  split into 2^ℓᵢ equal cells, 0 ≤ ℓᵢ ≤ ℓ_max, and neighbouring base cells differ by at
  most one level (2:1 balance).
* **Criterion.**  For each field u ∈ {h̃, R} and cell K, the kink indicator

      I_K = |ū_{K−1} − 2ū_K + ū_{K+1}| / h_K · L / max(max|ū|, u₀),

  the second difference of the cell means per length, is of order one where the slope of
  u jumps (a kink) and tends to 0 with h_K where u is smooth (u₀, the field's natural
  scale: ηL for h̃, d for R, keeps a vanishing field's round-off unflagged).  At t = 0 the
  state is smooth but kinks form at once at both ends: a pilot run of `every` steps flags
  them, and the run starts again from t = 0 on that mesh, until the levels stay.  A base cell is flagged if one
  of its cells has I_K > tol; the flags are widened by `buffer` base cells on each side,
  so that a kink cannot leave the refined region before the next regrid.
* **The step.**  The explicit Δt is CFL · min_K h_K / v_K, with v_K the largest
  characteristic speed over K and its neighbours: by default it follows the smallest
  cells (there is no local time stepping).  With `keep_step`, a flagged base cell is
  refined only as far as that minimum is unchanged, 2^ℓ ≤ v_max / v over the base cell,
  so that refined cells sit only where the layer is slow.  On the paper's open cell that
  refines a few cells and does not lower the error: the kinks that carry it travel with
  the fast layer, and the heap's own speed v_uh bounds v_K from below everywhere.
* **Conservative transfer.**  The state moves to the new mesh by the L² projection of
  each field's piecewise polynomial, computed exactly on the common refinement of the two
  meshes (Gauss–Legendre with k = p + 1 points on each piece).  The constants are in the
  test space, so ∫h̃ dx and ∫R dx are kept to round-off; refining alone is exact.

The functions here are NumPy (and two numba loops) on canonical cell arrays: a state is (cells, m) values
of the element dofs, in the layout of `fem.open_cell.fused_stage.FusedRHS.on_vertices`.  The driver is
`fem.open_cell.adaptive_run`.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numba
import numpy as np

from fem.core.errors import SceneError


@dataclass(frozen=True)
class AdaptSpec:
    """How the mesh adapts: the base mesh, the deepest level, the criterion and how often."""

    base_cells: int
    max_level: int = 3
    tol: float = 0.25           # the kink indicator above which a base cell is refined
    every: int = 8              # steps between regrids
    buffer: int | None = None   # base cells added on each side of a flag (None: from CFL·every)
    keep_step: bool = False     # refine only as far as the explicit step allows (default: Δt follows)

    def __post_init__(self):
        if self.base_cells < 2:
            raise SceneError(f"adapt: base_cells must be ≥ 2, got {self.base_cells}")
        if not 0 <= self.max_level <= 12:
            raise SceneError(f"adapt: max_level must be in 0…12, got {self.max_level}")
        if not self.tol > 0.0:
            raise SceneError(f"adapt: tol must be > 0, got {self.tol}")
        if self.every < 1:
            raise SceneError(f"adapt: every must be ≥ 1 step, got {self.every}")
        if self.buffer is not None and self.buffer < 0:
            raise SceneError(f"adapt: buffer must be ≥ 0, got {self.buffer}")

    def buffer_cells(self, cfl: float) -> int:
        """Base cells of margin: a feature moves at most CFL·h₀ per step (Δt ≤ CFL h₀ / v_max)."""
        return self.buffer if self.buffer is not None else int(np.ceil(cfl * self.every)) + 1


# -- the hierarchy --------------------------------------------------------------------------
def vertices(length: float, levels: np.ndarray) -> np.ndarray:
    """The sorted vertices of the mesh whose base cell i is split into 2^levels[i] cells."""
    levels = np.asarray(levels, dtype=np.int64)
    n0 = len(levels)
    counts = 2 ** levels
    base = np.repeat(np.arange(n0), counts)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    within = np.arange(counts.sum()) - np.repeat(first, counts)
    left = (base + within / counts[base]) * (length / n0)
    return np.concatenate([left, [length]])


def base_of_cells(levels: np.ndarray) -> np.ndarray:
    """For each cell of the mesh, the base cell it lies in."""
    levels = np.asarray(levels, dtype=np.int64)
    return np.repeat(np.arange(len(levels)), 2 ** levels)


def balance(levels: np.ndarray) -> np.ndarray:
    """The smallest levels ≥ `levels` whose neighbours differ by at most one (2:1 balance)."""
    out = np.asarray(levels, dtype=np.int64).copy()
    while True:
        lifted = np.maximum(out, np.maximum(np.concatenate([[0], out[:-1]]), np.concatenate([out[1:], [0]])) - 1)
        if np.array_equal(lifted, out):
            return out
        out = lifted


def dilate(flags: np.ndarray, width: int) -> np.ndarray:
    """Flags widened by `width` cells on each side."""
    if width == 0 or not flags.any():
        return flags.copy()
    c = np.concatenate([[0], np.cumsum(flags.astype(np.int64))])
    i = np.arange(len(flags))
    lo, hi = np.maximum(i - width, 0), np.minimum(i + width + 1, len(flags))
    return (c[hi] - c[lo]) > 0


# -- the criterion --------------------------------------------------------------------------
def kink_indicator(edges: np.ndarray, means: np.ndarray, floor: float) -> np.ndarray:
    """I_K = |ū_{K−1} − 2ū_K + ū_{K+1}| / h_K · L / max(max|ū|, floor) per cell (0 at the two
    ends); the floor (the field's natural scale) keeps round-off in a vanishing field unflagged."""
    out = np.zeros(len(means))
    if len(means) < 3:
        return out
    scale = max(float(np.max(np.abs(means))), floor)
    h = np.diff(edges)
    length = edges[-1] - edges[0]
    out[1:-1] = np.abs(means[:-2] - 2.0 * means[1:-1] + means[2:]) / h[1:-1] * (length / scale)
    return out


def target_levels(spec: AdaptSpec, edges: np.ndarray, levels: np.ndarray, field_means: list[tuple],
                  cell_speed: np.ndarray, cfl: float) -> np.ndarray:
    """The levels of the next mesh: flagged base cells (widened by the buffer) refined to max_level,
    or with keep_step only as far as the step allows (2^ℓ ≤ v_max / v over the base cell), then
    2:1 balanced.  field_means: (cell means, floor) of each field."""
    starts = np.concatenate([[0], np.cumsum(2 ** np.asarray(levels, dtype=np.int64))[:-1]])
    indicator = np.zeros(len(edges) - 1)
    for means, floor in field_means:
        indicator = np.maximum(indicator, kink_indicator(edges, means, floor))
    flagged = np.maximum.reduceat(indicator, starts) > spec.tol     # base cells are runs of cells
    flagged = dilate(flagged, spec.buffer_cells(cfl))
    v_base = np.maximum.reduceat(cell_speed, starts)                # the fastest speed in each base cell
    if spec.keep_step:
        allowed = np.floor(np.log2(np.max(cell_speed) / v_base) + 1e-12).astype(np.int64)
    else:
        allowed = np.full(len(v_base), spec.max_level)
    new = np.where(flagged, np.clip(allowed, 0, spec.max_level), 0)
    return balance(new)


# -- conservative transfer -------------------------------------------------------------------
def lagrange_basis(nodes: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(len(s), len(nodes)) values at s ∈ [0, 1] of the Lagrange basis of the reference nodes."""
    V = np.vander(nodes, len(nodes), increasing=True)
    P = np.vander(s, len(nodes), increasing=True)
    return np.linalg.solve(V.T, P.T).T


def transfer(old_x: np.ndarray, old: np.ndarray, new_x: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """The L² projection of one field's piecewise polynomial (old: (cells, k) nodal values at the
    reference nodes of each cell of old_x) onto the same space on the mesh new_x, computed exactly
    on the common refinement: (new cells, k) nodal values.  Keeps ∫u dx to round-off."""
    if not (old_x[0] == new_x[0] and old_x[-1] == new_x[-1]):
        raise ValueError("transfer: the two meshes must cover the same interval")
    return _project(np.asarray(old_x, float), np.ascontiguousarray(old, dtype=float), np.asarray(new_x, float),
                    *_projection_data(tuple(float(r) for r in nodes)))


@functools.lru_cache(maxsize=None)
def _projection_data(nodes: tuple) -> tuple:
    """Gauss points and weights on [0, 1] (k of them), the monomial coefficients of the
    Lagrange basis (φⱼ(s) = Σₚ sᵖ C[p, j]) and the inverse reference mass matrix."""
    nodes = np.array(nodes)
    k = len(nodes)
    g, w = np.polynomial.legendre.leggauss(k)
    monomial_to_basis = np.linalg.inv(np.vander(nodes, k, increasing=True))
    gm, wm = np.polynomial.legendre.leggauss(k + 1)
    B = lagrange_basis(nodes, 0.5 * (gm + 1.0))
    mass_inv = np.linalg.inv(B.T @ (B * (0.5 * wm)[:, None]))
    return 0.5 * (g + 1.0), 0.5 * w, monomial_to_basis, mass_inv


@numba.njit(cache=True)
def _basis(C, s, out):
    k = C.shape[0]
    for j in range(k):
        v = 0.0
        p = 1.0
        for q in range(k):
            v += p * C[q, j]
            p *= s
        out[j] = v


@numba.njit(cache=True)
def _project(old_x, old, new_x, s, w, C, mass_inv):
    """The loop of `transfer`: the pieces of the common refinement, left to right."""
    k = old.shape[1]
    n_new = new_x.shape[0] - 1
    rhs = np.zeros((n_new, k))
    phi_o = np.zeros(k)
    phi_n = np.zeros(k)
    i = 0
    j = 0
    a = old_x[0]
    while i < old_x.shape[0] - 1 and j < n_new:
        b = min(old_x[i + 1], new_x[j + 1])
        if b > a:
            ho = old_x[i + 1] - old_x[i]
            hn = new_x[j + 1] - new_x[j]
            for q in range(k):
                x = a + (b - a) * s[q]
                _basis(C, (x - old_x[i]) / ho, phi_o)
                _basis(C, (x - new_x[j]) / hn, phi_n)
                u = 0.0
                for r in range(k):
                    u += old[i, r] * phi_o[r]
                for r in range(k):
                    rhs[j, r] += w[q] * (b - a) * u * phi_n[r]
        a = b
        if old_x[i + 1] <= b:
            i += 1
        if new_x[j + 1] <= b:
            j += 1
    out = np.zeros((n_new, k))
    for j in range(n_new):
        hn = new_x[j + 1] - new_x[j]
        for r in range(k):
            v = 0.0
            for c in range(k):
                v += mass_inv[r, c] * rhs[j, c]
            out[j, r] = v / hn
    return out


def mean_weights(nodes: np.ndarray) -> np.ndarray:
    """∫₀¹ φⱼ ds of the Lagrange basis: the cell mean is Σⱼ wⱼ uⱼ."""
    g, w = np.polynomial.legendre.leggauss(len(nodes) + 1)
    return (0.5 * w) @ lagrange_basis(nodes, 0.5 * (g + 1.0))
