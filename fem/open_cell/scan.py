"""One compiled pass over the state after each step, for the stepper's post-step control.

After a step the control needs: values below the smallest normal double set to 0 (see
`stepper.SUBNORMAL`), whether every entry is finite, max R and where it is, min R, and
∫R dx = Σ wⱼ Rⱼ with the exact weights wⱼ = ∫φⱼ dx of the R dofs.  Done with NumPy these
are six passes and a dozen temporary arrays: about 250 µs per step at 800 DG-P1 cells,
more than the four Runge–Kutta stages of the step.  Here they are two loops.
"""
from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def flush_subnormal(a, tiny):
    """a[i] ← 0 where |a[i]| < tiny (in place)."""
    for i in range(a.shape[0]):
        if abs(a[i]) < tiny:
            a[i] = 0.0


@numba.njit(cache=True)
def scan_R(a, R_dofs, R_weights):
    """(all entries of a finite, max R, index of its first occurrence in R_dofs (−1 if
    none), min R, Σ wⱼ Rⱼ) for the R values a[R_dofs]."""
    finite = True
    for i in range(a.shape[0]):
        if not np.isfinite(a[i]):
            finite = False
            break
    top = -np.inf
    bottom = np.inf
    where = -1
    total = 0.0
    for j in range(R_dofs.shape[0]):
        r = a[R_dofs[j]]
        if r > top:
            top = r
            where = j
        if r < bottom:
            bottom = r
        total += R_weights[j] * r
    return finite, top, where, bottom, total


@numba.njit(cache=True)
def flush_and_scan(a, n, tiny, R_dofs, R_weights):
    """flush_subnormal(a[:n]), then scan_R(a): one call after a step."""
    flush_subnormal(a[:n], tiny)
    return scan_R(a, R_dofs, R_weights)


@numba.njit(cache=True)
def p2_lower_bound(R, i, j, k):
    """min over cells of min(a, b) + min(β, 0), β = m − (a + b)/2, for DG-P2 values R[:, (i, j, k)]
    = (end, end, midpoint): a lower bound of the parabola on each cell (+inf without cells)."""
    low = np.inf
    for c in range(R.shape[0]):
        a, b, m = R[c, i], R[c, j], R[c, k]
        bound = min(a, b) + min(m - 0.5 * (a + b), 0.0)
        if bound < low:
            low = bound
    return low


class StateScan:
    """The post-step pass of one discretisation: `flush` and `__call__` on the owned array."""

    def __init__(self, R_dofs: np.ndarray, R_weights: np.ndarray, tiny: float):
        self.R_dofs = np.ascontiguousarray(R_dofs, dtype=np.int64)
        self.R_weights = np.ascontiguousarray(R_weights, dtype=np.float64)
        self.tiny = float(tiny)

    def flush(self, a: np.ndarray) -> None:
        flush_subnormal(a, self.tiny)

    def __call__(self, a: np.ndarray) -> tuple[bool, float, int, float, float]:
        return scan_R(a, self.R_dofs, self.R_weights)

    def flush_and_scan(self, a: np.ndarray, n: int) -> tuple[bool, float, int, float, float]:
        return flush_and_scan(a, n, self.tiny, self.R_dofs, self.R_weights)
