r"""The heap on a table: h(x, y, t) and R(x, y, t) on unstructured triangles.

The model (small slopes, fem.model for Q, v and E; θ_n the neutral slope, f a source)::

    ∂h/∂t = −E(R) (|∇h| − θ_n)
    ∂R/∂t + ∇·(Q(R) s) = E(R) (|∇h| − θ_n) + f,        s = −∇h / |∇h|

With h = θ_n x + h̃ on an interval, rising in +x, this is the open cell of the paper.

The static heap: a monotone Hamiltonian on the vertices
--------------------------------------------------------
The h equation is Hamilton–Jacobi, H(p) = E(|p| − θ_n), convex in p.  For a frozen E
its viscosity solution is the Hopf–Lax formula h(x, t + τ) = min_{|y−x| ≤ Eτ} h(y, t) + Eθ_nτ:
an erosion by a disc.  Ridges (concave kinks) are where characteristics meet, so they stay
sharp and in place; valleys open into flats.  A plain Galerkin |∇h| keeps valleys as kinks
and is not convergent there.

h is continuous P1 (its vertex values), and |∇h| at vertex i is the steepest descent of the
P1 interpolant over the triangles around i,

    Ĥ_i = max(0, max_{T ∋ i} max_{d ∈ sector_T(i), |d| = 1} (−∇h_T · d)),

(the inner maximum is |∇h_T| when −∇h_T points into T's sector at i, else the larger of
the two edge slopes (h_i − h_j)/|x_i − x_j|).  This is the Hopf–Lax formula on the 1-ring: it
is consistent (the sectors of an interior vertex cover every direction), and monotone, since
Ĥ_i rises with h_i and falls with every neighbour (Barth–Sethian / Abgrall's class), so with
explicit Euler steps of E Δt ≤ the smallest altitude it converges to the viscosity solution
(Barles–Souganidis).  At a wall the sectors cover only the table: grains cannot descend
through a wall.  Open-edge vertices keep h = 0.

That Hamiltonian is first order, and on a curved heap its error is a bias: downhill of a vertex
of a cone, the plane through three of its points is steeper than the cone (Ĥ − θ ≈ θΔ/(10 r)),
and the exchange divides that by η.  The default (`scheme.hamiltonian = "corrected"`) applies
the same sector formula to curvature-corrected neighbour values h_j − ½ d·D²h·d (d = x_j − x_i),
which makes it exact for quadratic heaps (second order; tests/test_hamilton_jacobi.py measures
1.8 on a cone against 0.97).  ½ d·D²h·d is the minmod of three estimates from the vertex-averaged
gradients g: ½ d·(g_j − g_i), h_j − h_i − g_i·d and g_j·d − (h_j − h_i).  They agree on a smooth
heap; across a kink (a ridge, a valley, a front) one of them is 0 or of the other sign, the
correction drops and the scheme is the monotone one there, so ridges stay exact and valleys open.
The corrected scheme is not monotone where it corrects; it is stepped under the same bound.
`scheme.hamiltonian = "fitted"` (fem.table.fitted) replaces the vertex-averaged gradients by cubic
least-squares fits where they can be trusted: its error has no mesh symmetry, so the cone shows no spokes.

The rolling layer: upwind DG-P0 assembled from UFL
---------------------------------------------------
R is piecewise constant and s is the regularised direction of the P1 heap,
s = −∇h / (|∇h|² + ε²)^{1/2} with ε = 10⁻³ θ_n (|s| differs from 1 by less than 5·10⁻⁵ wherever
|∇h| > θ_n/10).  The facet flux is upwind with a direction that jumps across the facet:
each side sends out what its own direction carries out,

    F = Q(R⁺) max(s⁺·n⁺, 0) + Q(R⁻) min(s⁻·n⁺, 0),

so nothing crosses a ridge (both sides flow away from it) and a valley collects from both
sides.  F rises with R⁺ and falls with R⁻: with SSP Runge–Kutta under the CFL bound the
layer stays ≥ 0.  Open edges let Q(R) max(s·n, 0) out; walls let nothing through.  This is
fem.core.forms.dg_transport, the open cell's form with s = −e_x on the interval.  FFCx compiles it;
fem.table.compiled_stage calls its kernels from one numba loop (DOLFINx's assembler with
assembler="dolfinx", the reference).

The exchange and the balance
----------------------------
Vertex i erodes m_i E (Ĥ_i − θ_n) where Ĥ_i > θ_n and deposits m_i E (θ_n − Ĥ_i) where
Ĥ_i < θ_n (m_i = ∫φ_i, the lumped mass), with E = E(R̄_i), R̄_i the area-weighted mean layer of
the triangles at i.  The triangles at i pay for the deposition in proportion to |T| R_T: an
empty triangle gives nothing, so R stays ≥ 0.  The eroded grains go to the triangles at i in
proportion to |T| (saturated: erosion starts on R = 0) or to |T| R_T (interpolated, where E(0) = 0:
a triangle with R = 0 gets nothing but what rolls into it, so the dead zone R ≡ 0 is exact).  So

    d/dt [Σ_i m_i h_i + Σ_T |T| R_T] = −outflow + ∫f     (to round-off).

The saturated law holds for R ≫ ξ' only; at R = 0 it would deposit grains that are not there.
Its deposition is switched off linearly below one grain, E = v_uh min(1, R̄_i/d).  A triangle
then loses at most v_uh θ_n R_T/d per unit time (ξ' in place of d for the interpolated law),
and the step bound keeps R_T ≥ 0.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numba
import numpy as np
import ufl
from mpi4py import MPI

from fem.core import compat
from fem.core.errors import SceneError
from fem.table.options import check_scheme_options
from fem.table.vertex_kernels import (cell_layers, corner_geometry, minmod3, sector_descent,  # noqa: F401
                                      sector_descent_pre, vertex_gradient_sums, vertex_sums)
from fem.model import InterpolatedExchange, Model, SaturatedExchange, interpolated_rate
from fem.table.fitted import (AGREEMENT_TOLERANCE, RESIDUAL_TOLERANCE, add_dissipation, apply_fits,
                              blend_gradients, heap_cells_fitted)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TableModel:
    """A model of fem.model on a table: plus the neutral slope θ_n and the direction's ε/θ_n."""

    model: Model
    theta_n: float
    epsilon: float = 1e-3          # s = −∇h/(|∇h|² + (εθ_n)²)^{1/2}

    @property
    def deposit_scale(self) -> float:
        """The layer below which deposition is switched off linearly: d (saturated), ξ' (interpolated)."""
        ex = self.model.exchange
        if isinstance(ex, InterpolatedExchange):
            return ex.xi_prime
        return getattr(self.model.velocity, "d", 1.0)


