"""Errors of a gathered finite-element field against a reference function of (x, t)."""
from __future__ import annotations

import numpy as np

GAUSS_POINTS = 8


def evaluate(node_x: np.ndarray, nodal: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points x and values of the per-cell Lagrange polynomials at reference points s ∈ [0, 1].

    node_x, nodal: (ncells, k) sorted node coordinates and values (k = 1: constant on the cell,
    then node_x holds the cell's two vertices).
    """
    if nodal.shape[1] == 1:
        xl, xr = node_x[:, :1], node_x[:, -1:]
        x = xl + (xr - xl) * s[None, :]
        return x, np.repeat(nodal, len(s), axis=1)
    xl, xr = node_x[:, :1], node_x[:, -1:]
    x = xl + (xr - xl) * s[None, :]
    vals = np.zeros_like(x)
    k = nodal.shape[1]
    for j in range(k):
        basis = np.ones_like(x)
        for m in range(k):
            if m != j:
                basis *= (x - node_x[:, m:m + 1]) / (node_x[:, j:j + 1] - node_x[:, m:m + 1])
        vals += nodal[:, j:j + 1] * basis
    return x, vals


def sample(vertex_x: np.ndarray, node_x: np.ndarray, nodal: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Values of a gathered piecewise polynomial at points x (inside [vertex_x[0,0], vertex_x[-1,1]])."""
    cell = np.clip(np.searchsorted(vertex_x[:, 0], x, side="right") - 1, 0, len(vertex_x) - 1)
    if nodal.shape[1] == 1:
        return nodal[cell, 0]
    nx, vals = node_x[cell], nodal[cell]
    out = np.zeros_like(x, dtype=float)
    k = nodal.shape[1]
    for j in range(k):
        basis = np.ones_like(out)
        for m in range(k):
            if m != j:
                basis *= (x - nx[:, m]) / (nx[:, j] - nx[:, m])
        out += vals[:, j] * basis
    return out


def l1_error(vertex_x: np.ndarray, node_x: np.ndarray, nodal: np.ndarray, exact,
             window: tuple[float, float] | None = None) -> tuple[float, float, float]:
    """(∫|u_h − u| dx, ∫|u| dx, max |u_h − u| at the quadrature points) by Gauss quadrature per cell.

    With a window (a, b), only the cells lying inside [a, b] count.
    """
    if window is not None:
        keep = (vertex_x[:, 0] >= window[0]) & (vertex_x[:, 1] <= window[1])
        vertex_x, node_x, nodal = vertex_x[keep], node_x[keep], nodal[keep]
    g, w = np.polynomial.legendre.leggauss(GAUSS_POINTS)
    s, w = 0.5 * (g + 1.0), 0.5 * w
    nx = vertex_x if nodal.shape[1] == 1 else node_x
    x, uh = evaluate(nx, nodal, s)
    u = exact(x.ravel()).reshape(x.shape)
    jac = (vertex_x[:, 1] - vertex_x[:, 0])[:, None]
    err = np.abs(uh - u)
    return float(np.sum(err * w * jac)), float(np.sum(np.abs(u) * w * jac)), float(err.max())


def floored_relative(errors: list[float], norms: list[float], floor: float = 0.05) -> list[float]:
    """err / max(norm, floor · max norm): each frame against its own size, floored."""
    top = max(norms) if norms else 0.0
    return [e / max(n, floor * top) if max(n, floor * top) > 0 else 0.0 for e, n in zip(errors, norms)]


def exact_cell_averages(edges: np.ndarray, exact, breaks=(), points: int = GAUSS_POINTS) -> np.ndarray:
    """Cell averages of a function of x over cells [edges[i], edges[i+1]], by Gauss quadrature
    on each cell split at the given break points (the kinks of a piecewise-smooth solution)."""
    edges = np.asarray(edges, float)
    g, w = np.polynomial.legendre.leggauss(points)
    s, w = 0.5 * (g + 1.0), 0.5 * w
    cuts = np.unique(np.concatenate([edges, [b for b in breaks if edges[0] < b < edges[-1]]]))
    a, b = cuts[:-1], cuts[1:]
    x = a[:, None] + (b - a)[:, None] * s[None, :]
    piece = (exact(x.ravel()).reshape(x.shape) * w).sum(axis=1) * (b - a)
    owner = np.searchsorted(edges, 0.5 * (a + b), side="right") - 1
    return np.bincount(owner, weights=piece, minlength=len(edges) - 1) / np.diff(edges)


def fe_cell_averages(vertex_x: np.ndarray, node_x: np.ndarray, nodal: np.ndarray) -> np.ndarray:
    """Exact cell averages of gathered per-cell Lagrange polynomials (Gauss, exact to degree 15)."""
    if nodal.shape[1] == 1:
        return nodal[:, 0].copy()
    g, w = np.polynomial.legendre.leggauss(GAUSS_POINTS)
    _, vals = evaluate(node_x, nodal, 0.5 * (g + 1.0))
    return vals @ (0.5 * w)


def average_errors(edges: np.ndarray, approx: np.ndarray, exact: np.ndarray) -> tuple[float, float, float]:
    """(Σ|ū_h − ū|Δx, Σ|ū|Δx, max |ū_h − ū|) of cell averages: the L1 error, the L1 norm, the L∞ error."""
    dx = np.diff(edges)
    diff = np.abs(approx - exact)
    return float(np.sum(diff * dx)), float(np.sum(np.abs(exact) * dx)), float(diff.max())
