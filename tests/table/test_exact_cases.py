"""2-D heaps (fem.table.run, fem.table.scheme) against exact cases: the open cell on a strip at any angle and
the cone against its radial reduction with the DG-P0 layer (the finite volume, the default, has its own
in tests/table/test_finite_volume.py), the open-table equilibria with the default layer; balance and
positivity in every run.

Small tables, so that the whole file runs in about a minute; docs/2d.md gives the larger runs.
"""
from __future__ import annotations

import numpy as np
import pytest

from fem.table import exact as exact2d, radial

def _strip(angle: float, cell: float = 1.25, degree: int = 0):
    return exact2d.strip_scene(angle, cell, degree, layer="dg")


def _check_balance_and_sign(result):
    s = result.summary
    assert abs(s["mass_balance"]) <= 1e-10
    assert s["table"]["min_R_rel"] >= -1e-12


def strip_errors(sc):
    return exact2d.strip_errors(sc)


@pytest.fixture(scope="module")
def strips():
    return {angle: strip_errors(_strip(angle)) for angle in (0.0, 30.0, 45.0)}


@pytest.mark.slow
def test_strip_is_the_open_cell_at_every_angle(strips):
    """R and h match fem.core.analytic at t1 and t2 to 2% (cell 1.25 d, unstructured), at 0°, 30°, 45°."""
    for angle, (result, err) in strips.items():
        _check_balance_and_sign(result)
        assert np.all(err[:, 0] <= 0.02), (angle, err)
        assert np.all(err[:, 1] <= 0.02), (angle, err)


def test_strip_has_no_orientation_bias(strips):
    errs = np.array([err[:, 0] for _, err in strips.values()])
    assert np.all(errs.max(axis=0) <= 1.5 * errs.min(axis=0))


@pytest.mark.slow
def test_strip_rate():
    """The fitted order of R's error at t1 over three cell sizes (30°)."""
    sizes = [2.5, 1.77, 1.25]
    errors = []
    for cell in sizes:
        sc = _strip(30.0, cell)
        result, err = strip_errors(sc)
        _check_balance_and_sign(result)
        errors.append(err[0, 0])
    slope = np.polyfit(np.log(sizes), np.log(errors), 1)[0]
    assert slope >= 0.7, (errors, slope)          # first order, with a shock and two kinks: 0.77


def cone_errors(cell: float, degree: int = 0):
    return exact2d.cone_errors(exact2d.cone_scene(cell, degree, layer="dg"))


def test_radial_reference_converged():
    """The radial reference on 2000 annuli agrees with 4000 to 0.1% (so it can judge 2%)."""
    sc = exact2d.cone_scene()
    ev = sc.events(40.0)
    times = [0.5 * ev["t1"], ev["t1"], ev["t2"], ev["t2"] + 0.25 * (ev["t_end"] - ev["t2"])]
    a = radial.cone(sc.table_model(), 40.0, times, cells=2000)
    b = radial.cone(sc.table_model(), 40.0, times, cells=4000)
    r = np.linspace(0, 40.0, 4001)[:-1] + 0.005
    for k in range(len(times)):
        diff = np.sum(np.abs(a.at(k, r) - b.at(k, r)) * r) / np.sum(np.abs(b.at(k, r)) * r)
        assert diff < 1e-3
    # the reference conserves: outflow ∫ 2πL Q dt + ∫ 2πr R dr = ∫∫ source
    assert np.all(a.outflow_rate >= 0)