@numba.njit(cache=True, inline="always")
def edge_correction(ga_x, ga_y, gb_x, gb_y, ux, uy, dh):
    """½ d·D²h·d along the edge d = u = x_b − x_a (dh = h_b − h_a), the minmod of three estimates from the
    gradients g_a, g_b at its ends that agree on a smooth heap (½ d·(g_b − g_a), dh − g_a·d and
    g_b·d − dh) and not across a kink."""
    gi = ga_x * ux + ga_y * uy
    gj = gb_x * ux + gb_y * uy
    return minmod3(0.5 * (gj - gi), dh - gi, gj - dh)


@numba.njit(cache=True, inline="always")
def curvature_correction(h, g, i, j, ux, uy):
    """`edge_correction` of the edge from vertex i to j (d = x_j − x_i) of the field h, gradients g."""
    return edge_correction(g[i, 0], g[i, 1], g[j, 0], g[j, 1], ux, uy, h[j] - h[i])


@numba.njit(cache=True)
def exchange_to_cells(cells, R, Rbar, erosion, deposition, uniform_erosion, out):
    """out[c] ← the exchange source of triangle c (per unit area) from the vertex rates.

    Vertex i erodes m_i·erosion[i] and deposits m_i·deposition[i] per unit time.  Deposition is
    taken from the triangles at i in proportion to |T| R_T, so an empty triangle gives nothing;
    erosion is given in proportion to |T| (saturated: it starts on R = 0) or to |T| R_T
    (interpolated: R ≡ 0 gets nothing, the dead zone).  Σ_T |T| out_T = Σ_i m_i (erosion_i − deposition_i).
    """
    for c in range(cells.shape[0]):
        r = max(R[c], 0.0)
        total = 0.0
        for k in range(3):
            i = cells[c, k]
            share = r / Rbar[i] if Rbar[i] > 0.0 else 0.0
            total += (erosion[i] if uniform_erosion else erosion[i] * share) - deposition[i] * share
        out[c] = total / 3.0


@numba.njit(cache=True)
def vertex_bounds(cells_h, cells_R, R, means, neg_lo, hi):
    """Kuzmin's vertex bounds of a DG-P1 layer: means[c] ← triangle means, hi[i] (and −neg_lo[i]) ←
    the largest (smallest) mean of the triangles at vertex i (both as maxima, for a max-reduction)."""
    neg_lo[:] = -np.inf
    hi[:] = -np.inf
    for c in range(cells_h.shape[0]):
        m = (R[cells_R[c, 0]] + R[cells_R[c, 1]] + R[cells_R[c, 2]]) / 3.0
        means[c] = m
        for k in range(3):
            i = cells_h[c, k]
            neg_lo[i] = max(neg_lo[i], -m)
            hi[i] = max(hi[i], m)


@numba.njit(cache=True)
def limit_to_bounds(cells_h, cells_R, R, means, neg_lo, hi):
    """Kuzmin's vertex-based limiter of a DG-P1 layer, in place: each triangle's vertex values are
    pulled towards its mean until they lie within the means of the triangles at that vertex.  Means
    are kept (conservative), and a layer of non-negative means stays non-negative."""
    for c in range(cells_h.shape[0]):
        m = means[c]
        alpha = 1.0
        for k in range(3):
            i = cells_h[c, k]
            d = R[cells_R[c, k]] - m
            if d > 1e-300:
                alpha = min(alpha, (hi[i] - m) / d)
            elif d < -1e-300:
                alpha = min(alpha, (-neg_lo[i] - m) / d)
        if alpha < 1.0:
            for k in range(3):
                j = cells_R[c, k]
                R[j] = m + alpha * (R[j] - m)


_interpolated_rate = numba.njit(cache=True, inline="always")(interpolated_rate)


