r"""The rolling layer as a cell-centred finite volume on the triangles: MUSCL with midpoint fluxes.

R is one mean per triangle (DG-P0 unknowns).  Each stage reconstructs a limited linear layer in every
triangle and sends Q(R) s through each facet at its midpoint:

1. **The gradient.**  ∇R_T minimises Σ_N (R̄_N − R̄_T − ∇R_T·(x_N − x_T))² over the face neighbours N
   (centroids x): exact for a linear layer, so the reconstruction is second order.  A triangle with
   fewer than two neighbours (a corner of the table) keeps ∇R_T = 0.
2. **The limiter** (Venkatakrishnan's, at the points where the layer is read): ∇R_T is scaled by
   φ = min(1, min_e φ_V(y_e)), y_e the ratio that would put R_T(m_e) = R̄_T + ∇R_T·(m_e − x_T) on the
   smallest or largest mean of T and its neighbours, at each of its three facet midpoints m_e (a
   wall's too: R̄_T is the mean of the three, which the step bound below needs), and
   φ_V(y) = (y² + 2y)/(y² + y + 2) ≤ y.  So every midpoint value stays within those means
   (non-negative means give non-negative midpoint values), and φ is smooth in the data, where
   Barth–Jespersen's min(1, y) switches: with it a steady heap chatters at 5e-5, with φ_V it settles
   to 1e-8 (tests/table/test_exact_cases.py, the well-balanced equilibria).
3. **The flux** through a facet along n (from "+" to "−"), upwind with a direction that may jump:

       F = Q(R⁺(m)) max(s⁺(m)·n, 0) + Q(R⁻(m)) min(s⁻(m)·n, 0),

   s = −g/(|g|² + ε²)^{1/2} at the midpoint, g the continuous P1 field of vertex-averaged gradients
   (direction "vertex", the mean of the facet's two vertex values) or each triangle's own gradient
   ("cell").  An open side lets Q(R(m)) max(s·n, 0) out; a wall nothing.

   dR̄_T/dt = −(1/|T|) Σ_e |e| F_e + (exchange + source)_T.

**The UFL form is the definition.**  With R_rec the reconstruction as a DG-P1 field, w a DG-P0 test
function and the one-point (midpoint) rule on the facets, `layer_form` is

    b(w) = −∫ F(R_rec) (w⁺ − w⁻) dS − Σ_open ∫ Q(R_rec) max(s·n, 0) w ds + ∫ (exchange + f) w dx

(the cell term −∫ Q s·∇w dx of the DG transport vanishes for P0); tests/table/test_finite_volume.py
checks that this module's compiled stage equals DOLFINx's assembly of it, divided by |T|, to 1e-12.

**The stable step of each triangle.**  A linear layer's mean is the mean of its three midpoint values,
so a forward-Euler step keeps R̄_T ≥ 0 if for every facet e of T

    Δt (3 |e| v(R_T(m_e)) (s·n_e)⁺ / |T| + E θ_n / d_dep) ≤ 1,

(the second term the deposition's loss, fem.table.scheme).  The stage computes the largest rate λ_T of
every triangle as it goes; the step is the smallest 1/λ_T, sharper than the global area/perimeter
bound at v(R_max): only the triangle's outflow facets and its own layer count.
"""
from __future__ import annotations

import numba
import numpy as np
import ufl

from fem import model as M
from fem.core import compat

_law_flux = numba.njit(cache=True, inline="always")(M.law_flux)
_law_speed = numba.njit(cache=True, inline="always")(M.law_speed)

WALL = -1          # nbr[c, k] of a wall facet; an open facet of side k is OPEN - k


def OPEN(side: int) -> int:
    return -2 - side