@pytest.mark.slow
def test_cone_converges_to_the_radial_reduction():
    """The cone on an open disc against the radial reduction: balance and sign in every run; h (the
    peak stays sharp) within 2% and converging at first order; R closer to the reference at every
    output time on the finest mesh than on the coarsest; the excess mass of R (the systematic part
    of its error) falling at first order; the outflow rate at the end within 10% of the reference.

    R itself is 1.5–4.3% off at cell 1.5 d on this 40 d disc (DG-P0): the exchange E(|∇h| − θ_n)
    amplifies any error of |∇h| by θ_max/η = 6, and the late, thin layer is smeared by the first-order
    transport (docs/2d.md, "What is not done yet")."""
    sizes = [3.0, 2.0, 1.5]
    errs, ehs, excess = [], [], []
    for cell in sizes:
        r, ref, e, eh = exact2d.cone_errors(exact2d.cone_scene(cell, layer="dg"))
        _check_balance_and_sign(r)
        assert eh <= 0.02, eh
        errs.append(e)
        ehs.append(eh)
        surf = r.surface
        c = surf.X[surf.cells_h].mean(axis=1)
        rc = np.hypot(c[:, 0], c[:, 1])
        k = 2                                                     # t2
        R = surf.cell_means(r.frames["R"][k])
        exact = ref.at(k, rc)
        excess.append(abs(np.sum(surf.areas_cell * (R - exact))) / np.sum(surf.areas_cell * exact))
    errs = np.array(errs)
    assert np.all(errs[-1] < errs[0]), errs
    assert np.polyfit(np.log(sizes), np.log(ehs), 1)[0] >= 0.8, ehs
    assert np.polyfit(np.log(sizes), np.log(excess), 1)[0] >= 0.6, excess
    t = np.asarray(r.outflow_t)
    q = np.asarray(r.outflow_q)[:, 0]
    rate = np.gradient(q, t)
    ref_rate = np.interp(t[-1], ref.outflow_t, ref.outflow_rate)
    assert abs(rate[-5:].mean() - ref_rate) <= 0.1 * ref_rate


@pytest.fixture(scope="module")
def poured():
    return heap_run(exact2d.poured_scene(cell=1.0))


@pytest.fixture(scope="module")
def rain():
    return heap_run(exact2d.rain_scene())


@pytest.mark.slow
def test_poured_disc_reaches_the_open_table_equilibrium(poured):
    """Grains poured at the centre of an empty open disc (interpolated exchange, 20 d, cell 1 d):
    the heap grows to h = θ_n (L − r) (within 2% outside the source and its first two cells) and
    the outflow over the rim equals the input to 1e-3; balance and sign throughout.  Q(R) = F/(2πr)
    holds to 6.0% on this small table (7% asserted; on 2 d cells 8.5%, where DG-P0 gives 6.1%:
    the triangle means scatter by 10% about an unbiased mean, the imprint of the heap's direction;
    docs/2d.md)."""
    r = poured
    _check_balance_and_sign(r)
    eq = exact2d.poured_equilibrium(r, source_radius=4.0)
    assert eq["rel_l1_h"] <= 0.02, eq
    assert abs(eq["outflow_over_F_minus_1"]) <= 1e-3, eq
    assert eq["rel_l1_Q"] <= 0.07, eq
    # the frame before is not yet at equilibrium: the test sees the approach, not a frozen state
    assert r.frames["h"][0].max() < r.frames["h"][1].max()


@pytest.mark.slow
def test_square_under_rain_keeps_its_diagonal_ridges(rain):
    """The open square [−20, 20]² under rain f₀ = 0.2 from an empty table (interpolated exchange,
    cell 2 d): the heap becomes the pyramid h = θ_n δ (measured 3.8e-4 rel. L1; exact on the faces),
    and at the vertices within half a cell of the diagonals the error stays below a fifth of a
    cell's rise θ_n Δ (measured 0.07 against 0.2): the ridges neither smear nor move.  The outflow
    equals the input to 1e-3.  Q(R) = f₀ (max − min of |x|, |y|) away from the ridges holds to 3.2%
    here (5% asserted; DG-P0 gives 6.2%)."""
    r = rain
    _check_balance_and_sign(r)
    eq = exact2d.rain_equilibrium(r)
    assert eq["ridge_vertices"] > 20
    assert eq["max_h_error_on_ridges"] <= 0.2 * 0.5 * 2.0, eq
    assert eq["rel_l1_h"] <= 0.02, eq
    assert abs(eq["outflow_over_input_minus_1"]) <= 1e-3, eq
    assert eq["rel_l1_Q"] <= 0.05, eq


@pytest.mark.slow
@pytest.mark.parametrize("case", ["poured", "rain"])
def test_equilibria_are_well_balanced(case, request):
    """Continued from its equilibrium for t = L/(Γd) (L = 20 d), each open table stays there: h and R
    change by ≤ 1e-6 relative (measured 2e-9 and 1e-8 poured, 3e-8 and 1.6e-7 under rain).  No drift,
    no oscillation (the finite volume's smooth limiter settles), and no erosion grows out of the
    R = 0 parts."""
    r = request.getfixturevalue(case)
    drift = exact2d.equilibrium_drift(r, duration=20.0)
    assert drift["steps"] >= 20, drift
    assert drift["drift_h"] <= 1e-6 and drift["drift_R"] <= 1e-6, drift


