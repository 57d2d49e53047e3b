"""The interpolated model over the whole avalanche: the exact edge, converged late frames,
the resolution checks and the seed keys.

With no inflow and E(0) = 0, R ≡ 0 above x_e(t) = L − Γd·t, and h̃ no longer changes
once the edge has passed (fem/dead_zone.py).  These are exact properties of the
equations, so they are tested on the delivered scene at every output time.
"""
import dataclasses

import numpy as np
import pytest

from fem.open_cell import resolution, scene
from fem.core.errors import SceneError
from fem import run
from conftest import REPO, run_cli, summary

SCENE = REPO / "runs" / "interpolated.toml"


@pytest.fixture(scope="module")
def delivered():
    """runs/interpolated.toml exactly as delivered: 1000 cells, every output time to t_end."""
    return run(scene.load(SCENE))


def _frames_above(r, k, x_min):
    """Node coordinates and values of R and h̃ of the cells entirely above x_min, frame k."""
    keep = r.vertex_x[:, 0] >= x_min
    return r.node_x[keep], r.frames["R"][k][keep], r.frames["h_tilde"][k][keep]


@pytest.mark.slow
def test_exact_edge_at_every_output_time(delivered):
    """R ≤ 1e-6 R_max for x > L − Γd·t + δ, at every output time before the edge leaves
    (t < L/(Γd)), with δ = one cell (1 d; the issue's bar is 10 d)."""
    r, L, v0 = delivered, 1000.0, 1.0
    R_max = r.summary["open_cell"]["measured"]["R_max"]
    h = float(np.max(np.diff(r.vertex_x, axis=1)))
    checked = 0
    for k, t in enumerate(r.times):
        xe = L - v0 * t
        if xe <= 0:
            continue
        x, R, _ = _frames_above(r, k, xe)
        # beyond one cell above the edge, R is exactly zero
        above = r.node_x > xe + h
        assert np.all(r.frames["R"][k][above] <= 1e-6 * R_max), (t, r.frames["R"][k][above].max())
        assert np.all(R == 0.0), (t, R.max())
        # and just below it there is a rolling layer: the edge is where the layer ends
        below = (r.node_x < xe) & (r.node_x > xe - 20 * h)
        assert r.frames["R"][k][below].max() > 1e-3 * R_max, t
        checked += 1
    assert checked >= 8
    edge = r.summary["open_cell"]["resolution"]["edge"]
    assert max(e["offset"] for e in edge) <= h


def test_static_profile_frozen_once_the_edge_has_passed(delivered):
    """Between two output times, h̃ above the earlier edge is unchanged (bitwise: a dead cell's
    rates are exact zeros)."""
    r, L = delivered, 1000.0
    pairs = 0
    for k in range(len(r.times) - 1):
        xe = L - r.times[k]
        if xe <= 0:
            break
        _, _, h_then = _frames_above(r, k, xe)
        _, _, h_now = _frames_above(r, k + 1, xe)
        assert h_then.size and np.array_equal(h_then, h_now), (r.times[k], np.abs(h_then - h_now).max())
        pairs += 1
    assert pairs >= 7


def test_delivered_scene_balance_positivity_and_verdict(delivered):
    s = delivered.summary
    m = s["open_cell"]["measured"]
    assert abs(s["mass_balance"]) <= 1e-10
    assert m["R_min"] >= -1e-12 * m["R_max"]
    assert s["open_cell"]["dead_zone"]["x0"] == 1000.0 and s["open_cell"]["dead_zone"]["moved_mass"] > 0
    res = s["open_cell"]["resolution"]
    assert res["verdict"] == "resolved", res
    assert max(res["companion_difference"].values()) <= 0.01


WINDOW = ("0.25*t1", "0.5*t1", "t1", "t_exit")


def _window_run(cells, dead_zone=True):
    sc = scene.load(SCENE, [f"mesh.cells={cells}", f"scheme.dead_zone={str(dead_zone).lower()}",
                            "output.resolution_check=false"])
    return run(dataclasses.replace(sc, output=dataclasses.replace(sc.output, times=WINDOW)))


def _rel_l1(coarse, fine, name):
    return resolution.relative_l1_per_frame(coarse, fine, name)


