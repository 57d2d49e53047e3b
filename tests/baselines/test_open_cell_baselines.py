"""The open cell's baselines (fem/baselines): the numpy finite-volume codes converge at their orders and
conserve the total; PyClaw's Fortran and Python Riemann solvers agree and converge faster than MUSCL."""
from __future__ import annotations

import numpy as np
import pytest

from fem.baselines import numpy_fv, pyclaw_mc
from fem.core import analytic
from fem.model import paper_cell
from fem.open_cell import diagnostics
from fem.reports import convergence

needs_pyclaw = pytest.mark.skipif(not pyclaw_mc.available(), reason="clawpack is not installed (./dev install-pyclaw)")


# -- the baselines ---------------------------------------------------------------------
def _ladder_errors(solve, method, ladder, **kw):
    cell = paper_cell()
    t1 = analytic.events(cell)["t1"]
    R_exact = analytic.reference(cell)[0]
    errors = []
    for n in ladder:
        r = solve(cell, n, [t1], method, **kw)
        ex = diagnostics.exact_cell_averages(r.edges, lambda x: R_exact(x, t1), analytic.kinks(cell, t1))
        e, norm, _ = diagnostics.average_errors(r.edges, r.R[0], ex)
        errors.append(e / norm)
    return errors


def test_numpy_baselines_converge_at_their_orders():
    ladder = (100, 200, 400, 800)
    godunov = _ladder_errors(numpy_fv.solve, "numpy-godunov", ladder)
    muscl = _ladder_errors(numpy_fv.solve, "numpy-muscl", ladder)
    p_god = -convergence.fit_slope(ladder, godunov)
    p_muscl = -convergence.fit_slope(ladder, muscl)
    assert 0.9 < p_god < 1.1                            # measured 0.97-1.0
    assert p_muscl > 1.2                                # measured 1.3 (limited at the kinks)
    assert all(m < g for m, g in zip(muscl, godunov))


def test_numpy_baseline_conserves_the_total():
    """∫(h̃ + R) changes only by the outflow: the fluxes are conservative by construction."""
    cell = paper_cell()
    fv = numpy_fv.FiniteVolume(cell, 200, muscl=True)
    h = cell.eta * 0.5 * (fv.edges[1:] + fv.edges[:-1])
    R = np.zeros(200)
    total0, outflow, dt = (h + R).sum() * fv.dx, 0.0, 0.05
    for _ in range(400):
        dh, dR, q = fv.rhs(h, R)
        h1, R1 = h + dt * dh, R + dt * dR
        dh1, dR1, q1 = fv.rhs(h1, R1)
        h, R = 0.5 * (h + h1 + dt * dh1), 0.5 * (R + R1 + dt * dR1)
        outflow += 0.5 * dt * (q + q1)
    assert abs((h + R).sum() * fv.dx + outflow - total0) < 1e-11 * total0


@needs_pyclaw
def test_pyclaw_baseline_fortran_equals_python_and_converges():
    ladder = (100, 200, 400, 800)
    fortran = _ladder_errors(pyclaw_mc.solve, "pyclaw-mc", ladder, kernel="fortran")
    python = _ladder_errors(pyclaw_mc.solve, "pyclaw-mc", ladder[:2], kernel="python")
    assert np.allclose(fortran[:2], python, rtol=1e-10)     # the same Riemann solver, twice
    assert -convergence.fit_slope(ladder, fortran) > 1.4    # measured 1.54 (MC limiter)
    muscl = _ladder_errors(numpy_fv.solve, "numpy-muscl", ladder)
    assert all(p < m for p, m in zip(fortran, muscl))