def test_exact_equilibrium_moves_once_by_the_discretisation_error(poured):
    """Started at the exact h = θ_n (L − r), Q(R) = F(r)/(2πr), the poured disc moves to the scheme's
    own equilibrium (the P1 interpolant of a cone is not one), where the run from an empty table
    ended: after t = L/(Γd) the distance to it has fallen by more than 5 for h and R (measured
    11 and 16).  That distance, the discretisation error of the equilibrium, is within 2% for h
    (measured 0.26%)."""
    sc, surf = poured.scene, poured.surface
    h0, R0 = exact2d.poured_exact_state(surf, sc, source_radius=4.0)
    from fem.table import stepper as table_stepper

    st = table_stepper.TableStepper(surf, h0, R0, sc.scheme.step_fraction)
    st.advance_to(20.0)
    h, R, _ = st.state
    h_eq, R_eq = poured.frames["h"][-1], surf.cell_means(poured.frames["R"][-1])
    start_h = exact2d.rel_l1(surf.lumped, h0, h_eq)
    start_R = exact2d.rel_l1(surf.areas_cell, surf.cell_means(R0), R_eq)
    end_h = exact2d.rel_l1(surf.lumped, h, h_eq)
    end_R = exact2d.rel_l1(surf.areas_cell, surf.cell_means(R), R_eq)
    assert end_h <= 0.2 * start_h and end_R <= 0.2 * start_R, (start_h, end_h, start_R, end_R)
    assert 1e-5 < start_h <= 0.02, start_h


def heap_run(sc):
    from fem.table import run as table_run

    return table_run.run(sc)


@pytest.mark.slow
@pytest.mark.mpi
def test_the_large_cone_runs_to_t_end_on_two_ranks_in_its_reduced_form(tmp_path):
    """runs/cone_large.toml (L = 300 d; in full 1.6·10⁵ triangles, docs/performance.md) at cells of 25 d
    on two ranks: to t_end, with its progress lines, conservative, non-negative, and pouring over
    the rim (its accuracy is the cone's, tested above on smaller tables)."""
    import shutil

    from conftest import run_cli, summary

    if shutil.which("mpirun") is None:
        pytest.skip("no mpirun")
    p = run_cli("run", "runs/cone_large.toml", "--set", "table.cell_size=25", "--out", tmp_path / "out", ranks=2)
    assert p.returncode == 0, p.stderr[-2000:]
    s = summary(tmp_path / "out")
    assert s["complete"] and s["ranks"] == 2 and s["t_reached"] == pytest.approx(s["table"]["times"][-1], rel=1e-12)
    assert len(s["table"]["times"]) == 6 and s["table"]["triangles"] > 500
    assert abs(s["mass_balance"]) <= 1e-10 and s["table"]["min_R_rel"] >= -1e-12
    assert "progress 100.0%" in p.stderr and p.stderr.count("progress ") >= 10
    assert s["table"]["outflow"]["rim"] > 0.0


@pytest.mark.parametrize("assembler", ["fused", "dolfinx"])
def test_dg_p1_under_rain_balances_mass(assembler):
    """Rain on the open L-shape over its equilibrium heap, DG-P1 (30 d cells, to t = 40): the poured
    mass is the mass gained plus the outflow to 1e-10.  Each side's outflow is the transport's own
    boundary term; the functional Q(R) max(s·n, 0) ds alone, at its lower estimated quadrature degree,
    left 2.8e-9 here (2e-8 at equilibrium on 20 d cells)."""
    from pathlib import Path

    from fem.table import scene as table_scene

    root = Path(__file__).resolve().parents[2]
    sc = table_scene.load(root / "runs" / "rain_lshape.toml",
                          ["table.cell_size=30", "output.times=[40.0]", 'scheme.layer="dg"', "scheme.degree=1",
                           'heap.h0="theta_n * delta"', f'scheme.assembler="{assembler}"'])
    result = heap_run(sc)
    _check_balance_and_sign(result)
    table = result.summary["table"]
    assert table["poured"] > 0 and sum(table["outflow"].values()) > 0
