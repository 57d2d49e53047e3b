"""Checks of fem.core.analytic: the seed paper's closed forms against an independent
integration of the characteristics, the errata's reference figures, the outflow
peak and global mass conservation.

Run from /work/main:  /usr/bin/python3 -m pytest -q tests/test_analytic.py
"""
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest

from fem.core import analytic as A
from fem.model import paper_cell

TOL = 1e-10     # closed form vs characteristics, absolute, in units of d (d = 1)

PAPER = paper_cell()                                         # v=3, η=0.1, L=1000
OTHER = paper_cell(v_uh=1.0, eta=0.2, L=300.0, d=1.0, gamma=2.0)
NOTE5 = paper_cell(L=10.0)                                   # t_exit > t2 (seed note 5)
CELLS = {"paper": PAPER, "other": OTHER, "note5": NOTE5}


def probe_times(cell):
    """Several times per stage, including the neighbourhoods of every event."""
    e = A.events(cell)
    t1, te, t2, tn = e["t1"], e["t_exit"], e["t2"], e["t_end"]
    eps = 1e-7 * t2
    ts = [0.0, 0.3 * t1, 0.8 * t1, t1 - eps, t1, t1 + eps,
          t2 - eps, t2, t2 + eps, 0.5 * (t1 + t2),
          te - eps, te, te + eps,
          t2 + 0.05 * (tn - t2), t2 + 0.2 * (tn - t2), t2 + 0.6 * (tn - t2),
          tn - eps, tn + 1.0]
    return sorted(ts)


def probe_x(cell, t):
    """A uniform grid plus points on and around every front at time t."""
    L = cell.L
    fronts = [A.x_uh(cell, t), A.x_dh(cell, t)]
    if t > A.events(cell)["t2"]:
        fronts.append(A.x_last(cell, t))
    extra = [f + o for f in fronts for o in (-1e-6 * L, 0.0, 1e-6 * L)]
    x = np.concatenate([np.linspace(0.0, L, 401), extra])
    return np.unique(np.clip(x, 0.0, L))


# --------------------------------------------------------------------------
# Events: errata table
# --------------------------------------------------------------------------
def test_events_match_errata_table():
    e = A.events(PAPER)
    for key, ref, half_ulp in [("t1", 69.3978, 5e-5), ("R_max", 20.8193, 5e-5),
                               ("t_exit", 78.9395, 5e-5), ("t2", 333.333, 5e-4),
                               ("t_end", 1333.333, 5e-4)]:
        assert abs(e[key] - ref) <= half_ulp, (key, e[key], ref)


@pytest.mark.parametrize("name", CELLS)
def test_fronts_are_consistent(name):
    cell = CELLS[name]
    e = A.events(cell)
    t1 = e["t1"]
    assert np.isclose(A.x_dh(cell, t1), A.x_uh(cell, t1), rtol=1e-12)
    assert abs(A.x_dh(cell, e["t_exit"])) < 1e-10 * cell.L
    assert np.isclose(e["R_max"], A.R1_central(cell, t1), rtol=1e-12)
    assert np.isclose(A.x_last(cell, e["t_end"]), 0.0, atol=1e-10 * cell.L)
    assert np.isclose(A.x_dh(cell, 0.0), cell.L, rtol=1e-14)


def test_parameter_sets_cover_both_orderings():
    e = A.events(OTHER)
    assert e["t_exit"] < e["t2"]
    e = A.events(NOTE5)
    assert e["t_exit"] > e["t2"]


def test_stage_labels():
    e = A.events(PAPER)
    assert A.stage(PAPER, 0.0) == "I" and A.stage(PAPER, e["t1"]) == "I"
    assert A.stage(PAPER, e["t1"] * 1.0001) == "II" and A.stage(PAPER, e["t2"]) == "II"
    assert A.stage(PAPER, e["t2"] * 1.0001) == "III" and A.stage(PAPER, e["t_end"]) == "III"
    assert A.stage(PAPER, e["t_end"] * 1.0001) == "after"


def test_h_tilde_solves_the_static_problem():
    cell = PAPER
    x = np.linspace(0.0, cell.L, 101)
    assert np.allclose(A.h_tilde(cell, x, 0.0), cell.eta * x, rtol=0, atol=1e-12)
    t, dt = 50.0, 7.0
    assert A.h_tilde(cell, 0.0, t) == 0.0
    # transported uphill at v_uh, undisturbed ahead of the front
    assert np.allclose(A.h_tilde(cell, x + cell.v_uh * dt, t + dt), A.h_tilde(cell, x, t))
    ahead = x > cell.v_uh * t
    assert np.allclose(A.h_tilde(cell, x, t)[ahead], cell.eta * x[ahead] - cell.eta * cell.v_uh * t)


