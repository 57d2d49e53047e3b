r"""A Cartesian finite-volume code for the heap on a table: what a careful physicist would write
instead of fem's unstructured finite elements (a baseline of `fem convergence` on 2-D scenes).

The model is fem's (docs/2d.md)::

    ∂h/∂t = −E(R) (|∇h| − θ_n)
    ∂R/∂t + ∇·(Q(R) s) = E(R) (|∇h| − θ_n),        s = −∇h / (|∇h|² + (εθ_n)²)^{1/2}

**The grid.**  Square cells of side Δx cover the table's bounding box (and three cells more).  h
and R live at the cell centres.  The cells whose centre is on the table are updated; the cells
outside it within two cells of one (the stencils' reach) are *ghost cells*.  A ghost cell takes the
value of the field at its mirror image across the nearest edge (bilinear in the grid; the image's
cells may be ghosts too, so the ghost values solve one sparse system, factored once), with the sign
of the edge's kind:

* an **open** edge: h_ghost = −h(image) (the heap ends at h = 0 on the edge), R_ghost = +R(image)
  (the layer leaves freely);
* a **wall**: h_ghost = +h(image) (no slope across the wall), R_ghost = +R(image).

So the edges are immersed: the cut cells are not stair-steps of the table.  Beyond a corner the
ghost takes the kind of one of the two sides.  The flux through the faces between table and ghost
cells is the outflow (at a wall it nets to about zero, not exactly), so Σ (h + R) Δx² + outflow is
conserved to round-off.

**h: a monotone (Godunov) Hamiltonian** of second-order ENO one-sided differences
(δ²h_i = h_{i+1} − 2h_i + h_{i−1}),

    D⁻ₓh_i = [h_i − h_{i−1} + ½ minmod(δ²h_i, δ²h_{i−1})] / Δx,
    D⁺ₓh_i = [h_{i+1} − h_i − ½ minmod(δ²h_i, δ²h_{i+1})] / Δx,
    |∇h|² ≈ max(max(D⁻ₓh, 0)², min(D⁺ₓh, 0)²) + (the same in y),

which is Godunov's flux for H(p) = |p| (convex, least at 0): ridges take the steeper side, valleys
are flat.  The same |∇h| drives the exchange, so ∂(h + R)/∂t is a divergence in every cell.

**Beside an open edge** a cell reads its slope to the edge itself, |∇h| = h/δ (δ its distance to the
edge, where h = 0 and ∇h is normal to it), and its exchange is scaled by min(1, 2δ/Δx) so that a
cell centre close to the edge does not make the step stiff (Russo and Smereka's sub-cell fix for
level sets, J. Comput. Phys. 163, 2000).  Without it the ghost values of h, read by the one-sided
differences, carry an error of O(Δx) from cell to cell where the edge runs along a grid line: an
O(1) error of |∇h| that the exchange turns into R (the cone's error stopped at 1.7%).

**R: MUSCL with minmod** slopes and the upwind flux Q(R_up) s·n at every face, s from the centred
gradient of h at the face.  The exchange is fem's: E (|∇h| − θ_n) where it erodes, and deposition
switched off linearly below one grain, E min(1, R/d) (ξ' for the interpolated law).

**Time**: SSP-RK3 (Shu–Osher), Δt = CFL Δx / (2√2 max(v(R_max), E_max)) with CFL 0.9 (the
forward-Euler bound of 2-D MUSCL-minmod is ½ per unit of |s_x| + |s_y| ≤ √2), and at most
0.9 d / (E θ_n) (the deposition's positivity), cut to land on every output time.

Compiled with numba.  `solve(scene, dx, times)` runs a 2-D scene of fem (a `fem.table.scene.TableScene`:
a built-in table, no source) on cells of side dx.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numba
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from fem.table import geometry as T
from fem.table import scene as table_scene
from fem.model import InterpolatedExchange

CFL = 0.9
INSIDE, GHOST, IDLE = 1, 2, 0


# -- the immersed table -------------------------------------------------------------------------
@dataclass(frozen=True)
class Grid:
    """Square cells of side dx from (x0, y0); the cell kinds and the ghost cells' mirror maps."""

    x0: float
    y0: float
    dx: float
    kind: np.ndarray            # (nx, ny) INSIDE, GHOST or IDLE
    ghosts: np.ndarray          # (g, 2) indices of the ghost cells
    mirror_h: sp.csr_matrix     # (g, nx·ny): h at the ghosts from h on the table (−h at an open edge)
    mirror_R: sp.csr_matrix     # the same for R (+R everywhere)
    rim: np.ndarray             # (nx, ny) a table cell's distance to the open edge beside it, else 0

    @property
    def shape(self) -> tuple[int, int]:
        return self.kind.shape

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        nx, ny = self.shape
        x = self.x0 + (np.arange(nx) + 0.5) * self.dx
        y = self.y0 + (np.arange(ny) + 0.5) * self.dx
        return np.meshgrid(x, y, indexing="ij")