@numba.njit(cache=True, inline="always")
def _venkatakrishnan(room, change):
    """Venkatakrishnan's smooth limiter φ_V(y) = (y² + 2y)/(y² + y + 2) of y = room/change ≥ 0 (the room to
    the bound over the unlimited change): ≤ min(1, y) for y ≤ 2, so the bound holds, and smooth in y,
    where Barth–Jespersen's min(1, y) switches (a steady state then chatters at 1e-5).  φ_V ≥ 1 for
    y ≥ 2, where no limiting is needed; else one division: (r² + 2rc)/(r² + rc + 2c²)."""
    rc = room * change
    den = room * room + rc + 2.0 * change * change
    ratio = (room * room + 2.0 * rc) / (den if den > 0.0 else 1.0)   # computed always: selects, not branches
    limited = ratio if den > 0.0 else 0.0                               # (room, change both below 1e-154)
    return 1.0 if abs(room) >= 2.0 * abs(change) else limited


@numba.njit(cache=True)
def limited_gradients(R, rdof, xc, nbr, fmid, owned, grad):
    """grad[c] ← the limited least-squares gradient of the layer means in every owned triangle c
    (module doc, steps 1 and 2)."""
    for c in range(owned):
        rc = R[rdof[c]]
        a11 = a12 = a22 = b1 = b2 = 0.0
        lo = hi = rc
        count = 0
        for k in range(3):
            nb = nbr[c, k]
            if nb >= 0:
                dx, dy = xc[nb, 0] - xc[c, 0], xc[nb, 1] - xc[c, 1]
                dr = R[rdof[nb]] - rc
                a11 += dx * dx
                a12 += dx * dy
                a22 += dy * dy
                b1 += dx * dr
                b2 += dy * dr
                rn = R[rdof[nb]]
                lo = min(lo, rn)
                hi = max(hi, rn)
                count += 1
        det = a11 * a22 - a12 * a12
        gx = gy = 0.0
        if count >= 2 and det > 1e-12 * (a11 + a22) * (a11 + a22):
            inv = 1.0 / det
            gx = (a22 * b1 - a12 * b2) * inv
            gy = (a11 * b2 - a12 * b1) * inv
            phi = 1.0
            for k in range(3):               # every midpoint, the walls' too: R̄_T is their mean
                dv = gx * (fmid[c, k, 0] - xc[c, 0]) + gy * (fmid[c, k, 1] - xc[c, 1])
                phi = min(phi, _venkatakrishnan(hi - rc if dv > 0.0 else lo - rc, dv))     # 1 where dv = 0
            gx *= phi
            gy *= phi
        grad[c, 0] = gx
        grad[c, 1] = gy


@numba.njit(cache=True, inline="always")
def _direction(gx, gy, eps2):
    """s = −g/(|g|² + ε²)^{1/2}."""
    inv = 1.0 / np.sqrt(gx * gx + gy * gy + eps2)
    return -gx * inv, -gy * inv


@numba.njit(cache=True, inline="always")
def _midpoint_value(R, rdof, xc, grad, c, mx, my, positive):
    r = R[rdof[c]] + grad[c, 0] * (mx - xc[c, 0]) + grad[c, 1] * (my - xc[c, 1])
    return max(r, 0.0) if positive else r


