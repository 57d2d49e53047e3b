r"""The fitted Hamiltonian: the heap's |∇h| from cubic least-squares gradients at the vertices.

The default Hamiltonian of fem.table.scheme ("corrected") is the 1-ring Hopf–Lax steepest descent on
curvature-corrected neighbour values h_j − c_ij.  Its corrections come from area-averaged P1 gradients
and a minmod of three estimates: second order, but biased upward (a maximum over sectors) and with the
mesh's symmetry in its error.  On a cone at 1 d cells, 5–10 d from the apex, the bias is 1.7% of
|∇h| − θ_n and its spread over the angle 1%; the layer rolls along s = −∇h/|∇h|, and an angular error
of s with k lobes changes ∇·s by k times itself, so R shows the six directions of gmsh's hexagonal
patches as spokes.  `scheme.hamiltonian = "fitted"` removes both:

1. **The fit.**  At every vertex i off the table's edge, a weighted least-squares cubic through the
   values of its 2-ring and itself (each equation scaled by 1 at i and (ℓ_i/|x_j − x_i|)⁴ elsewhere, so
   the squared residuals weigh (ℓ_i/|x_j − x_i|)⁸; ℓ_i the rms distance of the stencil): its value c_i
   and gradient g_i.  Exact for cubic heaps, so g_i is third order (fewer than 12 points: a quadratic;
   fewer than 8: a plane).  The coefficients are computed once; a stage is one
   sparse product (`apply_fits`).
2. **Its trust** (`blend_gradients`).  A stencil that crosses a kink (a ridge, a valley, a front) gives
   a wrong g_i.  φ_i = b(|g_i − a_i|/(τ s)) · b(|h_i − c_i|/(ν ℓ_i s)), with a_i the area-averaged
   gradient, s = max(|a_i|, θ_n), b(z) = (1 − z²)² on [0, 1) and 0 beyond, τ = 0.01, ν = 5·10⁻³: the fit
   is trusted where it agrees with the local gradient and its residual is a smooth heap's (a cone's
   residual is below 2·10⁻⁴ ℓ|g| beyond 6 cells from its apex; a kink in the stencil leaves 10⁻³ to
   10⁻¹).  The descent reads a_i + φ_i (g_i − a_i); on the table's edge (one-sided stencils) a_i.
3. **The corrections** (`fitted_descent`).  The sector formula of the default on h_j − c_ij, with
   c_ij = minmod(B, κA, κC) of three estimates of ½ d·D²h·d + ⅙ D³h[d,d,d] (d = x_j − x_i):
   B = h_j − h_i − g_i·d (exact when g_i is), A = ½ d·(g_j − g_i), C = g_j·d − (h_j − h_i), and
   κ_i = 1 + φ_i (2 on the edge).  Where the fit is trusted, 2A and 2C exceed B on a smooth heap, so
   c = B: every plane in the downhill sector then has the gradient g_i, and Ĥ_i = |g_i|.  Where it is
   not, κ = 1 is the default's limiter; across a kink the estimates change sign and c = 0, the monotone
   Hopf–Lax descent, so ridges stay and valleys open.
4. **The dissipation** (`add_dissipation`).  |g_i| alone is a centred scheme: the SSP Runge–Kutta
   methods do not damp it, and on a heap at rest at θ_n with R = 0 (a drained apex) its noise is
   rectified into erosion.  Where none of the corrections at i was limited, Ĥ_i gains
   φ_i α (h_i − c_i)/ℓ_i (α = 2): zero on cubic heaps (fourth order), damping on bumps.

Ĥ stays a maximum over the triangles at i plus a vertex term, so on several ranks the default's ghost
reductions give it.  The fit reads the 2-ring, which a rank's one layer of ghost cells does not hold:
each rank keeps the whole mesh's connectivity from a one-off gather, and every stage fetches the
values of h it reads with one PETSc scatter (tests/test_mpi.py: serial equals two ranks to 1e-12).

Figures (tests/table/test_hamilton_jacobi.py, tests/table/test_fitted.py, docs/2d.md): Ĥ on a cone
falls at order 3.9 to 3e-5 of θ, a twentieth of the default's error; the cone of runs/cone40.toml at
38 cells per radius has an imprint of 1.65% (median ring) and 8.84% (worst) against 9.97% and 22.5%.
The ridge vertices keep their value to 1e-6 of the heap's size, the flanks next to them to 1e-4 (the
default: exact).  The price: the 30° strip's R is 0.69% off at 2.5 d (the default: 0.45%), and a
stage costs 1.35 times the default's (benchmarks/table_fitted_stage.py).
"""
from __future__ import annotations