def _nearest_on_segments(p: np.ndarray, a: np.ndarray, b: np.ndarray):
    """For points p (n, 2): distance to the nearest segment [a_k, b_k], the nearest point, and k."""
    best = np.full(len(p), np.inf)
    point = np.zeros_like(p)
    which = np.zeros(len(p), dtype=np.int64)
    for k in range(len(a)):
        e = b[k] - a[k]
        t = np.clip(((p - a[k]) @ e) / (e @ e), 0.0, 1.0)
        q = a[k] + t[:, None] * e
        dist = np.hypot(*(p - q).T)
        closer = dist < best
        best[closer], point[closer], which[closer] = dist[closer], q[closer], k
    return best, point, which


def build_grid(spec: T.TableSpec, dx: float) -> Grid:
    """The grid over a built-in table's bounding box, with the mirror maps of its ghost cells."""
    if spec.file is not None or spec.shape not in ("rectangle", "disc", "lshape", "polygon"):
        raise ValueError("the Cartesian baseline needs a built-in table shape, not a mesh file")
    line = T.outline(spec)
    lo, hi = line.points.min(axis=0) - 3 * dx, line.points.max(axis=0) + 3 * dx
    nx, ny = (int(math.ceil(v)) for v in (hi - lo) / dx)
    g = Grid(float(lo[0]), float(lo[1]), dx, np.zeros((nx, ny), np.int8), np.zeros((0, 2), np.int64),
             sp.csr_matrix((0, nx * ny)), sp.csr_matrix((0, nx * ny)), np.zeros((nx, ny)))
    X, Y = g.centres()
    P = np.stack([X.ravel(), Y.ravel()], axis=1)
    if spec.shape == "disc":
        radius = float(spec.size[0])
        r = np.hypot(P[:, 0], P[:, 1])
        inside = r < radius
        kinds_of = np.full(len(P), line.kinds[0])
        safe = np.maximum(r, 1e-300)
        nearest = P * (radius / safe)[:, None]
    else:
        from matplotlib.path import Path as MPath
        inside = MPath(line.points).contains_points(P)
        a, b = line.points, np.roll(line.points, -1, axis=0)
        _, nearest, k = _nearest_on_segments(P, a, b)
        kinds_of = line.kinds[k]
    kind = np.where(inside, INSIDE, IDLE).reshape(nx, ny).astype(np.int8)
    near = np.zeros_like(kind, dtype=bool)                 # within two cells (Chebyshev) of the table
    ins = kind == INSIDE
    for di in range(-2, 3):
        for dj in range(-2, 3):
            near |= np.roll(np.roll(ins, di, axis=0), dj, axis=1)
    kind[near & ~ins] = GHOST
    ghosts = np.argwhere(kind == GHOST)
    flat = ghosts[:, 0] * ny + ghosts[:, 1]
    image = 2.0 * nearest[flat] - P[flat]
    fi, fj = (image[:, 0] - g.x0) / dx - 0.5, (image[:, 1] - g.y0) / dx - 0.5
    i0, j0 = np.floor(fi).astype(np.int64), np.floor(fj).astype(np.int64)
    wx, wy = fi - i0, fj - j0
    rows, cols, vals = [], [], []
    for gi in range(len(ghosts)):
        # the image's bilinear stencil among the known cells (the ghost itself among them: the system
        # below solves for it), left out only for a ghost on the edge, which is its own image
        st = [(i0[gi] + a, j0[gi] + b, (wx[gi] if a else 1 - wx[gi]) * (wy[gi] if b else 1 - wy[gi]))
              for a in (0, 1) for b in (0, 1)]
        st = [(i, j, w) for i, j, w in st if kind[i, j] != IDLE and w > 0
              and not ((i, j) == tuple(ghosts[gi]) and w > 1 - 1e-9)]
        if not st:
            raise ValueError(f"a ghost cell at {P[flat[gi]]} has no known cell around its image; refine the grid")
        total = sum(w for *_, w in st)
        for i, j, w in st:
            rows.append(gi)
            cols.append(i * ny + j)
            vals.append(w / total)
    W = sp.csr_matrix((vals, (rows, cols)), shape=(len(ghosts), nx * ny))
    h_sign = np.where(kinds_of[flat] == T.OPEN, -1.0, 1.0)
    # u_G = σ (W_GI u_I + W_GG u_G): solved once for the map from the table cells to the ghosts
    on_table = np.flatnonzero(kind.ravel() == INSIDE)
    W_GG = W[:, flat]
    used = np.intersect1d(np.unique(W.indices), on_table)      # the table cells some image needs
    W_GI = W[:, used].toarray()
    maps = []
    for sign in (h_sign, np.ones(len(ghosts))):
        S = sp.diags(sign)
        lu = spla.splu((sp.identity(len(ghosts)) - S @ W_GG).tocsc())
        M = lu.solve(sign[:, None] * W_GI)
        M[np.abs(M) < 1e-15] = 0.0
        M = sp.csr_matrix(M)
        maps.append(sp.csr_matrix((M.data, used[M.indices], M.indptr), shape=(len(ghosts), nx * ny)))
    # the table cells beside an open edge (a 4-neighbour is a ghost of an open edge), and their distance to it
    open_ghost = np.zeros(nx * ny, dtype=bool)
    open_ghost[flat[kinds_of[flat] == T.OPEN]] = True
    open_ghost = open_ghost.reshape(nx, ny)
    beside = np.zeros_like(open_ghost)
    for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        beside |= np.roll(np.roll(open_ghost, di, axis=0), dj, axis=1)
    beside &= kind == INSIDE
    dist = np.zeros(nx * ny)
    dist[beside.ravel()] = _delta(spec)(P[beside.ravel()])     # to the nearest open edge, not a wall
    rim = np.where(beside, np.maximum(dist.reshape(nx, ny), 1e-12 * dx), 0.0)
    return Grid(g.x0, g.y0, dx, kind, ghosts, maps[0], maps[1], rim)


