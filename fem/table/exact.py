"""The exact 2-D cases and the errors of a run against them (used by the tests and demos/table_figures.py).

* **The strip.**  A rectangle of width W and length L with walls on its long sides and at the
  top, open at the bottom, rotated by any angle, with h₀ = θ_max·δ: the paper's open cell along
  the strip, exact to the last digit in fem.core.analytic.
* **The cone.**  h₀ = θ_max (L − r) on an open disc: the radial reduction (fem.table.radial), converged.
* **The poured disc.**  A central source of total rate F on an open disc: at equilibrium
  h = θ_n (L − r), Q(R) = F/(2πr) and the outflow is F (Hadeler–Kuttler, Cannarsa–Cardaliaguet).
* **Well-balanced.**  A run continued from its equilibrium stays there (`equilibrium_drift`).  The
  exact equilibrium is not an equilibrium of the scheme (the P1 interpolant of a cone has polygonal
  level sets): started there, a heap moves once by its discretisation error (`poured_exact_state`).
"""
from __future__ import annotations

import numpy as np

from fem.core import analytic
from fem.table import run as table_run, radial
from fem.table import scene as table_scene
from fem.table import stepper as table_stepper
from fem import model as M
from fem.core.errors import SceneError

MODEL = {"exchange": "saturated", "velocity": "linear", "v_uh": 3.0, "eta": 0.1, "theta_n": 0.5}


def _scheme(layer=None, **keys) -> dict:
    return {**keys, **({"layer": layer} if layer is not None else {})}


def strip_scene(angle: float = 0.0, cell: float = 1.25, degree: int = 0, width: float = 10.0,
                length: float = 100.0, times=("t1", "t2"), layer: str | None = None) -> table_scene.TableScene:
    """The strip at `angle`; `layer` None: the scene's default (the finite volume; DG-P1 for degree 1)."""
    return table_scene.from_dict({
        "model": dict(MODEL),
        "table": {"shape": "rectangle", "size": [width, length], "cell_size": cell, "angle": angle,
                  "walls": ["left", "right", "top"]},
        "heap": {"h0": "theta_max * delta"}, "scheme": _scheme(degree=degree, layer=layer),
        "output": {"times": list(times)},
    }, name=f"strip{angle:g}")


def _one_rank(surf) -> None:
    """The errors here compare local arrays with the exact fields: one rank only (a 2-rank run is
    checked against a serial one by tests/test_mpi.py instead)."""
    if surf.comm.size > 1:
        raise SceneError("fem.table.exact measures errors on one rank; run it without mpirun")


def rel_l1(weights, value, exact) -> float:
    return float(np.sum(weights * np.abs(value - exact)) / np.sum(weights * np.abs(exact)))


def strip_errors(sc: table_scene.TableScene):
    """(result, [(rel. L1 of R, rel. L1 of h) at each output time]) against the open cell."""
    r = table_run.run(sc)
    surf = r.surface
    _one_rank(surf)
    L = sc.table.size[1]
    cell = M.OpenCell(M.build_model(sc.model), L)
    a = np.radians(sc.table.angle)
    back = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])     # undo the rotation
    x_cells = (surf.X[surf.cells_h].mean(axis=1) @ back.T)[:, 1] + L / 2   # distance to the open bottom
    x_vertices = (surf.X @ back.T)[:, 1] + L / 2
    out = []
    for t, h, R in zip(r.times, r.frames["h"], r.frames["R"]):
        eR = rel_l1(surf.areas_cell, surf.cell_means(R), analytic.R_closed(cell, x_cells, t))
        eh = rel_l1(surf.lumped, h, sc.theta_n * x_vertices + analytic.h_tilde(cell, x_vertices, t))
        out.append((eR, eh))
    return r, np.array(out)


def cone_scene(cell: float = 2.0, degree: int = 0, radius: float = 40.0,
               times=("0.5*t1", "t1", "t2", "t2 + 0.25*(t_end - t2)"), direction: str = "vertex",
               layer: str | None = None) -> table_scene.TableScene:
    return table_scene.from_dict({
        "model": dict(MODEL), "table": {"shape": "disc", "size": [radius], "cell_size": cell},
        "heap": {"h0": "theta_max * delta"}, "scheme": _scheme(degree=degree, direction=direction, layer=layer),
        "output": {"times": list(times)},
    }, name="cone")


