"""Mass balance ∫(h̃ + R)dx + ∫Q(R(0,t))dt − ∫h̃₀dx, relative to ∫h̃₀dx.

DG closes it to round-off for every degree and for explicit (outflow integrated by
the Runge–Kutta stages themselves) and θ-type implicit stepping (PETSc's TS
quadrature).  SUPG's strong inflow conditions replace two residual rows, so its
balance is only bounded (measured −1.6e-4 on the delivered scene, 500 cells).
The outflow integral itself is checked against the analytic ∫Q(0,t)dt.
"""
import numpy as np
import pytest
from scipy.integrate import quad

from fem.core import analytic
from fem import run
from conftest import small_scene

CASES = [("dg", 0, "ssp", 0.9), ("dg", 1, "ssp", 0.5), ("dg", 2, "ssp", 0.3), ("dg", 1, "cn", 1.0),
         ("dg", 2, "beuler", 2.0), ("supg", 1, "cn", 0.5), ("supg", 2, "beuler", 1.0)]


@pytest.mark.parametrize("family,degree,ts,cfl", CASES)
def test_mass_balance(family, degree, ts, cfl):
    sc = small_scene(cells=120, family=family, degree=degree, ts=ts, cfl=cfl, times=("t1", "t_exit", "0.6*t2"))
    r = run(sc)
    m = r.summary["open_cell"]["measured"]
    bound = 1e-10 if family == "dg" else 1e-3
    assert abs(r.summary["mass_balance"]) <= bound, m
    # the outflow that closes the balance is the physical one (analytic ∫Q dt to the last time)
    cell = sc.open_cell()
    exact = quad(lambda s: float(analytic.outflow_closed(cell, s)), 0, r.times[-1], limit=400,
                 points=[analytic.events(cell)["t_exit"]])[0]
    t, q = r.outflow_t, r.outflow_Q0
    trapezoid = float(np.sum(0.5 * (q[1:] + q[:-1]) * np.diff(t)))
    assert trapezoid == pytest.approx(exact, rel=0.05 if degree == 0 else 0.01)