@numba.njit(cache=True)
def _fill(indptr, indices, data, ghosts, u):
    """u at every ghost cell from u on the table (a sparse map, rows of the ghosts)."""
    flat = u.ravel()
    for g in range(ghosts.shape[0]):
        acc = 0.0
        for k in range(indptr[g], indptr[g + 1]):
            acc += data[k] * flat[indices[k]]
        u[ghosts[g, 0], ghosts[g, 1]] = acc


# -- one stage ----------------------------------------------------------------------------------
@numba.njit(cache=True, inline="always")
def _minmod(a, b):
    if a * b <= 0.0:
        return 0.0
    return a if abs(a) < abs(b) else b


@numba.njit(cache=True, inline="always")
def _flux(R, c, delta, alpha):
    """Q(R) with v(R) = c (R + δ)^α = Q'(R)."""
    if R <= 0.0:
        return 0.0
    if alpha == 1.0:
        return c * (0.5 * R * R + delta * R)
    return c * ((R + delta) ** (alpha + 1.0) - delta ** (alpha + 1.0)) / (alpha + 1.0)


@numba.njit(cache=True)
def _hamiltonian(h, kind, dx, H):
    """Godunov's |∇h| of ENO2 one-sided differences at every table cell."""
    nx, ny = h.shape
    for i in range(nx):
        for j in range(ny):
            if kind[i, j] != 1:
                continue
            c = h[i, j]
            d2 = h[i + 1, j] - 2.0 * c + h[i - 1, j]
            dm = (c - h[i - 1, j] + 0.5 * _minmod(d2, c - 2.0 * h[i - 1, j] + h[i - 2, j])) / dx
            dp = (h[i + 1, j] - c - 0.5 * _minmod(d2, h[i + 2, j] - 2.0 * h[i + 1, j] + c)) / dx
            gx = max(max(dm, 0.0), -min(dp, 0.0))
            d2 = h[i, j + 1] - 2.0 * c + h[i, j - 1]
            dm = (c - h[i, j - 1] + 0.5 * _minmod(d2, c - 2.0 * h[i, j - 1] + h[i, j - 2])) / dx
            dp = (h[i, j + 1] - c - 0.5 * _minmod(d2, h[i, j + 2] - 2.0 * h[i, j + 1] + c)) / dx
            gy = max(max(dm, 0.0), -min(dp, 0.0))
            H[i, j] = math.sqrt(gx * gx + gy * gy)