def cone_errors(sc: table_scene.TableScene, annuli: int = 2000):
    """(result, reference, rel. L1 of R at each output time, rel. L1 of h at the last)."""
    r = table_run.run(sc)
    surf = r.surface
    _one_rank(surf)
    L = sc.table.size[0]
    ref = radial.cone(sc.table_model(), L, r.times, cells=annuli)
    centroids = surf.X[surf.cells_h].mean(axis=1)
    rc = np.hypot(centroids[:, 0], centroids[:, 1])
    errs = np.array([rel_l1(surf.areas_cell, surf.cell_means(R), ref.at(k, rc)) for k, R in enumerate(r.frames["R"])])
    # h is the open cell's in x = L − r (the peak stays sharp)
    cell_1d = M.OpenCell(M.build_model(sc.model), L)
    rv = np.hypot(surf.X[:, 0], surf.X[:, 1])
    h_exact = sc.theta_n * (L - rv) + analytic.h_tilde(cell_1d, L - rv, r.times[-1])
    return r, ref, errs, rel_l1(surf.lumped, r.frames["h"][-1], h_exact)


def poured_scene(radius: float = 20.0, cell: float = 2.0, source_radius: float = 4.0, t_end: float = 400.0):
    """An empty open disc under a central source f = 1 on r < source_radius − 1 (a unit ramp to 0 at
    source_radius), with the interpolated exchange, to t_end."""
    return table_scene.from_dict({
        "model": {"exchange": "interpolated", "velocity": "linear", "xi_prime": 3.0, "v_uh": 3.0,
                  "theta_n": 0.5},
        "table": {"shape": "disc", "size": [radius], "cell_size": cell},
        "heap": {"h0": 0.0, "source": f"min(1, max(0, {source_radius} - r))"},
        "output": {"times": [0.5 * t_end, t_end]}}, name="pour")


def rain_scene(half: float = 20.0, cell: float = 2.0, rain: float = 0.2, t_end: float = 200.0):
    """The open square [−L, L]² under uniform rain f₀ (interpolated exchange), from an empty table."""
    return table_scene.from_dict({
        "model": {"exchange": "interpolated", "velocity": "linear", "xi_prime": 3.0, "v_uh": 3.0,
                  "theta_n": 0.5},
        "table": {"shape": "rectangle", "size": [2 * half, 2 * half], "cell_size": cell},
        "heap": {"h0": 0.0, "source": rain}, "output": {"times": [0.5 * t_end, t_end]}}, name="rain")


