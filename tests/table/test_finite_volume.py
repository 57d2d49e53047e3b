"""The finite-volume layer of a table (fem.table.finite_volume: MUSCL on the triangles, midpoint fluxes,
each triangle's own stable step, SSP rks2 with 10 stages) against the exact cases: the open cell on a
strip at any angle with its fitted order, the cone against its radial reduction with its fitted order;
balance and positivity in every run; the steps and the stage evaluations it saves."""
from __future__ import annotations

import numpy as np
import pytest

from fem.core.errors import SceneError
from fem.table import exact as exact2d
from fem.table import scene as table_scene


def _check_balance_and_sign(result):
    s = result.summary
    assert abs(s["mass_balance"]) <= 1e-10
    assert s["table"]["min_R_rel"] >= -1e-12


@pytest.fixture(scope="module")
def strips():
    return {angle: exact2d.strip_errors(exact2d.strip_scene(angle, 2.5, layer="fv")) for angle in (0.0, 30.0, 45.0)}


def test_strip_is_the_open_cell_at_every_angle(strips):
    """R within 1% of the open cell at t1 and t2 and h within 0.1%, on 2.5 d cells, at 0°, 30° and 45°;
    the angles within 1.5× of each other."""
    for angle, (result, err) in strips.items():
        _check_balance_and_sign(result)
        assert np.all(err[:, 0] <= 0.01), (angle, err)
        assert np.all(err[:, 1] <= 0.001), (angle, err)
    errs = np.array([err[:, 0] for _, err in strips.values()])
    assert np.all(errs.max(axis=0) <= 1.5 * errs.min(axis=0)), errs


def test_each_triangle_s_step_and_the_ten_stage_method_save_steps(strips):
    """Fewer than a third of DG-P0's steps to t2 on the same mesh; every step costs one evaluation per
    stage (the bound's evaluation is reused by the next step's first stage), counted in the summary."""
    result, _ = strips[30.0]
    dg, _ = exact2d.strip_errors(exact2d.strip_scene(30.0, 2.5, layer="dg"))
    t = result.summary["table"]
    assert result.summary["steps"] * 3 <= dg.summary["steps"], (result.summary["steps"], dg.summary["steps"])
    evaluations = t["stage_evaluations"] / t["triangles"]
    assert evaluations == int(evaluations)
    assert 10 * result.summary["steps"] <= evaluations <= 10 * result.summary["steps"] + 2 * len(result.times) + 2
    assert dg.summary["table"]["stage_evaluations"] == 4 * dg.summary["steps"] * t["triangles"]


@pytest.mark.slow
def test_strip_order():
    """The fitted order of R's error at t1 on the 30° strip over cells of 2.5, 1.77 and 1.25 d: about 1
    (a shock and two kinks), where DG-P0's is 0.77."""
    sizes = [2.5, 1.77, 1.25]
    errors = []
    for cell in sizes:
        result, err = exact2d.strip_errors(exact2d.strip_scene(30.0, cell, layer="fv"))
        _check_balance_and_sign(result)
        errors.append(err[0, 0])
    slope = np.polyfit(np.log(sizes), np.log(errors), 1)[0]
    assert slope >= 0.9, (errors, slope)


@pytest.mark.slow
def test_cone_converges_to_the_radial_reduction():
    """The cone of radius 40 d: balance and sign in every run, R's error falling at every output time,
    its fitted order at t1 ≥ 0.95 over cells of 3, 2.1 and 1.5 d, h within 1%."""
    sizes = [40 / 13, 40 / 19, 40 / 27]
    errs = []
    for cell in sizes:
        r, ref, e, eh = exact2d.cone_errors(exact2d.cone_scene(cell, layer="fv"))
        _check_balance_and_sign(r)
        assert eh <= 0.01, eh
        errs.append(e)
    errs = np.array(errs)
    assert np.all(np.diff(errs, axis=0) < 0), errs
    slope = np.polyfit(np.log(sizes), np.log(errs[:, 1]), 1)[0]
    assert slope >= 0.95, (errs[:, 1], slope)


def test_the_finite_volume_keys_are_checked():
    base = {"heap": {"h0": "theta_max * delta"}, "table": {"shape": "disc", "size": [10.0]},
            "output": {"times": ["t1"]}}
    assert table_scene.from_dict({**base, "scheme": {"layer": "fv"}}).scheme.layer == "fv"
    with pytest.raises(SceneError, match="scheme.degree must be 0"):
        table_scene.from_dict({**base, "scheme": {"layer": "fv", "degree": 1}})
    with pytest.raises(SceneError, match="scheme.layer"):
        table_scene.from_dict({**base, "scheme": {"layer": "muscl"}})