@numba.njit(cache=True)
def _rates(h, R, kind, rim, dx, H, dh, dR, Fx, Fy, theta_n, eps2, v_uh, xi, deposit, c, delta, alpha):
    """dh/dt and dR/dt at the table cells; the outflow rate through the ghost faces."""
    nx, ny = h.shape
    _hamiltonian(h, kind, dx, H)
    # the faces: x-faces (i+½, j) and y-faces (i, j+½) with a table cell on either side
    for i in range(1, nx - 2):
        for j in range(1, ny - 1):
            if kind[i, j] != 1 and kind[i + 1, j] != 1:
                continue
            gx = (h[i + 1, j] - h[i, j]) / dx
            gy = (h[i, j + 1] + h[i + 1, j + 1] - h[i, j - 1] - h[i + 1, j - 1]) / (4.0 * dx)
            u = -gx / math.sqrt(gx * gx + gy * gy + eps2)
            if u > 0.0:
                Rl = R[i, j] + 0.5 * _minmod(R[i, j] - R[i - 1, j], R[i + 1, j] - R[i, j])
                Fx[i, j] = _flux(Rl, c, delta, alpha) * u
            else:
                Rr = R[i + 1, j] - 0.5 * _minmod(R[i + 1, j] - R[i, j], R[i + 2, j] - R[i + 1, j])
                Fx[i, j] = _flux(Rr, c, delta, alpha) * u
    for i in range(1, nx - 1):
        for j in range(1, ny - 2):
            if kind[i, j] != 1 and kind[i, j + 1] != 1:
                continue
            gy = (h[i, j + 1] - h[i, j]) / dx
            gx = (h[i + 1, j] + h[i + 1, j + 1] - h[i - 1, j] - h[i - 1, j + 1]) / (4.0 * dx)
            u = -gy / math.sqrt(gx * gx + gy * gy + eps2)
            if u > 0.0:
                Rl = R[i, j] + 0.5 * _minmod(R[i, j] - R[i, j - 1], R[i, j + 1] - R[i, j])
                Fy[i, j] = _flux(Rl, c, delta, alpha) * u
            else:
                Rr = R[i, j + 1] - 0.5 * _minmod(R[i, j + 1] - R[i, j], R[i, j + 2] - R[i, j + 1])
                Fy[i, j] = _flux(Rr, c, delta, alpha) * u
    out = 0.0
    for i in range(nx):
        for j in range(ny):
            if kind[i, j] != 1:
                continue
            Rc = R[i, j]
            E = v_uh if xi <= 0.0 else v_uh * max(Rc, 0.0) / (max(Rc, 0.0) + xi)
            ex = H[i, j] - theta_n
            scale = 1.0
            if rim[i, j] > 0.0:                 # beside an open edge: the slope to the edge itself
                ex = max(h[i, j], 0.0) / rim[i, j] - theta_n
                scale = min(1.0, rim[i, j] / (0.5 * dx))
            rate = E * ex if ex > 0.0 else E * min(1.0, max(Rc, 0.0) / deposit) * ex
            rate *= scale
            dh[i, j] = -rate
            dR[i, j] = rate - (Fx[i, j] - Fx[i - 1, j] + Fy[i, j] - Fy[i, j - 1]) / dx
            if kind[i + 1, j] != 1:
                out += Fx[i, j] * dx
            if kind[i - 1, j] != 1:
                out -= Fx[i - 1, j] * dx
            if kind[i, j + 1] != 1:
                out += Fy[i, j] * dx
            if kind[i, j - 1] != 1:
                out -= Fy[i, j - 1] * dx
    return out