# --------------------------------------------------------------------------
# Closed forms against the characteristics
# --------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", CELLS)
def test_closed_forms_match_characteristics(name):
    cell = CELLS[name]
    chars = A.Characteristics(cell)
    e = A.events(cell)
    worst = 0.0
    for t in probe_times(cell):
        x = probe_x(cell, t)
        rc = A.R_closed(cell, x, t)
        assert rc.shape == x.shape
        assert np.all(np.isfinite(rc))
        err = np.max(np.abs(rc - chars.R(x, t)))
        worst = max(worst, err)
        assert err < TOL, (name, A.stage(cell, t), t, err)
        if t > e["t_end"]:
            assert np.all(rc == 0.0)
    assert worst < TOL


def _region_masks(cell, x, t):
    """Top, central and bottom regions of Stages I and II."""
    xu, xd = A.x_uh(cell, t), A.x_dh(cell, t)
    if t <= A.events(cell)["t1"]:
        return x > xd, (x >= xu) & (x <= xd), x < xu
    return x > xu, (x >= xd) & (x <= xu), x < xd


@pytest.mark.parametrize("name", ["paper", "other"])
def test_each_region_formula_against_characteristics(name):
    """Each region formula on its own region, with all three regions populated."""
    cell = CELLS[name]
    chars = A.Characteristics(cell)
    e = A.events(cell)
    x = np.linspace(0.0, cell.L, 501)
    for t in (0.5 * e["t1"], 0.5 * (e["t1"] + e["t_exit"])):
        top, cen, bot = _region_masks(cell, x, t)
        assert top.sum() > 3 and cen.sum() > 3 and bot.sum() > 3
        ref = chars.R(x, t)
        central = A.R1_central(cell, t) if t <= e["t1"] else A.R2_central(cell, x, t)[cen]
        assert np.max(np.abs(A.R1_top(cell, x[top]) - ref[top])) < TOL
        assert np.max(np.abs(central - ref[cen])) < TOL
        assert np.max(np.abs(A.R1_bottom(cell, x[bot], t) - ref[bot])) < TOL


def test_printed_a0_is_wrong_by_about_0p4_d():
    cell = PAPER
    e = A.events(cell)
    t = 0.5 * (e["t_exit"] + e["t2"])
    x = np.linspace(0.0, A.x_uh(cell, t), 301)      # the whole central region
    ref = A.Characteristics(cell).R(x, t)
    assert np.max(np.abs(A.R2_central(cell, x, t) - ref)) < TOL
    err = np.max(np.abs(A.R2_central(cell, x, t, printed_a0=True) - ref))
    assert 0.2 * cell.d < err < 0.8 * cell.d, err


# --------------------------------------------------------------------------
# Outflow
# --------------------------------------------------------------------------
@pytest.mark.parametrize("name", CELLS)
def test_outflow_peaks_at_t_exit(name):
    cell = CELLS[name]
    e = A.events(cell)
    t = np.linspace(0.0, 1.05 * e["t_end"], 20001)
    dt = t[1] - t[0]
    q = A.outflow_closed(cell, t)
    assert q.shape == t.shape
    assert abs(t[np.argmax(q)] - e["t_exit"]) <= dt
    q_max = cell.model.flux(e["R_max"])
    assert q.max() <= q_max * (1 + 1e-12)
    assert np.isclose(A.outflow_closed(cell, e["t_exit"]), q_max, rtol=1e-12)
    assert np.isclose(A.Characteristics(cell).outflow(e["t_exit"]), q_max, rtol=1e-12)
    assert np.all(q[t > e["t_end"]] == 0.0)


def test_outflow_closed_matches_characteristics():
    cell = PAPER
    t = np.linspace(0.0, A.events(cell)["t_end"], 301)
    err = np.max(np.abs(A.outflow_closed(cell, t) - A.Characteristics(cell).outflow(t)))
    assert err < TOL * cell.model.flux(A.events(cell)["R_max"])