@numba.njit(cache=True)
def vertex_descent(X, cells, h, g, node_of_vertex, corrected, inv_len, inv_orient, H):
    """H[i] ← Ĥ_i, the 1-ring Hopf–Lax steepest descent of vertex i of the P1 field h as a maximum over its
    triangles (module doc), on curvature-corrected neighbour values h_j − ½ d·D²h·d if `corrected`.
    The correction of an edge is the same seen from either end (its three estimates change sign and
    order together), so each edge's is computed once per triangle.  g: the vertex-averaged gradients in
    the rows node_of_vertex[i]; inv_len, inv_orient: `corner_geometry`.  Each triangle's corners, values
    and edges are read once (e_k is the edge opposite corner k, from corner k + 1 to k + 2)."""
    H[:] = 0.0
    for c in range(cells.shape[0]):
        i0, i1, i2 = cells[c, 0], cells[c, 1], cells[c, 2]
        h0, h1, h2 = h[i0], h[i1], h[i2]
        e0x, e0y = X[i2, 0] - X[i1, 0], X[i2, 1] - X[i1, 1]
        e1x, e1y = X[i0, 0] - X[i2, 0], X[i0, 1] - X[i2, 1]
        e2x, e2y = X[i1, 0] - X[i0, 0], X[i1, 1] - X[i0, 1]
        c0 = c1 = c2 = 0.0
        if corrected:
            n0, n1, n2 = node_of_vertex[i0], node_of_vertex[i1], node_of_vertex[i2]
            g0x, g0y, g1x, g1y, g2x, g2y = g[n0, 0], g[n0, 1], g[n1, 0], g[n1, 1], g[n2, 0], g[n2, 1]
            c0 = edge_correction(g1x, g1y, g2x, g2y, e0x, e0y, h2 - h1)
            c1 = edge_correction(g2x, g2y, g0x, g0y, e1x, e1y, h0 - h2)
            c2 = edge_correction(g0x, g0y, g1x, g1y, e2x, e2y, h1 - h0)
        io, l0, l1, l2 = inv_orient[c], inv_len[c, 0], inv_len[c, 1], inv_len[c, 2]
        v0 = sector_descent_pre(e2x, e2y, -e1x, -e1y, h1 - h0 - c2, h2 - h0 - c1, l2, l1, io)
        v1 = sector_descent_pre(e0x, e0y, -e2x, -e2y, h2 - h1 - c0, h0 - h1 - c2, l0, l2, io)
        v2 = sector_descent_pre(e1x, e1y, -e0x, -e0y, h0 - h2 - c1, h1 - h2 - c0, l1, l0, io)
        H[i0] = max(H[i0], v0)
        H[i1] = max(H[i1], v1)
        H[i2] = max(H[i2], v2)


@numba.njit(cache=True)
def heap_cells(X, cells, h, g, node_of_vertex, corrected, areas, cells_R, R, H, layer, means, inv_len, inv_orient):
    """The triangles' pass of the heap: H ← `vertex_descent`, and `cell_layers`."""
    cell_layers(cells, areas, cells_R, R, layer, means)
    vertex_descent(X, cells, h, g, node_of_vertex, corrected, inv_len, inv_orient, H)


@numba.njit(cache=True)
def heap_vertices_and_cells(H, layer, weight, fixed, theta_n, saturated, v_uh, xi_prime, d_deposit, cells, means,
                            uniform_erosion, ero, dep, dh, exch):
    """The vertex rates, E (Ĥ − θ_n)± with E from the mean layer R̄_i = layer/weight (in place; 0 on open
    edges; saturated: E = v_uh for erosion and v_uh min(1, R̄/d) for deposition), dh[:len(dh)] ← dep − ero,
    and the triangles' exchange sources (`exchange_to_cells`)."""
    inv_d = 1.0 / d_deposit
    for i in range(H.shape[0]):
        mean = layer[i] / weight[i] if weight[i] > 0 else layer[i]
        layer[i] = mean
        if saturated:
            e_ero, e_dep = v_uh, v_uh * min(1.0, mean * inv_d)
        else:
            e_ero = e_dep = _interpolated_rate(v_uh, xi_prime, mean)
        excess = H[i] - theta_n
        ero[i] = e_ero * excess if excess > 0.0 else 0.0
        dep[i] = -e_dep * excess if excess < 0.0 else 0.0
        if fixed[i]:
            ero[i] = dep[i] = 0.0
        if i < dh.shape[0]:
            dh[i] = dep[i] - ero[i]
    exchange_to_cells(cells, means, layer, ero, dep, uniform_erosion, exch)


@numba.njit(cache=True)
def heap_stage(X, cells, cells_g, h, g, weight_g, node_of_vertex, corrected, continuous, areas, cells_R, R, H,
               layer, means, weight, fixed, theta_n, saturated, v_uh, xi_prime, d_deposit, uniform_erosion, ero, dep,
               dh, exch, inv_len, inv_orient):
    """The whole heap part of a stage on one rank, in one call: the vertex gradients (if the direction or
    the Hamiltonian needs them), `heap_cells`, `heap_vertices_and_cells`."""
    if continuous or corrected:
        _vertex_gradients(X, cells, cells_g, areas, h, g, weight_g)
    heap_cells(X, cells, h, g, node_of_vertex, corrected, areas, cells_R, R, H, layer, means, inv_len, inv_orient)
    heap_vertices_and_cells(H, layer, weight, fixed, theta_n, saturated, v_uh, xi_prime, d_deposit, cells, means,
                            uniform_erosion, ero, dep, dh, exch)