import numba
import numpy as np
from scipy import sparse

from fem.table.vertex_kernels import cell_layers, minmod3, sector_descent_pre

DEGREE = 3
WEIGHT_POWER = 4          # w_j = (ℓ/|d_j|)^4
DISSIPATION = 2.0         # α
AGREEMENT_TOLERANCE = 0.01  # τ: the fit is trusted where it is within about τ|g| of the area-averaged gradient
RESIDUAL_TOLERANCE = 5e-3  # ν: and where its residual |h_i − c_i| is below about ν ℓ|g|: a smooth heap's, not a kink's


def monomials(dx: np.ndarray, dy: np.ndarray, degree: int) -> np.ndarray:
    """(..., (degree+1)(degree+2)/2) the monomials 1, x, y, x², xy, y², … of the offsets."""
    cols = [dx ** (p - q) * dy ** q for p in range(degree + 1) for q in range(p + 1)]
    return np.stack(cols, axis=-1)


def two_rings(cells: np.ndarray, nv: int) -> sparse.csr_matrix:
    """The 2-ring of every vertex (itself included) of the triangles `cells` as a sparse pattern."""
    r = np.repeat(cells, 3, axis=1).ravel()
    c = np.tile(cells, (1, 3)).ravel()
    A = sparse.csr_matrix((np.ones(len(r)), (r, c)), shape=(nv, nv))
    A.data[:] = 1.0
    A2 = A @ A
    A2.sort_indices()
    return A2


