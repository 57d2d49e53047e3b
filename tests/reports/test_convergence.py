"""Observed orders of convergence, fitted on 4 meshes (50–400 cells, L = 1000d).

1. The full problem at t = t1/2 against the closed forms.  The solution has
   kinks (at x_uh, at x_dh, and in h̃ at x_uh), where the exact solution is only
   C⁰; the L1 error there is limited to about h^1.5 for every scheme of degree
   ≥ 1 (measured 1.40–1.63) and to h¹ for DG-P0 (measured 0.92).
2. Smooth windows before t1: the top region x > x_dh + 50 (smooth, upstream of
   every kink: measured DG-P0 0.92, DG-P1 1.86, DG-P2 2.43, SUPG-P1 1.48,
   SUPG-P2 1.75) and the plateau x_uh + 50 < x < x_dh − 50, where the exact R is
   constant in x and the error is kink pollution that dies out quickly (all ≥ 2.5).
3. h̃ alone with a smooth (C³) initial step, advected by the uphill wave: the
   design orders p + 1 (measured DG 0.88, 2.14, 3.11; SUPG 2.23, 3.01).  For SUPG
   the Crank–Nicolson step is scaled as Δt ∝ h^1.5 so that time errors do not
   mask the spatial order.

Each floor sits 0.1–0.3 below the measured order.  Only test 3 reaches the design
orders; the top window is not yet asymptotic at these meshes (R1top bends
strongly near x = L, where R → 0).
"""
import numpy as np
import pytest
from mpi4py import MPI

from fem.core import analytic, compat, output as io
from fem.open_cell import diagnostics
from fem.open_cell.discretisation import Discretisation
from fem.model import paper_cell
from fem import run
from fem.open_cell.scene import Scheme
from conftest import small_scene

MESHES = (50, 100, 200, 400)
SCHEMES = {  # name: (family, degree, ts, cfl)
    "DG-P0": ("dg", 0, "ssp", 0.9),
    "DG-P1": ("dg", 1, "ssp", 0.5),
    "DG-P2": ("dg", 2, "ssp", 0.3),
    "SUPG-P1": ("supg", 1, "cn", 0.5),
    "SUPG-P2": ("supg", 2, "cn", 0.5),
}
FLOORS = {  # name: (full, top window, plateau window, h̃ alone)
    "DG-P0": (0.8, 0.8, 2.0, 0.75),
    "DG-P1": (1.3, 1.65, 2.5, 1.9),
    "DG-P2": (1.3, 2.2, 2.5, 2.8),
    "SUPG-P1": (1.3, 1.35, 2.5, 1.9),
    "SUPG-P2": (1.2, 1.6, 2.5, 2.7),
}


def fitted_order(cells, errors) -> float:
    """Least-squares slope of log(error) against log(h)."""
    slope = np.polyfit(np.log(1.0 / np.asarray(cells, float)), np.log(np.asarray(errors)), 1)[0]
    return float(slope)


def test_fit_recovers_a_known_slope():
    h = 1.0 / np.array(MESHES)
    assert fitted_order(MESHES, 3.0 * h**2.5) == pytest.approx(2.5, abs=1e-12)


@pytest.mark.parametrize("name", list(SCHEMES))
def test_orders_of_the_open_cell_before_t1(name):
    family, degree, ts, cfl = SCHEMES[name]
    cell = paper_cell()
    t = 0.5 * analytic.events(cell)["t1"]
    xuh, xdh = float(analytic.x_uh(cell, t)), float(analytic.x_dh(cell, t))
    windows = {"full": None, "top": (xdh + 50.0, cell.L), "plateau": (xuh + 50.0, xdh - 50.0)}
    errs = {k: [] for k in windows}
    for n in MESHES:
        r = run(small_scene(cells=n, family=family, degree=degree, ts=ts, cfl=cfl, times=(t,)))
        for k, win in windows.items():
            e, norm, _ = diagnostics.l1_error(r.vertex_x, r.node_x, r.frames["R"][0],
                                              lambda x: analytic.R_closed(cell, x, t), window=win)
            errs[k].append(e / norm)
    orders = {k: fitted_order(MESHES, v) for k, v in errs.items()}
    full, top, plateau, _ = FLOORS[name]
    assert all(np.diff(np.log(errs["full"])) < 0), errs["full"]
    assert orders["full"] >= full, orders
    assert orders["top"] >= top, orders
    assert orders["plateau"] >= plateau, orders


def smooth_step(x, a=300.0, w=300.0, height=10.0):
    """A C³ step from 0 (x ≤ a) to `height` (x ≥ a + w)."""
    s = np.clip((x - a) / w, 0.0, 1.0)
    return height * s**4 * (35 - 84 * s + 70 * s**2 - 20 * s**3)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SCHEMES))
def test_order_of_h_tilde_alone_on_a_smooth_profile(name):
    from fem.open_cell.cell_stepper import OpenCellStepper

    family, degree, ts, cfl = SCHEMES[name]
    cell, T = paper_cell(), 100.0
    errs = []
    for n in MESHES:
        c = cfl * (MESHES[0] / n) ** 0.5 if family == "supg" else cfl
        mesh = compat.uniform_interval_mesh(MPI.COMM_WORLD, n, cell.L)
        disc = Discretisation(cell, mesh, Scheme(family, degree, ts, c), {})
        V, dofs = disc.sub[0]
        f = compat.function(V)
        f.interpolate(lambda x: smooth_step(x[0]))
        disc.u.x.array[dofs] = f.x.array
        stepper = OpenCellStepper(disc)
        stepper.advance_to(T)
        stepper.state()
        lay = io.CanonicalLayout(disc, 0)
        e, norm, _ = diagnostics.l1_error(lay.vertex_x_all, lay.node_x_all, lay.gather(disc.u.x.array),
                                          lambda x: smooth_step(x - cell.v_uh * T))
        errs.append(e / norm)
    assert fitted_order(MESHES, errs) >= FLOORS[name][3], errs