@numba.njit(cache=True)
def fitted_heap_stage(X, cells, cells_g, h, g, weight_g, node_of_vertex, areas, cells_R, R, H, layer, means, weight,
                      fixed, theta_n, saturated, v_uh, xi_prime, d_deposit, uniform_erosion, ero, dep, dh, exch,
                      inv_len, inv_orient, ptr, idx, C, fit, ell, on_edge, fg, trust, kappa, limited, alpha):
    """`heap_stage` with the fitted Hamiltonian (fem.table.fitted) on one rank, in one call: the
    area-averaged vertex gradients, the fits and their blend, the descent, the dissipation, then
    `heap_vertices_and_cells`."""
    _vertex_gradients(X, cells, cells_g, areas, h, g, weight_g)
    apply_fits(h, ptr, idx, C, fit)
    blend_gradients(h, fit, ell, g, node_of_vertex, on_edge, theta_n, AGREEMENT_TOLERANCE, RESIDUAL_TOLERANCE, fg,
                    trust, kappa)
    heap_cells_fitted(X, cells, h, fg, kappa, areas, cells_R, R, H, layer, means, inv_len, inv_orient, limited)
    add_dissipation(h, fit, ell, trust, limited, alpha, H)
    heap_vertices_and_cells(H, layer, weight, fixed, theta_n, saturated, v_uh, xi_prime, d_deposit, cells, means,
                            uniform_erosion, ero, dep, dh, exch)


@numba.njit(cache=True, inline="always")
def _vertex_gradients(X, cells, cells_g, areas, h, g, weight_g):
    """g ← the area-weighted mean of the P1 gradients at each vertex (one rank)."""
    vertex_gradient_sums(X, cells, cells_g, areas, h, g)
    for r in range(g.shape[0]):
        if weight_g[r, 0] > 0:
            inv = 1.0 / weight_g[r, 0]
            g[r, 0] *= inv
            g[r, 1] *= inv


@dataclass(frozen=True)
class Sides:
    """The named sides of a table: facet tag → (name, open?)."""

    names: dict
    open: dict

    @property
    def open_tags(self) -> list[int]:
        return [t for t, o in self.open.items() if o]