def boundary_vertices(cells: np.ndarray, nv: int) -> np.ndarray:
    """The vertices on a facet that only one triangle holds (the table's edge)."""
    E = np.sort(np.concatenate([cells[:, [0, 1]], cells[:, [1, 2]], cells[:, [2, 0]]]), axis=1)
    key = E[:, 0].astype(np.int64) * nv + E[:, 1]
    u, count = np.unique(key, return_counts=True)
    out = np.zeros(nv, dtype=np.bool_)
    single = u[count == 1]
    out[single // nv] = True
    out[single % nv] = True
    return out


def fit_stencils(X: np.ndarray, rings: sparse.csr_matrix, vertices: np.ndarray):
    """The fits of the module doc at `vertices` (indices into X and `rings`): (ptr, idx, C, ell) with the
    rows C[ptr[k]:ptr[k+1]] = (c, ∂x, ∂y) coefficients of h[idx[ptr[k]:ptr[k+1]]] for vertices[k]."""
    sizes = np.diff(rings.indptr)[vertices]
    ptr = np.zeros(len(vertices) + 1, dtype=np.int64)
    ptr[1:] = np.cumsum(sizes)
    idx = np.empty(ptr[-1], dtype=np.int64)
    C = np.empty((ptr[-1], 3))
    ell = np.empty(len(vertices))
    for size in np.unique(sizes):                        # one batch of equal stencils at a time
        which = np.nonzero(sizes == size)[0]
        starts = rings.indptr[vertices[which]]
        nb = rings.indices[starts[:, None] + np.arange(size)[None, :]]          # (m, size)
        d = X[nb] - X[vertices[which]][:, None, :]
        r2 = np.einsum("msk,msk->ms", d, d)
        scale = np.sqrt(r2.sum(axis=1) / np.maximum(size - 1, 1))
        d = d / scale[:, None, None]
        r2 = r2 / (scale ** 2)[:, None]
        w = np.where(r2 > 0.0, 1.0 / np.where(r2 > 0.0, r2, 1.0) ** (WEIGHT_POWER // 2), 1.0)
        degree = DEGREE if size >= 12 else (2 if size >= 8 else 1)
        M = monomials(d[..., 0], d[..., 1], degree) * w[..., None]
        P = np.linalg.pinv(M) * w[:, None, :]                                   # (m, unknowns, size)
        rows = np.stack([P[:, 0], P[:, 1] / scale[:, None], P[:, 2] / scale[:, None]], axis=-1)
        at = ptr[which][:, None] + np.arange(size)[None, :]                      # the batch's entries
        idx[at] = nb
        C[at] = rows
        ell[which] = scale
    return ptr, idx, C, ell


@numba.njit(cache=True)
def apply_fits(values, ptr, idx, C, out):
    """out[k] ← (c, ∂x, ∂y) of the fit at stencil k from `values` (indexed by idx)."""
    for k in range(ptr.shape[0] - 1):
        c0 = gx = gy = 0.0
        for m in range(ptr[k], ptr[k + 1]):
            v = values[idx[m]]
            c0 += C[m, 0] * v
            gx += C[m, 1] * v
            gy += C[m, 2] * v
        out[k, 0] = c0
        out[k, 1] = gx
        out[k, 2] = gy


@numba.njit(cache=True, inline="always")
def _fitted_corner(ux, uy, wx, wy, gi, gj, gl, dj, dl, kappa_i, inv_u, inv_w, inv_orient):
    """The sector descent at a corner i (edges u to j and w to l, dj = h_j − h_i, dl = h_l − h_i) on the
    corrected values of step 3, and 1.0 if a correction was not B (else 0.0).  gi, gj, gl: the blended
    gradients (x, y) at i, j and l."""
    gi_u = gi[0] * ux + gi[1] * uy
    gj_u = gj[0] * ux + gj[1] * uy
    bj = dj - gi_u
    cj = minmod3(bj, 0.5 * kappa_i * (gj_u - gi_u), kappa_i * (gj_u - dj))
    gi_w = gi[0] * wx + gi[1] * wy
    gl_w = gl[0] * wx + gl[1] * wy
    bl = dl - gi_w
    cl = minmod3(bl, 0.5 * kappa_i * (gl_w - gi_w), kappa_i * (gl_w - dl))
    limited = 1.0 if (cj != bj) | (cl != bl) else 0.0
    return sector_descent_pre(ux, uy, wx, wy, dj - cj, dl - cl, inv_u, inv_w, inv_orient), limited


@numba.njit(cache=True)
def fitted_descent(X, cells, h, g, kappa, inv_len, inv_orient, H, limited):
    """H[i] ← the sector descent at i on the corrected values h_j − minmod(B, κ_i A, κ_i C) (module doc, step 3),
    maximised over this rank's triangles at i: κ_i = 1 is the corrected Hamiltonian's limiter (the fit not
    trusted), κ_i = 2 keeps B on a smooth heap.  limited[i] ← 1 if any correction at i was not B.
    g, kappa: the blended gradients and κ of every local vertex (`blend_gradients`).  Each triangle's
    corners, values and edges are read once (e_k is the edge opposite corner k, from corner k + 1 to k + 2)."""
    H[:] = 0.0
    limited[:] = 0.0
    for c in range(cells.shape[0]):
        i0, i1, i2 = cells[c, 0], cells[c, 1], cells[c, 2]
        h0, h1, h2 = h[i0], h[i1], h[i2]
        g0, g1, g2 = (g[i0, 0], g[i0, 1]), (g[i1, 0], g[i1, 1]), (g[i2, 0], g[i2, 1])
        e0x, e0y = X[i2, 0] - X[i1, 0], X[i2, 1] - X[i1, 1]
        e1x, e1y = X[i0, 0] - X[i2, 0], X[i0, 1] - X[i2, 1]
        e2x, e2y = X[i1, 0] - X[i0, 0], X[i1, 1] - X[i0, 1]
        io, l0, l1, l2 = inv_orient[c], inv_len[c, 0], inv_len[c, 1], inv_len[c, 2]
        v0, f0 = _fitted_corner(e2x, e2y, -e1x, -e1y, g0, g1, g2, h1 - h0, h2 - h0, kappa[i0], l2, l1, io)
        v1, f1 = _fitted_corner(e0x, e0y, -e2x, -e2y, g1, g2, g0, h2 - h1, h0 - h1, kappa[i1], l0, l2, io)
        v2, f2 = _fitted_corner(e1x, e1y, -e0x, -e0y, g2, g0, g1, h0 - h2, h1 - h2, kappa[i2], l1, l0, io)
        H[i0] = max(H[i0], v0)
        H[i1] = max(H[i1], v1)
        H[i2] = max(H[i2], v2)
        limited[i0] = max(limited[i0], f0)
        limited[i1] = max(limited[i1], f1)
        limited[i2] = max(limited[i2], f2)


@numba.njit(cache=True)
def heap_cells_fitted(X, cells, h, g, kappa, areas, cells_R, R, H, layer, means, inv_len, inv_orient, limited):
    """fem.table.scheme.heap_cells with this module's descent."""
    cell_layers(cells, areas, cells_R, R, layer, means)
    fitted_descent(X, cells, h, g, kappa, inv_len, inv_orient, H, limited)


@numba.njit(cache=True, inline="always")
def _bump(z):
    """(1 − z²)² for 0 ≤ z < 1, 0 beyond: a weight that is 1 at 0 and vanishes smoothly at 1."""
    return (1.0 - z * z) ** 2 if z < 1.0 else 0.0


@numba.njit(cache=True)
def blend_gradients(h, fit, ell, area_g, node_of_vertex, on_edge, floor, tau, noise, g, trust, kappa):
    """g[i] ← a_i + φ_i (g_fit − a_i), κ_i ← 1 + φ_i (2 on the edge, where φ = 0) and trust[i] ← φ_i, the trust
    in the fit: φ_i = bump(|g_fit − a_i|/(τ s)) · bump(|h_i − c_i|/(noise ℓ_i s)), s = max(|a_i|, floor), a_i
    the area-averaged gradient.  The first factor keeps the fit where it agrees with the local gradient,
    the second where its residual is a smooth heap's (a kink in the stencil leaves a large one)."""
    for i in range(g.shape[0]):
        ax, ay = area_g[node_of_vertex[i], 0], area_g[node_of_vertex[i], 1]
        phi = 0.0
        if not on_edge[i]:
            dx, dy = fit[i, 1] - ax, fit[i, 2] - ay
            scale = max(np.sqrt(ax * ax + ay * ay), floor)
            phi = _bump(np.sqrt(dx * dx + dy * dy) / (tau * scale)) * _bump(abs(h[i] - fit[i, 0]) / (noise * ell[i] * scale))
        g[i, 0] = ax + phi * (fit[i, 1] - ax)
        g[i, 1] = ay + phi * (fit[i, 2] - ay)
        trust[i] = phi
        kappa[i] = 2.0 if on_edge[i] else 1.0 + phi


@numba.njit(cache=True)
def add_dissipation(h, fit, ell, trust, limited, alpha, H):
    """H[i] += φ_i α (h_i − c_i)/ℓ_i where none of the corrections at i was limited."""
    for i in range(H.shape[0]):
        if limited[i] == 0.0 and trust[i] > 0.0:
            H[i] += trust[i] * alpha * (h[i] - fit[i, 0]) / ell[i]


class VertexFits:
    """The fits of every local vertex of a `fem.table.scheme.TableScheme` (module doc): set up once from
    the whole mesh's connectivity; `__call__` evaluates them from the scheme's h (one scatter on several
    ranks)."""

    def __init__(self, surface):
        from petsc4py import PETSc

        from fem.core import compat

        self.surface = s = surface
        comm = s.comm
        V = s.Vh
        nlocal = len(s.h.x.array)
        l2g = compat.local_to_global(V, nlocal)
        owned = s.nh
        cells_local = np.asarray(compat.cell_dofs(V, s.ncells), dtype=np.int64)
        if comm.size == 1:
            X_all, cells_all, local_ids = s.X, cells_local, np.arange(nlocal)
        else:                                  # the whole mesh in global vertex numbers, on every rank
            gids = comm.allgather(l2g[:owned])
            coords = comm.allgather(s.X[:owned])
            nglobal = sum(len(a) for a in gids)
            X_all = np.zeros((nglobal, 2))
            for a, xy in zip(gids, coords):
                X_all[a] = xy
            cells_all = np.concatenate(comm.allgather(l2g[cells_local]))
            local_ids = l2g
        nv = len(X_all)
        rings = two_rings(cells_all, nv)
        edge_all = boundary_vertices(cells_all, nv)
        self.on_edge = np.ascontiguousarray(edge_all[local_ids])
        ptr, idx, C, ell = fit_stencils(X_all, rings, np.asarray(local_ids, dtype=np.int64))
        if comm.size == 1:
            self._scatter = None
            self.idx = idx
        else:                                  # fetch exactly the values the stencils read
            needed, self.idx = np.unique(idx, return_inverse=True)
            self._needed = PETSc.Vec().createSeq(len(needed), comm=PETSc.COMM_SELF)
            source = compat.petsc_vector(s.h)
            index = PETSc.IS().createGeneral(needed.astype(PETSc.IntType), comm=PETSc.COMM_SELF)
            self._scatter = PETSc.Scatter().create(source, index, self._needed, None)
        self.ptr, self.C, self.ell = ptr, np.ascontiguousarray(C), ell
        self.idx = np.ascontiguousarray(self.idx, dtype=np.int64)
        self.fit = np.zeros((nlocal, 3))
        self.g = np.zeros((nlocal, 2))
        self.trust = np.zeros(nlocal)
        self.kappa = np.ones(nlocal)
        self.alpha = DISSIPATION

    def __call__(self) -> np.ndarray:
        """(local vertices, 3): the fit's c, ∂x h, ∂y h at every local vertex of the scheme's h."""
        from petsc4py import PETSc

        from fem.core import compat

        if self._scatter is None:
            values = self.surface.h.x.array
        else:
            self._scatter.scatter(compat.petsc_vector(self.surface.h), self._needed,
                                  addv=PETSc.InsertMode.INSERT_VALUES, mode=PETSc.ScatterMode.FORWARD)
            values = self._needed.getArray(readonly=True)
        apply_fits(values, self.ptr, self.idx, self.C, self.fit)
        return self.fit

    def gradients(self, area_g: np.ndarray, node_of_vertex: np.ndarray, floor: float) -> np.ndarray:
        """The gradient the descent reads at every local vertex (`blend_gradients`); self.trust ← φ."""
        blend_gradients(self.surface.h.x.array, self.fit, self.ell, area_g, node_of_vertex, self.on_edge, floor,
                        AGREEMENT_TOLERANCE, RESIDUAL_TOLERANCE, self.g, self.trust, self.kappa)
        return self.g


def mesh_hamiltonian(X: np.ndarray, cells: np.ndarray, floor: float):
    """Ĥ of the fitted Hamiltonian on one rank's whole mesh (vertex coordinates X, triangles `cells`):
    a function (h, out) → out ← Ĥ at every vertex, by the kernels the runs use (for tests and studies
    of the heap's scheme alone)."""
    from fem.table.vertex_kernels import corner_geometry, vertex_gradient_sums, vertex_sums

    nv = len(X)
    ptr, idx, C, ell = fit_stencils(X, two_rings(cells, nv), np.arange(nv))
    on_edge = boundary_vertices(cells, nv)
    inv_len, inv_orient = corner_geometry(X, cells)
    P = X[cells]
    area = 0.5 * np.abs((P[:, 1, 0] - P[:, 0, 0]) * (P[:, 2, 1] - P[:, 0, 1])
                        - (P[:, 2, 0] - P[:, 0, 0]) * (P[:, 1, 1] - P[:, 0, 1]))
    weight = np.zeros(nv)
    vertex_sums(cells, area, weight)
    fit, g_area, g, limited, trust = np.zeros((nv, 3)), np.zeros((nv, 2)), np.zeros((nv, 2)), np.zeros(nv), np.zeros(nv)
    kappa = np.ones(nv)
    node = np.arange(nv)

    def hamiltonian(h, out):
        vertex_gradient_sums(X, cells, cells, area, h, g_area)
        g_area[:] /= weight[:, None]
        apply_fits(h, ptr, idx, C, fit)
        blend_gradients(h, fit, ell, g_area, node, on_edge, floor, AGREEMENT_TOLERANCE, RESIDUAL_TOLERANCE, g, trust, kappa)
        fitted_descent(X, cells, h, g, kappa, inv_len, inv_orient, out, limited)
        add_dissipation(h, fit, ell, trust, limited, DISSIPATION, out)
    return hamiltonian
