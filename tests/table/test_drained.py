"""The interpolated avalanche on a table (fem.table.drained, fem.table.radial.seeded_cone): a cone seeded with
a layer R0 = 10 d relaxes, its apex drains, and R ≡ 0 where no characteristic from the layer reaches."""
from __future__ import annotations

import numpy as np
import pytest

from fem.table import exact as exact2d
from fem.table import radial
from fem.table import run as table_run
from fem.table import scene as table_scene
from conftest import REPO

SEEDED = REPO / "runs" / "seeded_cone.toml"
TIMES = [10.0, 25.0, 50.0, 75.0]


def _run(cell: float, dead_zone: bool = True):
    sc = table_scene.load(SEEDED, [f"table.cell_size={cell}", f"output.times={TIMES}",
                                   f"scheme.dead_zone={'true' if dead_zone else 'false'}"])
    r = table_run.run(sc)
    s = r.surface
    c = s.X[s.cells_h].mean(axis=1)
    return sc, r, np.hypot(c[:, 0], c[:, 1]), [s.cell_means(R) for R in r.frames["R"]]


@pytest.fixture(scope="module")
def seeded():
    return {(cell, dz): _run(cell, dz) for cell, dz in ((5.0, True), (5.0, False), (2.5, True))}


@pytest.fixture(scope="module")
def reference():
    sc = table_scene.load(SEEDED)
    return radial.seeded_cone(sc.table_model(), 100.0, TIMES, 10.0, cells=4000)


def test_the_drained_apex_is_exactly_empty(seeded):
    """In r < v(0) t − 3 cells, R ≤ 1e-6 of its largest value at every output time, on 5 d and 2.5 d
    cells; without the drained set, the smeared trailing edge leaves ≥ 10% there on 5 d cells from t = 50."""
    for (cell, dz), (sc, r, rc, frames) in seeded.items():
        s = r.summary
        assert abs(s["mass_balance"]) <= 1e-10 and s["table"]["min_R_rel"] >= -1e-12
        inside = [float(np.max(R[rc < t - 3 * cell], initial=0.0) / R.max()) for t, R in zip(TIMES, frames)]
        if dz:
            assert s["table"]["drained_set"] and s["table"]["drained_mass_moved"] > 0
            assert max(inside) <= 1e-6, (cell, inside)
        else:
            assert not s["table"]["drained_set"]
            assert min(inside[2:]) >= 0.1, inside


def test_the_heap_stays_frozen_where_the_layer_has_drained(seeded):
    """Exactly, a drained vertex keeps its height (R ≡ 0 and E(0) = 0 there): h at the vertices drained by an
    output time equals h there at every later output time, to the round-off of the SSP stages' convex
    combinations (1e-13 of the heap's height; measured 1.4e-14 d; TableScheme.freeze). Without the freeze
    the drained vertices beside the triangles the trailing edge crosses go on eroding, by up to 0.17 d."""
    for (cell, dz), (sc, r, rc, frames) in seeded.items():
        if not dz:
            continue
        hs = r.frames["h"]
        top = float(np.max(hs[0]))
        assert sorted(r.drained_at) == list(range(len(hs)))
        for k, drained in r.drained_at.items():
            assert k == 0 or drained.sum() > 10, (cell, k)
            for later in hs[k + 1:]:
                assert np.max(np.abs(later[drained] - hs[k][drained]), initial=0.0) <= 1e-13 * top, (cell, k)


def test_the_cone_approaches_the_radial_reduction(seeded, reference):
    """Against the interpolated model's radial reduction: within 1% at t = 10 and 3% at t = 25 on 5 d cells,
    within 13% at t = 75 on 2.5 d, closer on 2.5 d at every output time; the drained set makes the late
    frames closer."""
    errs = {}
    for key, (sc, r, rc, frames) in seeded.items():
        a = r.surface.areas_cell
        errs[key] = np.array([np.sum(a * np.abs(R - reference.at(k, rc))) / np.sum(a * reference.at(k, rc))
                              for k, R in enumerate(frames)])
    assert errs[(5.0, True)][0] <= 0.01 and errs[(5.0, True)][1] <= 0.03, errs
    assert errs[(2.5, True)][3] <= 0.13, errs            # t = 75 (measured 12.1%; 23.4% with the heap not frozen)
    assert np.all(errs[(2.5, True)] < errs[(5.0, True)]), errs
    assert np.all(errs[(5.0, True)][2:] < errs[(5.0, False)][2:]), errs


def test_the_radial_reduction_is_converged_and_is_the_saturated_reference():
    """The coupled radial reduction (the heap solved with the layer): 2000 and 4000 annuli agree to 0.5% up
    to t = 50; with the saturated exchange and no seed it is the reference of fem.table.radial.cone (whose
    heap is the open cell's exact one) to 0.1%; R ≡ 0 inside r = v(0) t."""
    sc = table_scene.load(SEEDED)
    a = radial.seeded_cone(sc.table_model(), 100.0, TIMES[:3], 10.0, cells=2000)
    b = radial.seeded_cone(sc.table_model(), 100.0, TIMES[:3], 10.0, cells=4000)
    r = np.linspace(0, 100.0, 8001)[:-1] + 0.00625
    for k, t in enumerate(TIMES[:3]):
        assert np.sum(np.abs(a.at(k, r) - b.at(k, r)) * r) / np.sum(b.at(k, r) * r) <= 0.005
        assert np.all(b.at(k, r[r < t - 0.025]) == 0.0) and b.at(k, r[r > t + 0.05]).min() > 0
    cone = exact2d.cone_scene()
    ev = cone.events(40.0)
    times = [0.5 * ev["t1"], ev["t1"], ev["t2"], ev["t2"] + 0.25 * (ev["t_end"] - ev["t2"])]
    sat = radial.cone(cone.table_model(), 40.0, times, cells=4000)
    coupled = radial.seeded_cone(cone.table_model(), 40.0, times, 0.0, cells=4000)
    r = np.linspace(0, 40.0, 8001)[:-1] + 0.0025
    for k in range(len(times)):
        assert np.sum(np.abs(sat.at(k, r) - coupled.at(k, r)) * r) / np.sum(sat.at(k, r) * r) <= 1e-3


def test_a_restart_continues_the_drained_set_bitwise(tmp_path):
    """The drain times and the drained vertices are in the checkpoint: a run restarted at t = 25 gives the
    fields, the outflow record and the summary of the uninterrupted run, bit for bit."""
    from conftest import run_cli
    from test_table_restart import assert_same_fields

    cell = ["--set", "table.cell_size=5", "--quiet"]
    full = run_cli("run", SEEDED, *cell, "--set", "output.times=[25.0, 60.0]", "--out", tmp_path / "full")
    half = run_cli("run", SEEDED, *cell, "--set", "output.times=[25.0]", "--out", tmp_path / "half")
    assert full.returncode == 0 and half.returncode == 0, full.stderr + half.stderr
    rest = run_cli("run", SEEDED, *cell, "--set", "output.times=[25.0, 60.0]", "--out", tmp_path / "rest",
                   "--restart", tmp_path / "half")
    assert rest.returncode == 0, rest.stderr
    assert_same_fields(tmp_path / "full", tmp_path / "rest")
