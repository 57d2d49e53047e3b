"""The model family: constant and power-law velocity, the interpolated exchange.

Constant and power-law velocity are checked against the exact integration of the
characteristics (relative L1 of R ≤ 1% at every output time, the core's measure);
the interpolated model, which has no closed form, by its mass balance, its
positivity, its self-convergence under refinement and its limit ξ' → 0.
"""
import dataclasses

import numpy as np
import pytest

from fem import model
from fem.core import analytic
from fem.open_cell import diagnostics, scene
from fem import run
from conftest import REPO, run_cli, summary

RUNS = REPO / "runs"


def cell_with(velocity, exchange=None, eta=0.1, L=1000.0):
    return model.OpenCell(model.Model(velocity, exchange or model.SaturatedExchange(3.0), eta), L)


def test_power_law_with_alpha_one_is_the_linear_profile():
    lin, pw = model.LinearVelocity(1.5, 0.7), model.PowerLawVelocity(1.5, 0.7, 1.0)
    R = np.linspace(0, 30, 7)
    assert np.allclose(pw.flux(R), lin.flux(R), rtol=1e-14) and np.allclose(pw.speed(R), lin.speed(R), rtol=1e-14)
    closed = analytic.events(cell_with(lin))
    ch = analytic.Characteristics(cell_with(pw)).events()
    for k in closed:
        assert ch[k] == pytest.approx(closed[k], rel=1e-12)


def test_power_law_with_alpha_zero_is_a_constant_velocity():
    pw, c = model.PowerLawVelocity(1.0, 2.0, 0.0), model.ConstantVelocity(2.0)
    R = np.linspace(0, 30, 7)
    assert np.allclose(pw.flux(R), c.flux(R)) and np.allclose(pw.speed(R), c.speed(R))


@pytest.mark.slow
def test_constant_velocity_peak_and_triangle_against_the_characteristics():
    for v0, vuh, eta, L in ((3.0, 3.0, 0.1, 1000.0), (1.0, 3.0, 0.2, 500.0), (5.0, 0.5, 0.05, 200.0)):
        cell = cell_with(model.ConstantVelocity(v0), model.SaturatedExchange(vuh), eta, L)
        ev, ch = analytic.constant_velocity_events(cell), analytic.Characteristics(cell)
        assert ev["R_max"] == pytest.approx(eta * L * vuh / (v0 + vuh), rel=1e-15)
        for k, v in ch.events().items():
            assert ev[k] == pytest.approx(v, rel=1e-10, abs=1e-10)
        t = np.linspace(0, 1.1 * ev["t_end"], 301)
        assert np.max(np.abs(analytic.constant_velocity_outflow(cell, t) - ch.outflow(t))) <= 1e-10 * v0 * ev["R_max"]
        # the crest is the largest R anywhere, at any time
        x = np.linspace(0, L, 201)
        top = max(float(ch.R(x, tt).max()) for tt in np.linspace(0, ev["t_end"], 40))
        assert top <= ev["R_max"] * (1 + 1e-12)


@pytest.mark.slow
def test_characteristics_crest_is_the_maximum_for_the_power_law():
    cell = cell_with(model.PowerLawVelocity(1.0, 1.0, 1.5))
    ev, ch = analytic.events(cell), analytic.Characteristics(cell)
    x = np.linspace(0, cell.L, 401)
    top = max(float(ch.R(x, t).max()) for t in np.linspace(0.5 * ev["t1"], ev["t_exit"], 30))
    assert top <= ev["R_max"] * (1 + 1e-12) and top >= 0.999 * ev["R_max"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["constant_velocity", "power_law"])
def test_delivered_scene_matches_the_characteristics(name, tmp_path):
    out = tmp_path / name
    proc = run_cli("run", RUNS / f"{name}.toml", "--out", out, "--quiet")
    assert proc.returncode == 0, proc.stderr
    s = summary(out)
    assert {"I", "II", "III"} <= {e["stage"] for e in s["open_cell"]["errors"]}
    for e in s["open_cell"]["errors"]:
        assert e["rel_l1_R"] <= 0.01 and e["rel_l1_h_tilde"] <= 0.01, e
    assert abs(s["open_cell"]["measured"]["R_max"] - s["open_cell"]["analytic"]["R_max"]) <= 0.01 * s["open_cell"]["analytic"]["R_max"]
    assert abs(s["mass_balance"]) <= 1e-10