@numba.njit(cache=True)
def layer_rates(R, rdof, xc, grad, vertex_g, cell_g, vertex_direction, eps2, positive, law, fcell, fvert, fnormal,
                flength, fmid, ecell, evert, enormal, elength, emid, eside, inv_area, owned, source, dR, outflow,
                rate, dep_rate):
    """dR[rdof[c]] ← the layer's rate of every owned triangle c (module doc, step 3), given the limited
    gradients of every local triangle; outflow[k] += the outflow of open side k through this rank's
    triangles; rate[c] ← the largest forward-Euler rate λ_T of the transport, plus `dep_rate`."""
    c_, d_, a_ = law[0], law[1], law[2]
    for c in range(owned):
        dR[rdof[c]] = source[c]
        rate[c] = 0.0
    for f in range(fcell.shape[0]):
        cp, cm = fcell[f, 0], fcell[f, 1]
        nx, ny = fnormal[f, 0], fnormal[f, 1]
        mx, my = fmid[f, 0], fmid[f, 1]
        if vertex_direction:
            i, j = fvert[f, 0], fvert[f, 1]
            sx, sy = _direction(0.5 * (vertex_g[i, 0] + vertex_g[j, 0]), 0.5 * (vertex_g[i, 1] + vertex_g[j, 1]), eps2)
            snp = snm = sx * nx + sy * ny
        else:
            sx, sy = _direction(cell_g[cp, 0], cell_g[cp, 1], eps2)
            snp = sx * nx + sy * ny
            sx, sy = _direction(cell_g[cm, 0], cell_g[cm, 1], eps2)
            snm = sx * nx + sy * ny
        rp = _midpoint_value(R, rdof, xc, grad, cp, mx, my, positive)
        rm = _midpoint_value(R, rdof, xc, grad, cm, mx, my, positive)
        out_p, in_m = max(snp, 0.0), min(snm, 0.0)
        F = (_law_flux(c_, d_, a_, rp) * out_p + _law_flux(c_, d_, a_, rm) * in_m) * flength[f]
        speed = _law_speed(c_, d_, a_, max(max(rp, rm), 0.0))     # either side's layer may cross
        if cp < owned:
            dR[rdof[cp]] -= F * inv_area[cp]
            rate[cp] = max(rate[cp], 3.0 * flength[f] * speed * out_p * inv_area[cp])
        if cm < owned:
            dR[rdof[cm]] += F * inv_area[cm]
            rate[cm] = max(rate[cm], -3.0 * flength[f] * speed * in_m * inv_area[cm])
    for e in range(ecell.shape[0]):
        c = ecell[e]
        nx, ny = enormal[e, 0], enormal[e, 1]
        if vertex_direction:
            i, j = evert[e, 0], evert[e, 1]
            sx, sy = _direction(0.5 * (vertex_g[i, 0] + vertex_g[j, 0]), 0.5 * (vertex_g[i, 1] + vertex_g[j, 1]), eps2)
        else:
            sx, sy = _direction(cell_g[c, 0], cell_g[c, 1], eps2)
        out = max(sx * nx + sy * ny, 0.0)
        r = _midpoint_value(R, rdof, xc, grad, c, emid[e, 0], emid[e, 1], positive)
        F = _law_flux(c_, d_, a_, r) * out * elength[e]
        dR[rdof[c]] -= F * inv_area[c]
        outflow[eside[e]] += F
        rate[c] = max(rate[c], 3.0 * elength[e] * _law_speed(c_, d_, a_, max(r, 0.0)) * out * inv_area[c])
    top = 0.0
    for c in range(owned):
        rate[c] += dep_rate
        top = max(top, rate[c])
    return top


@numba.njit(cache=True)
def cell_gradients(X, cells, h, grad):
    """grad[c] ← ∇h_T of the P1 heap h on every local triangle (the "cell" direction)."""
    for c in range(cells.shape[0]):
        a, b, e = cells[c, 0], cells[c, 1], cells[c, 2]
        x1, y1 = X[b, 0] - X[a, 0], X[b, 1] - X[a, 1]
        x2, y2 = X[e, 0] - X[a, 0], X[e, 1] - X[a, 1]
        det = x1 * y2 - x2 * y1
        d1, d2 = h[b] - h[a], h[e] - h[a]
        grad[c, 0] = (d1 * y2 - d2 * y1) / det
        grad[c, 1] = (x1 * d2 - x2 * d1) / det


def layer_form(R_rec, w, flux, s, n, open_measures, exchange, source, dx, dS):
    """The UFL definition of the finite-volume layer (module doc): the midpoint upwind transport of the
    reconstruction R_rec (DG-P1) tested with DG-P0 functions w, plus the exchange and the source.
    `dS` and `open_measures` carry the one-point rule."""
    from fem.core.forms import upwind_flux

    a = -upwind_flux(R_rec, flux, s, n) * (w("+") - w("-")) * dS
    for measure in open_measures:
        a = a - flux(R_rec) * ufl.max_value(ufl.dot(s, n), 0.0) * w * measure
    return a + (exchange + source) * w * dx