def rain_equilibrium(result) -> dict:
    """The last frame of the square under rain against h = θ_n δ and Q(R) = f₀ (max(|x|,|y|) − min(|x|,|y|)),
    Q away from the diagonal ridges (two cells) and the first cell at the edge; h everywhere, ridges
    included; the outflow rate at the end against the input."""
    sc, surf = result.scene, result.surface
    _one_rank(surf)
    L, cell, f0 = 0.5 * sc.table.size[0], sc.table.cell_size, float(sc.heap.source)
    X = surf.X
    delta = L - np.maximum(np.abs(X[:, 0]), np.abs(X[:, 1]))
    h = result.frames["h"][-1]
    ridge = np.abs(np.abs(X[:, 0]) - np.abs(X[:, 1])) < 0.5 * cell
    c = X[surf.cells_h].mean(axis=1)
    ax, ay = np.abs(c[:, 0]), np.abs(c[:, 1])
    Q_exact = f0 * (np.maximum(ax, ay) - np.minimum(ax, ay))
    Q = sc.table_model().model.flux(surf.cell_means(result.frames["R"][-1]))
    m = (np.abs(ax - ay) > 2 * cell) & (np.maximum(ax, ay) < L - cell)
    t = np.asarray(result.outflow_t)
    q = np.asarray(result.outflow_q).sum(axis=1)
    n = max(3, len(t) // 50)
    rate = (q[-1] - q[-n]) / (t[-1] - t[-n])
    return {"rel_l1_h": rel_l1(surf.lumped, h, sc.theta_n * delta),
            "max_h_error_on_ridges": float(np.max(np.abs(h - sc.theta_n * delta)[ridge])),
            "ridge_vertices": int(ridge.sum()),
            "rel_l1_Q": rel_l1(surf.areas_cell[m], Q[m], Q_exact[m]),
            "outflow_over_input_minus_1": float(rate / (f0 * 4 * L * L) - 1.0)}


def poured_equilibrium(result, source_radius: float, bins: int = 8) -> dict:
    """The last frame of a poured open disc against h = θ_n (L − r) and Q(R) = F/(2πr), outside the
    source and its first two cells, and the outflow rate at the end against F."""
    sc, surf = result.scene, result.surface
    _one_rank(surf)
    L = sc.table.size[0]
    F = result.summary["table"]["poured"] / result.summary["t_reached"]          # a constant source
    R = surf.cell_means(result.frames["R"][-1])
    Q = sc.table_model().model.flux(R)
    c = surf.X[surf.cells_h].mean(axis=1)
    rc = np.hypot(c[:, 0], c[:, 1])
    inner = source_radius + 2 * sc.table.cell_size
    ring = (rc > inner) & (rc < L - sc.table.cell_size)
    eQ = rel_l1(surf.areas_cell[ring], Q[ring], F / (2 * np.pi * rc[ring]))
    rv = np.hypot(surf.X[:, 0], surf.X[:, 1])
    vr = rv > inner
    eh = rel_l1(surf.lumped[vr], result.frames["h"][-1][vr], sc.theta_n * (L - rv[vr]))
    t = np.asarray(result.outflow_t)
    q = np.asarray(result.outflow_q).sum(axis=1)
    n = max(3, len(t) // 50)
    rate = (q[-1] - q[-n]) / (t[-1] - t[-n])
    return {"F": F, "rel_l1_Q": eQ, "rel_l1_h": eh, "outflow_rate": float(rate),
            "outflow_over_F_minus_1": float(rate / F - 1.0)}


def equilibrium_drift(result, duration: float) -> dict:
    """Continue a run from its last frame for `duration`: the rel. L1 change of h and of R (the
    triangle means).  At the scheme's equilibrium both stay at round-off: it is well-balanced.
    The clock restarts at 0, so the source must not depend on t."""
    surf = result.surface
    _one_rank(surf)
    h1, R1 = result.frames["h"][-1].copy(), result.frames["R"][-1].copy()
    stepper = table_stepper.TableStepper(surf, h1, R1, result.scene.scheme.step_fraction)
    stepper.advance_to(duration)
    h, R, _ = stepper.state
    return {"duration": duration, "steps": stepper.steps, "drift_h": rel_l1(surf.lumped, h, h1),
            "drift_R": rel_l1(surf.areas_cell, surf.cell_means(R), surf.cell_means(R1))}


def poured_exact_state(surf, sc: table_scene.TableScene, source_radius: float):
    """(h, R) of the exact equilibrium of `poured_scene`: h = θ_n (L − r) at the vertices, and on the
    triangles (DG-P0) the R with Q(R) = F(r)/(2πr), F(r) the source poured within r."""
    _one_rank(surf)
    if surf.degree != 0:
        raise SceneError("poured_exact_state fills a DG-P0 layer; use scheme.degree = 0")
    L, flux = sc.table.size[0], sc.table_model().model.flux
    rv = np.hypot(surf.X[:, 0], surf.X[:, 1])
    h = sc.theta_n * (L - rv)
    h[surf.fixed] = 0.0
    c = surf.X[surf.cells_h].mean(axis=1)
    rc = np.hypot(c[:, 0], c[:, 1])
    rr = np.linspace(0.0, source_radius, 40001)
    f = np.clip(source_radius - rr, 0.0, 1.0) * rr
    F = 2 * np.pi * np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(rr))])
    q = np.interp(rc, rr, F) / (2 * np.pi * rc)
    lo, hi = np.zeros_like(q), np.full_like(q, 1.0)
    while np.any(flux(hi) < q):                               # Q rises with R: bisect
        hi = np.where(flux(hi) < q, 2 * hi, hi)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        low = flux(mid) < q
        lo, hi = np.where(low, mid, lo), np.where(low, hi, mid)
    R = np.zeros(surf.nR)
    R[surf.cells_R[:, 0]] = 0.5 * (lo + hi)
    return h, R