@pytest.fixture(scope="module")
def reference_4000():
    return _window_run(4000)


@pytest.mark.slow
def test_delivered_mesh_within_one_percent_of_four_times_finer(reference_4000):
    """The delivered 1000 cells against 4000, every frame of a shortened window (to t_exit):
    relative L1 of R and of h̃ within 1% (measured 2e-4)."""
    r = _window_run(1000)
    for name in ("R", "h_tilde"):
        rel = _rel_l1(r, reference_4000, name)
        assert max(rel) <= 0.01, (name, rel)


def test_self_convergence_rate_with_the_dead_zone(reference_4000):
    """250, 500, 1000 cells against 4000 on the window: the differences fall at a fitted
    rate ≥ 1 (measured about 1.5)."""
    cells = (250, 500, 1000)
    errs = [max(_rel_l1(_window_run(n), reference_4000, "R")) for n in cells]
    assert all(np.diff(errs) < 0), errs
    rate = -np.polyfit(np.log(cells), np.log(errs), 1)[0]
    assert rate >= 1.0, (errs, rate)


def test_under_resolution_is_reported(tmp_path):
    """Without the dead zone the edge lags (a pulled front): 500 cells must not pass in silence."""
    out = tmp_path / "lag"
    proc = run_cli("run", SCENE, "--out", out, "--quiet", "--set", "mesh.cells=500",
                   "--set", "scheme.dead_zone=false", "--set", 'output.times=["t1", "0.5*(t_exit + t2)"]')
    assert proc.returncode == 0, proc.stderr
    res = summary(out)["open_cell"]["resolution"]
    assert res["verdict"] == "under-resolved"
    assert res["cells_needed"] > 4 * 500
    assert max(e["offset"] for e in res["edge"]) > 10.0
    assert "under-resolved interpolated run" in proc.stderr and "cells" in proc.stderr
    assert "under-resolved" in proc.stdout


def test_companion_flags_a_coarse_mesh(tmp_path):
    """With the dead zone but on 60 cells and ξ' = 0.3, the every-other-vertex run differs by more
    than 1%: the run warns and asks for more cells."""
    r = run(scene.load(SCENE, ["mesh.cells=60", "model.xi_prime=0.3", 'output.times=["t1", "t2"]']))
    res = r.summary["open_cell"]["resolution"]
    assert res["verdict"] == "under-resolved"
    assert max(res["companion_difference"].values()) > 0.01 and res["cells_needed"] > 60


def test_coarsen_keeps_both_ends():
    x = np.linspace(0, 1, 8)
    assert resolution.coarsen(x).tolist() == [x[0], x[2], x[4], x[6], x[7]]
    assert resolution.coarsen(np.linspace(0, 1, 5)).tolist() == [0.0, 0.5, 1.0]


# -- the seed keys: an inflow layer and an initial R0(x) ---------------------------------

def test_inflow_layer_mass_balance_and_no_dead_zone():
    """R(L, t) = R_in > 0 feeds Q(R_in) per unit time: the balance includes it; no dead zone."""
    sc = scene.load(SCENE, ["mesh.cells=200", "cell.R_in=0.5", 'output.times=["t1", "t2"]',
                            "output.resolution_check=false"])
    r = run(sc)
    assert r.summary["open_cell"]["dead_zone"] is None
    assert abs(r.summary["mass_balance"]) <= 1e-10
    top = r.frames["R"][-1][np.argmax(r.vertex_x[:, 1])]
    assert top.max() > 0.4                       # the inflow value at x = L (weak, upwind)


def test_supg_inflow_layer_is_strong():
    sc = scene.load(SCENE, ["mesh.cells=100", 'scheme.family="supg"', 'scheme.ts="cn"', "scheme.dead_zone=false",
                            "cell.R_in=0.5", 'output.times=["0.25*t1"]', "output.resolution_check=false"])
    r = run(sc)
    assert r.frames["R"][0][np.argmax(r.vertex_x[:, 1]), -1] == pytest.approx(0.5, abs=1e-12)