class FiniteVolumeLayer:
    """The layer's rate on the triangles of a `fem.table.scheme.TableScheme` (module doc): flat geometry
    built once, the limited gradients and the midpoint fluxes in compiled loops.

    On several ranks the owned triangles' gradients are sent to the ghosts (one forward scatter of a
    DG-P0 vector field) before the fluxes; the facets a rank shares with a ghost are computed on both
    sides, each rank keeping its own triangle's part."""

    def __init__(self, surface):
        self.surface = s = surface
        mesh = s.mesh
        owned = s.ncells
        self.owned = owned
        cells = np.ascontiguousarray(compat.cell_dofs(s.Vh), dtype=np.int64)      # every local triangle
        self.cells_all = cells
        self.rdof = np.ascontiguousarray(compat.cell_dofs(s.VR)[:, 0], dtype=np.int64)
        P = s.X[cells]                                                             # (cells, 3, 2)
        self.xc = np.ascontiguousarray(P.mean(axis=1))
        area = 0.5 * np.abs((P[:, 1, 0] - P[:, 0, 0]) * (P[:, 2, 1] - P[:, 0, 1])
                            - (P[:, 2, 0] - P[:, 0, 0]) * (P[:, 1, 1] - P[:, 0, 1]))
        self.inv_area = 1.0 / area
        c2f, f2c_off, f2c = compat.cell_facet_topology(mesh)
        count = np.diff(f2c_off)
        open_side = np.full(len(count), -1, np.int64)
        for k, t in enumerate(s.sides.open_tags):
            open_side[np.asarray(s.facet_tags.find(t), dtype=np.int64)] = k
        # per owned triangle and local facet k (opposite vertex k): neighbour, normal, length, midpoint
        ncl = len(cells)
        nbr = np.full((owned, 3), WALL, np.int64)
        fmid = np.zeros((owned, 3, 2))
        for k in range(3):
            a, b = P[:owned, (k + 1) % 3], P[:owned, (k + 2) % 3]
            fmid[:, k] = 0.5 * (a + b)
            facet = c2f[:owned, k]
            two = count[facet] == 2
            first, second = f2c[f2c_off[facet]], f2c[np.minimum(f2c_off[facet] + 1, len(f2c) - 1)]
            other = np.where(first == np.arange(owned), second, first)
            nbr[two, k] = other[two]
            opened = (~two) & (open_side[facet] >= 0)
            nbr[opened, k] = -2 - open_side[facet][opened]
        self.nbr, self.fmid = nbr, fmid
        # interior facets touching an owned triangle, each once: "+" the lower local cell index
        cs, ks = (a.astype(np.int64) for a in np.nonzero(nbr >= 0))
        ns = nbr[cs, ks]
        keep = (cs < ns) | (ns >= owned)
        cs, ks, ns = cs[keep], ks[keep], ns[keep]
        order = np.lexsort((ks, cs))
        cs, ks, ns = cs[order], ks[order], ns[order]
        self.fcell = np.ascontiguousarray(np.stack([cs, ns], axis=1))
        (self.fvert, self.fnormal, self.flength, self.fmid_f) = self._facet_geometry(s.X, cells, cs, ks)
        ecs, eks = np.nonzero(nbr <= -2)
        self.ecell = ecs.astype(np.int64)
        self.eside = (-2 - nbr[ecs, eks]).astype(np.int64)
        (self.evert, self.enormal, self.elength, self.emid) = self._facet_geometry(s.X, cells, self.ecell,
                                                                                  eks.astype(np.int64))
        if s.continuous_direction:          # the vertex gradients are read in grad_h's (vector) numbering
            self.fvert = np.ascontiguousarray(s._node_of_vertex[self.fvert])
            self.evert = np.ascontiguousarray(s._node_of_vertex[self.evert])
        self.grad = np.zeros((ncl, 2))
        self.cell_g = np.zeros((ncl, 2))
        self.rate = np.zeros(owned)
        self.source = np.zeros(owned)
        self.outflow = np.zeros(max(len(s.sides.open_tags), 1))
        m = s.smodel.model
        self.law = np.array([float(v) for v in m.velocity.speed_law()])
        self.positive = float(m.exchange_rate(0.0)) == 0.0
        self.eps2 = (s.smodel.epsilon * s.smodel.theta_n) ** 2
        self.dep_rate = m.exchange.max_rate() * s.smodel.theta_n / s.d_deposit
        self.top_rate = 0.0
        self._gradf = self._gdofs = None
        if mesh.comm.size > 1:
            self._gradf = compat.function(compat.space_on(mesh, "DG", 0, shape=(2,)), "layer_gradient")
            self._gdofs = np.ascontiguousarray(compat.cell_dofs(self._gradf.function_space)[:, 0], dtype=np.int64)
            if np.array_equal(self._gdofs, np.arange(ncl)) and self._gradf.x.array.size == 2 * ncl:
                # the cells are the dofs (DOLFINx numbers a DG-P0 space so): the gradients live in the
                # Function itself and its scatter fills the ghosts' rows in place, with no copy
                self.grad = self._gradf.x.array.reshape(-1, 2)
                self._gdofs = None

    @staticmethod
    def _facet_geometry(X, cells, cs, ks):
        """(vertices, unit normal out of cs, length, midpoint) of local facet ks of each triangle cs."""
        i, j, o = cells[cs, (ks + 1) % 3], cells[cs, (ks + 2) % 3], cells[cs, ks]
        t = X[j] - X[i]
        length = np.linalg.norm(t, axis=1)
        n = np.stack([t[:, 1], -t[:, 0]], axis=1) / np.maximum(length, 1e-300)[:, None]
        mid = 0.5 * (X[i] + X[j])
        flip = np.einsum("ij,ij->i", n, mid - X[o]) < 0
        n[flip] *= -1.0
        return (np.ascontiguousarray(np.stack([i, j], axis=1)), np.ascontiguousarray(n), np.ascontiguousarray(length),
                np.ascontiguousarray(mid))

    def gradients(self, R: np.ndarray) -> np.ndarray:
        """The limited gradients of every local triangle from the layer R (ghosts updated)."""
        limited_gradients(R, self.rdof, self.xc, self.nbr, self.fmid, self.owned, self.grad)
        if self._gradf is not None and self._gdofs is None:
            compat.scatter_forward(self._gradf)
        elif self._gradf is not None:
            g = self._gradf.x.array.reshape(-1, 2)
            g[self._gdofs[: self.owned]] = self.grad[: self.owned]
            compat.scatter_forward(self._gradf)
            self.grad[:] = g[self._gdofs]
        return self.grad

    def __call__(self, dR: np.ndarray, vertex_g, cell_g, source) -> np.ndarray:
        """dR ← the layer's rate on the owned triangles (R, the direction and the exchange loaded in the
        scheme's Functions); returns this rank's outflow of each open side.  `source` is the exchange
        plus the source, per owned triangle."""
        s = self.surface
        R = s.R.x.array
        self.gradients(R)
        self.outflow[:] = 0.0
        self.top_rate = layer_rates(R, self.rdof, self.xc, self.grad, vertex_g, cell_g, s.continuous_direction,
                                    self.eps2, self.positive, self.law, self.fcell, self.fvert, self.fnormal,
                                    self.flength, self.fmid_f, self.ecell, self.evert, self.enormal, self.elength,
                                    self.emid, self.eside, self.inv_area, self.owned, source, dR, self.outflow,
                                    self.rate, self.dep_rate)
        return self.outflow

    def reconstruction_values(self, R: np.ndarray) -> np.ndarray:
        """(owned triangles, 3) the limited linear layer at each triangle's vertices, in the dofmap order of
        a DG-P1 space (for `layer_form`)."""
        g = self.gradients(R)
        P = self.surface.X[self.cells_all[: self.owned]]
        means = R[self.rdof[: self.owned]]
        return means[:, None] + np.einsum("ckj,cj->ck", P - self.xc[: self.owned, None, :], g[: self.owned])