@numba.njit(cache=True)
def _combine(a, u0, b, u1, dt, du, kind, out):
    """out = a u0 + b (u1 + dt du) on the table cells."""
    nx, ny = out.shape
    for i in range(nx):
        for j in range(ny):
            if kind[i, j] == 1:
                out[i, j] = a * u0[i, j] + b * (u1[i, j] + dt * du[i, j])


@numba.njit(cache=True)
def _max_on(R, kind):
    m = 0.0
    nx, ny = R.shape
    for i in range(nx):
        for j in range(ny):
            if kind[i, j] == 1 and R[i, j] > m:
                m = R[i, j]
    return m


# -- the run ------------------------------------------------------------------------------------
@dataclass
class FVResult:
    """The table cells' centres, areas and values at the output times, with the wall time to each."""

    grid: Grid
    x: np.ndarray
    y: np.ndarray
    area: float
    times: list
    R: list = field(default_factory=list)
    h: list = field(default_factory=list)
    wall_at: list = field(default_factory=list)
    steps_at: list = field(default_factory=list)
    outflow: float = 0.0
    mass0: float = 0.0
    mass: float = 0.0
    setup_s: float = 0.0


class Solver:
    """The scene's parameters on a grid, and its SSP-RK3 steps."""

    def __init__(self, sc: table_scene.TableScene, dx: float):
        if not (isinstance(sc.heap.source, (int, float)) and sc.heap.source == 0):
            raise ValueError("the Cartesian baseline runs heaps without a source")
        sm = sc.table_model()
        m = sm.model
        self.c, self.delta, self.alpha = (float(v) for v in m.velocity.speed_law())
        self.v_uh = float(m.exchange.max_rate())
        self.xi = float(m.exchange.xi_prime) if isinstance(m.exchange, InterpolatedExchange) else 0.0
        self.deposit = float(sm.deposit_scale)
        self.theta_n = sc.theta_n
        self.eps2 = (sm.epsilon * sc.theta_n) ** 2
        self.grid = build_grid(sc.table, dx)
        g = self.grid
        X, Y = g.centres()
        on = g.kind == INSIDE
        P = np.stack([X[on], Y[on]], axis=1)
        delta_of = _delta(sc.table)
        pts = {"x": P[:, 0], "y": P[:, 1], "r": np.hypot(P[:, 0], P[:, 1]), "delta": delta_of(P)}
        self.h = np.zeros(g.shape)
        self.R = np.zeros(g.shape)
        self.h[on] = table_scene.field_function(sc.heap.h0, "heap.h0", sc.names())(pts)
        self.R[on] = table_scene.field_function(sc.heap.R0, "heap.R0", sc.names())(pts)
        self.on, self.P = on, P
        self.work = [np.zeros(g.shape) for _ in range(8)]

    def fill(self, h, R) -> None:
        g = self.grid
        _fill(g.mirror_h.indptr, g.mirror_h.indices, g.mirror_h.data, g.ghosts, h)
        _fill(g.mirror_R.indptr, g.mirror_R.indices, g.mirror_R.data, g.ghosts, R)

    def rates(self, h, R, dh, dR) -> float:
        H, Fx, Fy = self.work[5], self.work[6], self.work[7]
        self.fill(h, R)
        return _rates(h, R, self.grid.kind, self.grid.rim, self.grid.dx, H, dh, dR, Fx, Fy, self.theta_n, self.eps2, self.v_uh,
                      self.xi, self.deposit, self.c, self.delta, self.alpha)

    def stable_dt(self) -> float:
        Rmax = _max_on(self.R, self.grid.kind)
        v = self.c * (Rmax + self.delta) ** self.alpha
        return CFL * min(self.grid.dx / (2.0 * math.sqrt(2.0) * max(v, self.v_uh)),
                         self.deposit / (self.v_uh * self.theta_n))

    def step(self, dt: float) -> float:
        """One SSP-RK3 step; the outflow over it."""
        h, R, k = self.h, self.R, self.grid.kind
        dh, dR, h1, R1 = self.work[:4]
        q0 = self.rates(h, R, dh, dR)
        _combine(0.0, h, 1.0, h, dt, dh, k, h1)
        _combine(0.0, R, 1.0, R, dt, dR, k, R1)
        q1 = self.rates(h1, R1, dh, dR)
        _combine(0.75, h, 0.25, h1, dt, dh, k, h1)
        _combine(0.75, R, 0.25, R1, dt, dR, k, R1)
        q2 = self.rates(h1, R1, dh, dR)
        _combine(1.0 / 3.0, h, 2.0 / 3.0, h1, dt, dh, k, h)
        _combine(1.0 / 3.0, R, 2.0 / 3.0, R1, dt, dR, k, R)
        return dt * (q0 + q1 + 4.0 * q2) / 6.0

    def mass(self) -> float:
        return float(np.sum(self.h[self.on] + self.R[self.on]) * self.grid.dx ** 2)