class TableScheme:
    """The discretisation of one table: spaces, the compiled forms and the compiled kernels.

    State: h at the P1 vertices, R on the triangles (DG-P0, or DG-P1 with the vertex-based
    limiter).  `rates` fills dh/dt and dR/dt of the owned entries.

    On several ranks each rank loops over its own triangles.  A vertex on a partition edge gets its
    steepest descent as the maximum, and its area sums as the sum, over every rank's triangles
    (a reverse scatter), then its ghosts the result (a forward scatter).  The maximum is exact; the
    sums and DOLFINx's facet assembly add in another order, so two ranks agree with one to round-off.
    """

    def __init__(self, mesh, facet_tags, sides: Sides, smodel: TableModel, source=None, degree: int = 0,
                 direction: str = "vertex", hamiltonian: str = "corrected", assembler: str = "fused",
                 layer: str = "dg"):
        check_scheme_options(degree, direction, hamiltonian, assembler, layer)
        self.layer = layer
        self.corrected = hamiltonian == "corrected"
        self.fitted = hamiltonian == "fitted"                  # fem.table.fitted
        self.mesh, self.facet_tags, self.sides, self.smodel = mesh, facet_tags, sides, smodel
        self.comm = mesh.comm
        self.degree = degree
        m = smodel.model
        self.Vh = compat.space_on(mesh, "CG", 1)
        self.VR = compat.space_on(mesh, "DG", degree)
        self.V0 = compat.space_on(mesh, "DG", 0)
        self.h = compat.function(self.Vh, "h")
        self.continuous_direction = direction == "vertex"
        self.R = compat.function(self.VR, "R")
        self.exch = compat.function(self.V0, "exchange")       # the R source of the exchange (P0)
        self.f = compat.function(self.V0, "source")
        # the vertices' coordinates as the mesher gave them (owned, then ghost vertices; not
        # tabulate_dof_coordinates, whose round-off depends on each cell's vertex order)
        self.X = np.zeros((len(self.h.x.array), 2))
        self.X[compat.cell_dofs(self.Vh)] = compat.cell_vertex_coordinates(mesh)
        ncells = compat.owned_cells(mesh)
        self.ncells = ncells
        self.cells_h = np.ascontiguousarray(compat.cell_dofs(self.Vh, ncells), dtype=np.int64)
        self.cells_R = np.ascontiguousarray(compat.cell_dofs(self.VR, ncells), dtype=np.int64)
        self.cells_0 = np.ascontiguousarray(compat.cell_dofs(self.V0, ncells)[:, 0], dtype=np.int64)
        self.nh = compat.owned_size(self.Vh)                    # owned vertices (all, on one rank)
        self.nR = self.cells_R.size                             # the owned triangles' R dofs
        self.R_points = self.VR.tabulate_dof_coordinates()[:, :2]
        # open-edge vertices hold h = 0
        import dolfinx.fem as dfem
        open_facets = np.concatenate([facet_tags.find(t) for t in sides.open_tags]) if sides.open_tags \
            else np.zeros(0, np.int32)
        mesh.topology.create_connectivity(1, 2)
        self.fixed = np.asarray(dfem.locate_dofs_topological(self.Vh, 1, open_facets.astype(np.int32)),
                                dtype=np.int64)
        # the vertices without exchange: the open edges (h = 0), and the drained set as it grows (`freeze`)
        self._fixed_mask = np.zeros(len(self.h.x.array), dtype=np.bool_)
        self._fixed_mask[self.fixed] = True
        w = ufl.TestFunction(self.Vh)
        self.lumped = compat.assemble_vector_array(compat.compile_form(w * ufl.dx))[: self.nh].copy()
        w0 = ufl.TestFunction(self.V0)
        areas = compat.assemble_vector_array(compat.compile_form(w0 * ufl.dx))[:ncells].copy()
        self.areas_0 = areas                                  # by P0 dof
        self.areas_cell = np.ascontiguousarray(areas[self.cells_0])
        # vertex work fields (their ghosted vectors do the reductions over the ranks)
        self._Hf = compat.function(self.Vh, "steepest_descent")
        self._meanf = compat.function(self.Vh, "mean_layer")
        self._weight = self._vertex_weight(self.cells_h)
        self._Rcell = np.zeros(ncells)
        self._exch_cell = np.zeros(ncells)
        nv = len(self.h.x.array)
        self._ero, self._dep = np.zeros(nv), np.zeros(nv)
        self._no_rate = np.zeros(1)
        self._no_g, self._no_node = np.zeros((1, 2)), np.zeros(1, np.int64)
        self._inv_len, self._inv_orient = corner_geometry(self.X, self.cells_h)
        if degree == 1:
            self._lo = compat.function(self.Vh, "minus_lower_bound")
            self._hi = compat.function(self.Vh, "upper_bound")
        if self.continuous_direction or self.corrected or self.fitted:
            self.Vg = compat.space_on(mesh, "CG", 1, shape=(2,))
            self.grad_h = compat.function(self.Vg, "grad_h")
            self.cells_g = np.ascontiguousarray(compat.cell_dofs(self.Vg, ncells), dtype=np.int64)
            # Σ|T| at each vector node: the scalar weights moved to the vector numbering
            node = np.zeros(len(self.grad_h.x.array) // 2, dtype=np.int64)
            node[compat.cell_dofs(self.Vg)] = compat.cell_dofs(self.Vh)
            self._weight_g = self._weight[node][:, None]
            self._node_of_vertex = np.empty_like(node)          # vertex i's row in grad_h
            self._node_of_vertex[node] = np.arange(len(node))
        if self.fitted:
            from fem.table.fitted import VertexFits
            self.fits = VertexFits(self)
            self._limitedf = compat.function(self.Vh, "limited_correction")
        self.rhs_R = None
        self._forms(ufl.TestFunction(self.VR))
        self.source = source
        # step bounds: altitudes (the h scheme) and area/perimeter (the transport; a third for DG-P1)
        xc = self.X[self.cells_h]
        e = [np.linalg.norm(xc[:, (k + 1) % 3] - xc[:, (k + 2) % 3], axis=1) for k in range(3)]
        area_c = self.areas_cell
        self.altitudes = 2 * area_c / np.maximum(np.maximum(e[0], e[1]), e[2])   # each owned triangle's smallest
        aop = np.min(area_c / (e[0] + e[1] + e[2]), initial=np.inf)
        self.min_altitude = self.comm.allreduce(float(np.min(self.altitudes, initial=np.inf)), op=MPI.MIN)
        self.area_over_perimeter = self.comm.allreduce(float(aop), op=MPI.MIN)
        self.d_deposit = smodel.deposit_scale
        self._positive = float(m.exchange_rate(0.0)) == 0.0
        self._uniform_erosion = not self._positive             # saturated: erosion starts on R = 0
        self.fused = self.fv = None
        if layer == "fv":                                       # the finite volume (fem.table.finite_volume)
            from fem.table.finite_volume import FiniteVolumeLayer
            self.fv = FiniteVolumeLayer(self)
            self._fv_source = np.zeros(ncells)
            if assembler == "dolfinx":
                self._fv_reference_forms()
        elif assembler == "fused":                              # the R form's kernels in one numba loop
            from fem.table.compiled_stage import FusedTransport
            self.fused = FusedTransport(self)

    def _vertex_weight(self, cells) -> np.ndarray:
        """Σ |T| over the triangles at each local vertex, over every rank."""
        wf = compat.function(self.Vh, "vertex_area")
        vertex_sums(cells, self.areas_cell, wf.x.array)
        compat.ghost_reduce(wf, "add")
        return wf.x.array.copy()

    def cell_means(self, R: np.ndarray) -> np.ndarray:
        """The mean layer of every owned triangle (local cell order)."""
        return R[self.cells_R].mean(axis=1)

    def limit(self, R: np.ndarray) -> None:
        """The vertex-based limiter, in place, on the owned triangles of R (DG-P1; nothing for DG-P0).
        R holds the owned dofs; on several ranks the ghost triangles are filled first."""
        if self.degree != 1:
            return
        Rf = self.R.x.array
        Rf[: self.nR] = R[: self.nR]
        compat.scatter_forward(self.R)
        lo, hi = self._lo.x.array, self._hi.x.array
        vertex_bounds(self.cells_h, self.cells_R, Rf, self._Rcell, lo, hi)
        compat.ghost_reduce(self._lo, "max")
        compat.ghost_reduce(self._hi, "max")
        limit_to_bounds(self.cells_h, self.cells_R, R, self._Rcell, lo, hi)

    # -- forms ----------------------------------------------------------------------------
    def direction(self):
        eps = self.smodel.epsilon * self.smodel.theta_n
        g = self.grad_h if self.continuous_direction else ufl.grad(self.h)
        return -g / ufl.sqrt(ufl.dot(g, g) + eps * eps)

    def _forms(self, wR):
        from fem.core.forms import dg_transport

        m = self.smodel.model
        R, n = self.R, ufl.FacetNormal(self.mesh)
        positive = float(m.exchange_rate(0.0)) == 0.0
        # where the exchange vanishes with R, the flux is taken at R⁺ = max(R, 0) everywhere (volume,
        # facets, open edges), so that a round-off undershoot carries no negative mass anywhere
        Q = (lambda r: m.flux(ufl.max_value(r, 0.0))) if positive else m.flux
        s = self.direction()
        self.slope_expr = ufl.sqrt(ufl.dot(ufl.grad(self.h), ufl.grad(self.h)))
        self.flux_expr = Q(R) * s
        self._Q = Q
        if self.layer == "fv":                  # the forms are the reference path's (`_fv_reference_forms`)
            return
        ds = compat.ds_measure(self.mesh, self.facet_tags)
        transport = dg_transport(R, wR, Q, s, n, [ds(t) for t in self.sides.open_tags])
        self.rhs_R_form = -transport + (self.exch + self.f) * wR * ufl.dx
        native = compat.NATIVE_JIT_FLAGS
        self.rhs_R = compat.compile_form(self.rhs_R_form, flags=native)
        # the outflow of each side: the transport's own boundary term summed over the test functions
        # (Σ w = 1 on a triangle), at that term's quadrature, so that the mass balance is exact (the
        # functional Q(R) max(s·n, 0) ds alone gets a lower estimated degree: 2·10⁻⁸ on DG-P1)
        self.outflow_forms = {t: compat.compile_form(Q(R) * ufl.max_value(ufl.dot(s, n), 0.0) * wR * ds(t),
                                                     flags=native)
                              for t in self.sides.open_tags}

    def _fv_reference_forms(self) -> None:
        """The finite volume's UFL definition (fem.table.finite_volume.layer_form) on the reconstruction
        R_rec (DG-P1), with the one-point rule on the facets: DOLFINx assembles it (the reference path)."""
        from fem.table.finite_volume import layer_form

        self.V1 = compat.space_on(self.mesh, "DG", 1)
        self.R_rec = compat.function(self.V1, "R_reconstructed")
        self._rec_dofs = compat.cell_dofs(self.V1, self.ncells)
        n, s, Q = ufl.FacetNormal(self.mesh), self.direction(), self._Q
        one_point = {"quadrature_degree": 1}
        dS = ufl.Measure("dS", domain=self.mesh, metadata=one_point)
        ds = ufl.Measure("ds", domain=self.mesh, subdomain_data=self.facet_tags, metadata=one_point)
        dx = ufl.Measure("dx", domain=self.mesh)
        opens = [ds(t) for t in self.sides.open_tags]
        self.rhs_R_form = layer_form(self.R_rec, ufl.TestFunction(self.V0), Q, s, n, opens, self.exch, self.f, dx, dS)
        self.rhs_R = compat.compile_form(self.rhs_R_form)
        self.outflow_forms = {t: compat.compile_form(Q(self.R_rec) * ufl.max_value(ufl.dot(s, n), 0.0) * ds(t))
                              for t in self.sides.open_tags}

    def freeze(self, vertices: np.ndarray) -> None:
        """No exchange at these vertices from now on (flags of the local vertices, ghosts included): the
        heap under a drained layer does not change (fem.table.drained)."""
        self._fixed_mask |= vertices

    # -- the right-hand side ----------------------------------------------------------------
    def load(self, h: np.ndarray, R: np.ndarray) -> None:
        """h and R (owned entries) into their Functions, ghosts updated, R limited (DG-P1)."""
        self.h.x.array[: self.nh] = h[: self.nh]
        compat.scatter_forward(self.h)
        Rf = self.R.x.array
        Rf[: self.nR] = R[: self.nR]
        if self.degree == 1:
            self.limit(Rf)
        compat.scatter_forward(self.R)

    def exchange(self, dh: np.ndarray) -> None:
        """dh ← dh/dt at the owned vertices (0 on open edges); self.exch ← the R source on the triangles;
        the vertex gradients (grad_h) too where the direction or the Hamiltonian reads them.  One compiled
        call on one rank (`heap_stage`); on several, its passes with the reductions between them."""
        m, theta_n = self.smodel.model, self.smodel.theta_n
        ex = m.exchange
        saturated = isinstance(ex, SaturatedExchange)
        xi_prime = 0.0 if saturated else ex.xi_prime
        if self.fitted:
            self._fitted_exchange(dh, theta_n, saturated, ex.v_uh, xi_prime)
            self.exch.x.array[self.cells_0] = self._exch_cell
            return
        h, R = self.h.x.array, self.R.x.array
        H, layer = self._Hf.x.array, self._meanf.x.array
        needs_g = self.continuous_direction or self.corrected
        g = self.grad_h.x.array.reshape(-1, 2) if needs_g else self._no_g
        weight_g = self._weight_g if needs_g else self._no_g
        node = self._node_of_vertex if needs_g else self._no_node
        cells_g = self.cells_g if needs_g else self.cells_h
        if self.comm.size == 1:
            heap_stage(self.X, self.cells_h, cells_g, h, g, weight_g, node, self.corrected, self.continuous_direction,
                       self.areas_cell, self.cells_R, R, H, layer, self._Rcell, self._weight, self._fixed_mask,
                       theta_n, saturated, ex.v_uh, xi_prime, self.d_deposit, self._uniform_erosion, self._ero,
                       self._dep, dh[: self.nh], self._exch_cell, self._inv_len, self._inv_orient)
        else:
            if needs_g:
                self.update_direction()
            heap_cells(self.X, self.cells_h, h, g, node, self.corrected, self.areas_cell, self.cells_R, R, H, layer,
                       self._Rcell, self._inv_len, self._inv_orient)
            compat.ghost_reduce(self._Hf, "max")
            compat.ghost_reduce(self._meanf, "add")
            heap_vertices_and_cells(H, layer, self._weight, self._fixed_mask, theta_n, saturated, ex.v_uh, xi_prime,
                                    self.d_deposit, self.cells_h, self._Rcell, self._uniform_erosion, self._ero,
                                    self._dep, dh[: self.nh], self._exch_cell)
        self.exch.x.array[self.cells_0] = self._exch_cell

    def _fitted_exchange(self, dh, theta_n, saturated, v_uh, xi_prime) -> None:
        """`exchange` with the fitted Hamiltonian (fem.table.fitted): the area-averaged gradients (the
        direction, and the descent on the table's edge), the fits, the descent and its reductions, the
        dissipation, then the vertex rates and the triangles' sources as in the default."""
        fits = self.fits
        if self.comm.size == 1:
            fitted_heap_stage(self.X, self.cells_h, self.cells_g, self.h.x.array, self.grad_h.x.array.reshape(-1, 2),
                              self._weight_g, self._node_of_vertex, self.areas_cell, self.cells_R, self.R.x.array,
                              self._Hf.x.array, self._meanf.x.array, self._Rcell, self._weight, self._fixed_mask,
                              theta_n, saturated, v_uh, xi_prime, self.d_deposit, self._uniform_erosion, self._ero,
                              self._dep, dh[: self.nh], self._exch_cell, self._inv_len, self._inv_orient, fits.ptr,
                              fits.idx, fits.C, fits.fit, fits.ell, fits.on_edge, fits.g, fits.trust, fits.kappa,
                              self._limitedf.x.array, fits.alpha)
            return
        self.update_direction()
        fit = fits()
        g = fits.gradients(self.grad_h.x.array.reshape(-1, 2), self._node_of_vertex, theta_n)
        H, layer, limited = self._Hf.x.array, self._meanf.x.array, self._limitedf.x.array
        heap_cells_fitted(self.X, self.cells_h, self.h.x.array, g, fits.kappa, self.areas_cell, self.cells_R, self.R.x.array,
                          H, layer, self._Rcell, self._inv_len, self._inv_orient, limited)
        compat.ghost_reduce(self._Hf, "max")
        compat.ghost_reduce(self._limitedf, "max")
        compat.ghost_reduce(self._meanf, "add")
        add_dissipation(self.h.x.array, fit, fits.ell, fits.trust, limited, fits.alpha, H)
        heap_vertices_and_cells(H, layer, self._weight, self._fixed_mask, theta_n, saturated, v_uh, xi_prime,
                                self.d_deposit, self.cells_h, self._Rcell, self._uniform_erosion, self._ero,
                                self._dep, dh[: self.nh], self._exch_cell)

    def update_direction(self) -> None:
        """grad_h ← the area-weighted mean of the P1 gradients at each vertex (the vertex direction)."""
        g = self.grad_h.x.array.reshape(-1, 2)
        vertex_gradient_sums(self.X, self.cells_h, self.cells_g, self.areas_cell, self.h.x.array, g)
        compat.ghost_reduce(self.grad_h, "add")
        np.divide(g, self._weight_g, out=g, where=self._weight_g > 0)

    def rates(self, t: float, h: np.ndarray, R: np.ndarray, dh: np.ndarray, dR: np.ndarray,
              outflow: np.ndarray | None = None) -> None:
        """dh/dt and dR/dt of the state (h, R: owned entries); the outflow rate of each open side if
        asked (collective: every rank computes it, `outflow` may be empty)."""
        self.load(h, R)
        self.exchange(dh)
        if self.source is not None:
            self.f.x.array[self.cells_0] = self.source(t)
        if self.fv is not None:
            self._fv_rates(dR, outflow)
            return
        if self.fused is not None:
            local = self.fused(dR)
            if outflow is not None and self.sides.open_tags:
                total = np.empty(len(self.sides.open_tags))
                self.comm.Allreduce(local[: len(total)], total, op=MPI.SUM)
                outflow[:] = total[: len(outflow)]
            return
        b = compat.assemble_vector_array(self.rhs_R)[: self.nR]
        self.inverse_mass(b, dR)
        if outflow is not None:
            for k, t_ in enumerate(self.sides.open_tags):
                value = self.outflow_of(t_)
                if k < len(outflow):
                    outflow[k] = value

    def outflow_of(self, tag: int) -> float:
        """The outflow rate of open side `tag` on the DG layers (DOLFINx's assembly, over every rank)."""
        local = float(np.sum(compat.assemble_vector_array(self.outflow_forms[tag])[: self.nR]))
        return float(self.comm.allreduce(local, op=MPI.SUM))

    def _fv_rates(self, dR: np.ndarray, outflow) -> None:
        """The finite volume's dR/dt: compiled (fem.table.finite_volume), or DOLFINx's assembly of its form."""
        fv = self.fv
        if self.rhs_R is not None:                      # the reference path
            Rrec = self.R_rec.x.array
            Rrec[self._rec_dofs] = fv.reconstruction_values(self.R.x.array)
            compat.scatter_forward(self.R_rec)
            b = compat.assemble_vector_array(self.rhs_R)[: self.nR]
            self.inverse_mass(b, dR)
            local = np.array([compat.assemble_scalar(self.outflow_forms[t]) for t in self.sides.open_tags])
            if outflow is not None:
                outflow[:] = local[: len(outflow)]
            return
        src = self._fv_source
        np.add(self._exch_cell, self.f.x.array[self.cells_0], out=src)
        if self.continuous_direction:
            g_vertex, g_cell = self.grad_h.x.array.reshape(-1, 2), fv.grad
        else:
            from fem.table.finite_volume import cell_gradients
            g_vertex, g_cell = fv.grad, fv.cell_g
            cell_gradients(self.X, fv.cells_all, self.h.x.array, g_cell)
        local = fv(dR, g_vertex, g_cell, src)
        if outflow is not None and self.sides.open_tags:
            total = np.empty(len(self.sides.open_tags))
            self.comm.Allreduce(local[: len(total)], total, op=MPI.SUM)
            outflow[:] = total[: len(outflow)]

    def inverse_mass(self, b: np.ndarray, dR: np.ndarray) -> None:
        """dR ← M⁻¹ b on the owned triangles (DOLFINx's path; the fused stage applies it itself)."""
        if self.degree == 0:
            dR[self.cells_R[:, 0]] = b[self.cells_R[:, 0]] / self.areas_cell
        else:                                   # the P1 mass block |T|/12 (I + 11ᵀ), inverted
            bc = b[self.cells_R]
            dR[self.cells_R] = (12.0 * bc - 3.0 * bc.sum(axis=1, keepdims=True)) / self.areas_cell[:, None]

    def stable_dt(self, R: np.ndarray) -> float:
        """The forward-Euler bound of both monotone parts (transport, exchange, deposition; collective)."""
        return self.stable_dt_at(self.comm.allreduce(max(float(np.max(R, initial=0.0)), 0.0), op=MPI.MAX))

    def stable_dt_at(self, Rmax: float) -> float:
        """The forward-Euler bound when the largest R on the table is Rmax."""
        m = self.smodel.model
        v = float(m.speed(Rmax))
        E = m.exchange.max_rate()
        transport = 1.0 / (v / self.area_over_perimeter + E * self.smodel.theta_n / self.d_deposit)
        if self.degree == 1:
            transport /= 3.0
        static = self.min_altitude / E
        return min(transport, static)

    def fv_stable_dt(self) -> float:
        """The finite volume's forward-Euler bound after a rate evaluation: 1/max λ_T over the triangles
        (fem.table.finite_volume), and the heap's altitude bound (collective)."""
        top = self.comm.allreduce(float(self.fv.top_rate), op=MPI.MAX)
        static = self.min_altitude / self.smodel.model.exchange.max_rate()
        return min(1.0 / top if top > 0 else np.inf, static)

    # -- diagnostics -------------------------------------------------------------------------
    def mass(self, h: np.ndarray, R: np.ndarray) -> float:
        """Σ m_i h_i + Σ |T| R̄_T over every rank (h, R: owned entries)."""
        return self.comm.allreduce(float(self.lumped @ h[: self.nh] + self.areas_cell @ self.cell_means(R)))

    def total(self, per_cell: np.ndarray) -> float:
        """Σ |T| u_T of a field on the owned triangles, over every rank."""
        return self.comm.allreduce(float(self.areas_cell @ per_cell))

    def cell_fields(self) -> dict:
        """|∇h| and the flux vector Q(R)s on the triangles (P0, after `rates` or a state load)."""
        V = self.V0
        Vv = compat.space_on(self.mesh, "DG", 0, shape=(2,)) if not hasattr(self, "_Vv") else self._Vv
        self._Vv = Vv
        slope = compat.function(V, "slope")
        flux = compat.function(Vv, "flux")
        compat.interpolate_expression(slope, self.slope_expr)
        compat.interpolate_expression(flux, self.flux_expr)
        return {"slope": slope, "flux": flux}