def _interpolated(cells, times, xi_prime=3.0, exchange="interpolated"):
    base = scene.load(RUNS / "interpolated.toml")
    m = dataclasses.replace(base.model, xi_prime=xi_prime, exchange=exchange)
    return dataclasses.replace(base, model=m, mesh=dataclasses.replace(base.mesh, cells=cells),
                               output=dataclasses.replace(base.output, times=tuple(times), resolution_check=False))


@pytest.mark.slow
def test_interpolated_scene_mass_positivity(tmp_path):
    out = tmp_path / "interp"
    proc = run_cli("run", RUNS / "interpolated.toml", "--out", out, "--quiet",
                   "--set", 'output.times=["t1", "t_exit", "t2"]')
    assert proc.returncode == 0, proc.stderr
    s = summary(out)
    assert "analytic" not in s and s["open_cell"]["errors"] == []
    assert abs(s["mass_balance"]) <= 1e-10
    assert s["open_cell"]["measured"]["R_min"] >= -1e-12            # the stated bound: round-off of the limiter
    assert "no exact solution" in proc.stdout


@pytest.mark.slow
def test_interpolated_self_convergence():
    """Differences between successive meshes (250 … 2000 cells) at t1 shrink at a fitted rate.

    The solution has a front where R drops to 0 (the characteristic from (L, 0));
    measured rate 1.3–1.7.  Floor 1.0.
    """
    xs = (np.arange(20000) + 0.5) * 1000.0 / 20000
    sol = {}
    for n in (250, 500, 1000, 2000):
        r = run(_interpolated(n, ["t1"]))
        sol[n] = diagnostics.sample(r.vertex_x, r.node_x, r.frames["R"][0], xs)
    ns = sorted(sol)
    diffs = [np.mean(np.abs(sol[a] - sol[b])) / np.mean(np.abs(sol[b])) for a, b in zip(ns, ns[1:])]
    assert all(np.diff(diffs) < 0), diffs
    rate = -np.polyfit(np.log(ns[:-1]), np.log(diffs), 1)[0]
    assert rate >= 1.0, (diffs, rate)


def test_interpolated_tends_to_saturated_below_the_edge_as_xi_prime_vanishes():
    """At fixed v_uh, E = v_uh R/(R + ξ') → v_uh wherever R > 0: below the exact edge
    x_e = L − Γd·t the difference from the saturated run falls with ξ'.

    Above the edge the limit does not hold, for any ξ' > 0: there the interpolated R is
    exactly 0 (E(0) = 0), while the saturated exchange erodes at R = 0 too (the paper's
    convention, ERRATA 5), and that material then flows down across the edge.  So the
    comparison is made at 0.5 t₁, on x < x_e (measured rate 0.69; 0.59 over the whole cell).
    """
    sat = run(_interpolated(500, ["0.5*t1"], exchange="saturated"))
    xe = 1000.0 - sat.times[0]
    xs = (np.arange(20000) + 0.5) * 0.05
    xs = xs[xs < xe]
    ref = diagnostics.sample(sat.vertex_x, sat.node_x, sat.frames["R"][0], xs)
    xis = (3.0, 1.0, 0.3, 0.1)
    diffs = []
    for xi in xis:
        r = run(_interpolated(500, ["0.5*t1"], xi_prime=xi))
        diffs.append(np.mean(np.abs(diagnostics.sample(r.vertex_x, r.node_x, r.frames["R"][0], xs) - ref))
                     / np.mean(np.abs(ref)))
    assert all(np.diff(diffs) < 0), diffs
    rate = np.polyfit(np.log(xis), np.log(diffs), 1)[0]
    assert rate >= 0.5, (diffs, rate)