# --------------------------------------------------------------------------
# Mass conservation
# --------------------------------------------------------------------------
_GX, _GW = np.polynomial.legendre.leggauss(12)


def gauss(f, breaks, pieces=16):
    """Composite Gauss-Legendre of a vectorised f over sorted break points."""
    edges = np.unique(np.concatenate([np.linspace(a, b, pieces + 1)
                                      for a, b in zip(breaks[:-1], breaks[1:]) if b > a]))
    a, b = edges[:-1, None], edges[1:, None]
    nodes = 0.5 * (a + b) + 0.5 * (b - a) * _GX
    return float(np.sum(0.5 * (b - a) * _GW * f(nodes.ravel()).reshape(nodes.shape)))


def mass_budget(cell, t, R, outflow, x_kinks, t_kinks):
    """∫(h̃ + R)dx at t plus ∫₀ᵗ Q(0,s)ds, split at the known kinks."""
    L = cell.L
    xb = np.unique(np.clip([0.0, L, *x_kinks], 0.0, L))
    tb = np.unique(np.clip([0.0, t, *t_kinks], 0.0, t))
    inside = gauss(lambda x: A.h_tilde(cell, x, t) + R(x, t), xb)
    out = gauss(outflow, tb) if t > 0 else 0.0
    return inside + out


@pytest.mark.parametrize("name", ["paper", "note5"])
def test_mass_is_conserved_by_closed_forms(name):
    cell = CELLS[name]
    e = A.events(cell)
    m0 = 0.5 * cell.eta * cell.L ** 2
    t_kinks = [e["t1"], e["t_exit"], e["t2"], e["t_end"]]
    for t in [0.5 * e["t1"], e["t1"], 0.5 * (e["t_exit"] + e["t2"]),
              e["t2"] + 0.05 * (e["t_end"] - e["t2"]), e["t2"] + 0.2 * (e["t_end"] - e["t2"]),
              0.5 * (e["t2"] + e["t_end"]), e["t_end"] + 1.0]:
        x_kinks = [A.x_uh(cell, t), A.x_dh(cell, t), A.x_last(cell, t)]
        m = mass_budget(cell, t, lambda x, s: A.R_closed(cell, x, s),
                        lambda s: A.outflow_closed(cell, s), x_kinks, t_kinks)
        assert abs(m - m0) < 1e-6 * m0, (t, m, m0)


# --------------------------------------------------------------------------
# The characteristics for another velocity law
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class QuadraticVelocity:
    """v(R) = Γd(1 + R/d)², Q = Γd²[(1 + R/d)³ − 1]/3 (test-only law)."""
    gamma: float
    d: float

    def speed(self, R):
        return self.gamma * self.d * (1 + R / self.d) ** 2

    def flux(self, R):
        return self.gamma * self.d ** 2 * ((1 + R / self.d) ** 3 - 1) / 3


def _exit_time(chars, sigma):
    """Time at which the characteristic with origin σ reaches x = 0 (bisection)."""
    lo, hi = 0.0, 1.0
    while chars._state(sigma, hi)[0] > 0:
        hi *= 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if chars._state(sigma, mid)[0] > 0 else (lo, mid)
    return hi


def test_characteristics_conserve_mass_for_another_law():
    law = QuadraticVelocity(gamma=1.0, d=1.0)
    cell = SimpleNamespace(model=law, eta=0.1, v_uh=3.0, L=200.0)
    chars = A.Characteristics(cell)
    m0 = 0.5 * cell.eta * cell.L ** 2
    t2 = cell.L / cell.v_uh
    # kinks ride on the curves from the corner (σ = L) and from (L, t2)
    kink_origins = (cell.L, cell.L + t2)
    t_kinks = [t2] + [_exit_time(chars, s) for s in kink_origins]
    for t in (0.3 * t2, t2, 1.5 * t2, 1.01 * max(t_kinks)):
        x_kinks = [cell.v_uh * t] + [float(chars._state(s, t)[0]) for s in kink_origins
                                     if s <= cell.L + t]
        m = mass_budget(cell, t, chars.R, chars.outflow, x_kinks, t_kinks)
        assert abs(m - m0) < 1e-8 * m0, (t, m, m0)
    x = np.linspace(0.0, cell.L, 11)
    assert np.all(chars.R(x, 0.0) == 0.0)
    assert abs(chars.R(cell.L, 0.4 * t2)) < 1e-12      # boundary condition R(L, t) = 0