def _delta(spec: T.TableSpec):
    """δ (the distance to the nearest open edge) of points, as fem.table.run.build_table defines it."""
    if spec.shape == "disc":
        radius = float(spec.size[0])
        if "rim" in spec.walls:
            return lambda p: np.full(len(p), np.inf)
        return lambda p: np.maximum(radius - np.hypot(p[:, 0], p[:, 1]), 0.0)
    a, b = T.outline(spec).open_segments()
    return lambda p: T.distance_to_open_edges(p, None, (a, b))


def solve(sc: table_scene.TableScene, dx: float, times: list[float]) -> FVResult:
    """Run the scene on a grid of cell dx to each output time (the first run compiles)."""
    t0 = time.perf_counter()
    s = Solver(sc, dx)
    s.rates(s.h, s.R, s.work[0], s.work[1])                # compile (or load) outside the timed loop
    s.step(0.0)
    s.stable_dt()
    res = FVResult(s.grid, s.P[:, 0], s.P[:, 1], dx * dx, list(times), mass0=s.mass(),
                   setup_s=time.perf_counter() - t0)
    t, steps, out = 0.0, 0, 0.0
    wall0 = time.perf_counter()
    for t_out in times:
        while t < t_out:
            dt = s.stable_dt()
            if t + dt >= t_out - 1e-12 * max(1.0, t_out):
                dt = t_out - t
            out += s.step(dt)
            t = t_out if dt == t_out - t else t + dt
            steps += 1
            if not np.isfinite(s.R[s.on][0]):
                raise FloatingPointError(f"the Cartesian baseline blew up at t = {t:.4g}")
        res.wall_at.append(time.perf_counter() - wall0)
        res.steps_at.append(steps)
        res.R.append(s.R[s.on].copy())
        res.h.append(s.h[s.on].copy())
    res.outflow, res.mass = out, s.mass()
    return res