def test_localized_trigger_starts_its_own_edge():
    """R0 = a triangle 10 d high on 900 ≤ x ≤ 960: the dead zone starts at its top cell, and
    above x_e = x0 − Γd t the layer is exactly zero while below it the avalanche runs."""
    sc = scene.load(SCENE, ["mesh.cells=500", 'cell.R0="10*max(0, 1 - abs(x - 930)/30)"',
                            'output.times=["0.5*t1", "t1"]', "output.resolution_check=false"])
    r = run(sc)
    dz = r.summary["open_cell"]["dead_zone"]
    assert dz["x0"] == pytest.approx(960.0)              # the top vertex of the highest seeded cell
    for k, t in enumerate(r.times):
        xe = dz["x0"] - t
        assert np.all(r.frames["R"][k][r.vertex_x[:, 0] >= xe] == 0.0)
        assert r.frames["R"][k][r.vertex_x[:, 1] < xe].max() > 1.0
    assert abs(r.summary["mass_balance"]) <= 1e-10
    # the trigger's leading shock runs into R = 0: with the positive upwind trace no stage
    # undershoot flows into the empty cells ahead (before it: up to 50 negative means a step)
    assert r.summary["open_cell"]["measured"]["negative_mean_cells"] == 0


def test_R0_expression_values():
    c = scene.CellSpec(L=100.0, R0="max(0, 2 - abs(x - 50)/10) + 0*L")
    f = c.R0_function()
    assert f(np.array([0.0, 50.0, 55.0])).tolist() == [0.0, 2.0, 1.5]
    assert scene.CellSpec(R0=3.0).R0_function()(np.zeros(4)).tolist() == [3.0] * 4
    assert scene.CellSpec(R0="2.5").R0_function()(np.zeros(3)).tolist() == [2.5] * 3
    with pytest.raises(SceneError, match="not allowed"):
        scene.CellSpec(R0="x.real").R0_function()


@pytest.mark.slow
def test_restart_keeps_the_dead_zone(tmp_path):
    """A checkpoint taken before the edge has crossed most cells, continued past it, equals the
    uninterrupted run bitwise (explicit DG), with the same mass moved by the dead zone."""
    args = ["--quiet", "--set", "mesh.cells=300", "--set", "output.resolution_check=false"]
    full = run_cli("run", SCENE, *args, "--set", 'output.times=["0.5*t1", "t1", "t2"]', "--out", tmp_path / "full")
    half = run_cli("run", SCENE, *args, "--set", 'output.times=["0.5*t1", "t1"]', "--out", tmp_path / "half")
    assert full.returncode == 0 and half.returncode == 0, full.stderr + half.stderr
    rest = run_cli("run", SCENE, *args, "--set", 'output.times=["0.5*t1", "t1", "t2"]', "--out", tmp_path / "rest",
                   "--restart", tmp_path / "half")
    assert rest.returncode == 0, rest.stderr
    from fem.core.fields import read_fields

    a, b = read_fields(tmp_path / "full"), read_fields(tmp_path / "rest")
    for name in ("R", "h_tilde"):
        for u, v in zip(a[name], b[name]):
            assert np.array_equal(u, v), name
    sa, sb = summary(tmp_path / "full"), summary(tmp_path / "rest")
    assert sa["steps"] == sb["steps"]
    assert sa["open_cell"]["dead_zone"] == sb["open_cell"]["dead_zone"]
    assert sa["mass_balance"] == sb["mass_balance"]


def test_graded_mesh_keeps_balance_positivity_and_the_edge():
    """A mesh graded by 10 (small cells at both ends): mass to 1e-10, R ≥ −1e-12 R_max, and R = 0
    in every cell above the edge."""
    r = run(scene.load(SCENE, ["mesh.cells=300", "mesh.grading=10.0", 'mesh.refine_at="both"',
                               'output.times=["0.5*t1", "t_exit", "t2"]', "output.resolution_check=false"]))
    m = r.summary["open_cell"]["measured"]
    assert abs(r.summary["mass_balance"]) <= 1e-10 and m["R_min"] >= -1e-12 * m["R_max"]
    for k, t in enumerate(r.times):
        assert np.all(r.frames["R"][k][r.vertex_x[:, 0] >= 1000.0 - t] == 0.0)
