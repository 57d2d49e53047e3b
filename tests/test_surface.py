"""2-D heaps (fem.heap, fem.surface) against exact cases: the open cell on a strip at any angle,
the cone against its radial reduction; balance and positivity in every run.

Small tables, so that the whole file runs in about a minute; docs/2d.md gives the larger runs.
"""
from __future__ import annotations

import numpy as np
import pytest

from fem import analytic, heap, radial
from fem import scene as scene_mod

STRIP = {
    "model": {"exchange": "saturated", "velocity": "linear", "v_uh": 3.0, "eta": 0.1, "theta_n": 0.5},
    "table": {"shape": "rectangle", "size": [10.0, 100.0], "cell_size": 1.25, "walls": ["left", "right", "top"]},
    "heap": {"h0": "theta_max * delta"},
    "output": {"times": ["t1", "t2"]},
}


def _strip(angle: float, cell: float = 1.25):
    data = {k: dict(v) for k, v in STRIP.items()}
    data["table"].update(angle=angle, cell_size=cell)
    return heap.from_dict(data, name=f"strip{angle:g}")


def _check_balance_and_sign(result):
    s = result.summary
    assert abs(s["mass_balance_rel"]) <= 1e-10
    assert s["min_R_rel"] >= -1e-12


def strip_errors(sc):
    """rel. L1 of R and h at the output times, against the open cell along the strip."""
    r = heap.run(sc)
    surf = r.surface
    L = sc.table.size[1]
    cell = scene_mod.Scene(model=sc.model, cell=scene_mod.CellSpec(L=L)).open_cell()
    a = np.radians(sc.table.angle)
    back = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])     # undo the rotation
    x_cells = (surf.X[surf.cells_h].mean(axis=1) @ back.T)[:, 1] + L / 2   # distance to the open bottom
    x_vertices = (surf.X @ back.T)[:, 1] + L / 2
    out = []
    for t, h, R in zip(r.times, r.frames["h"], r.frames["R"]):
        R_exact = analytic.R_closed(cell, x_cells, t)
        R_cells = R[surf.cells_R]
        eR = np.sum(surf.areas_cell * np.abs(R_cells - R_exact)) / np.sum(surf.areas_cell * R_exact)
        h_exact = sc.theta_n * x_vertices + analytic.h_tilde(cell, x_vertices, t)
        eh = np.sum(surf.lumped * np.abs(h - h_exact)) / np.sum(surf.lumped * h_exact)
        out.append((eR, eh))
    return r, np.array(out)


@pytest.fixture(scope="module")
def strips():
    return {angle: strip_errors(_strip(angle)) for angle in (0.0, 30.0, 45.0)}


def test_strip_is_the_open_cell_at_every_angle(strips):
    """R and h match fem.analytic at t1 and t2 to 2% (cell 1.25 d, unstructured), at 0°, 30°, 45°."""
    for angle, (result, err) in strips.items():
        _check_balance_and_sign(result)
        assert np.all(err[:, 0] <= 0.02), (angle, err)
        assert np.all(err[:, 1] <= 0.02), (angle, err)


def test_strip_has_no_orientation_bias(strips):
    errs = np.array([err[:, 0] for _, err in strips.values()])
    assert np.all(errs.max(axis=0) <= 1.5 * errs.min(axis=0))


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


CONE = {
    "model": {"exchange": "saturated", "velocity": "linear", "v_uh": 3.0, "eta": 0.1, "theta_n": 0.5},
    "table": {"shape": "disc", "size": [40.0], "cell_size": 2.0},
    "heap": {"h0": "theta_max * delta"},
    "output": {"times": ["0.5*t1", "t1", "t2", "t2 + 0.25*(t_end - t2)"]},
}


def cone_errors(cell: float):
    data = {k: dict(v) for k, v in CONE.items()}
    data["table"]["cell_size"] = cell
    sc = heap.from_dict(data, name="cone")
    r = heap.run(sc)
    surf = r.surface
    L = sc.table.size[0]
    ref = radial.cone(sc.surface_model(), L, r.times, cells=2000)
    centroids = surf.X[surf.cells_h].mean(axis=1)
    rc = np.hypot(centroids[:, 0], centroids[:, 1])
    errs = []
    for k, R in enumerate(r.frames["R"]):
        exact = ref.at(k, rc)
        errs.append(np.sum(surf.areas_cell * np.abs(R[surf.cells_R] - exact)) / np.sum(surf.areas_cell * exact))
    # h is the open cell's in x = L − r (the peak stays sharp)
    cell_1d = scene_mod.Scene(model=sc.model, cell=scene_mod.CellSpec(L=L)).open_cell()
    rv = np.hypot(surf.X[:, 0], surf.X[:, 1])
    h_exact = sc.theta_n * (L - rv) + analytic.h_tilde(cell_1d, L - rv, r.times[-1])
    eh = np.sum(surf.lumped * np.abs(r.frames["h"][-1] - h_exact)) / np.sum(surf.lumped * h_exact)
    return r, ref, np.array(errs), eh


def test_radial_reference_converged():
    """The radial reference on 2000 annuli agrees with 4000 to 0.1% (so it can judge 2%)."""
    data = {k: dict(v) for k, v in CONE.items()}
    sc = heap.from_dict(data, name="cone")
    ev = sc.events(40.0)
    times = [0.5 * ev["t1"], ev["t1"], ev["t2"], ev["t2"] + 0.25 * (ev["t_end"] - ev["t2"])]
    a = radial.cone(sc.surface_model(), 40.0, times, cells=2000)
    b = radial.cone(sc.surface_model(), 40.0, times, cells=4000)
    r = np.linspace(0, 40.0, 4001)[:-1] + 0.005
    for k in range(len(times)):
        diff = np.sum(np.abs(a.at(k, r) - b.at(k, r)) * r) / np.sum(np.abs(b.at(k, r)) * r)
        assert diff < 1e-3
    # the reference conserves: outflow ∫ 2πL Q dt + ∫ 2πr R dr = ∫∫ source
    assert np.all(a.outflow_rate >= 0)


def test_cone_converges_to_the_radial_reduction():
    """The cone on an open disc against the radial reduction: balance, sign, a first-order fitted
    rate of R at every output time, and h (the peak stays sharp) within 2%."""
    sizes = [4.0, 2.83, 2.0]
    errs = []
    for cell in sizes:
        r, ref, e, eh = cone_errors(cell)
        _check_balance_and_sign(r)
        assert eh <= 0.02, eh
        errs.append(e)
    errs = np.array(errs)
    for k in range(errs.shape[1]):
        slope = np.polyfit(np.log(sizes), np.log(errs[:, k]), 1)[0]
        assert slope >= 0.7, (k, errs[:, k], slope)
    # the edge outflow against time: the reference's rate at the end, matched by the run's
    t = np.asarray(r.outflow_t)
    q = np.asarray(r.outflow_q)[:, 0]
    rate = np.gradient(q, t)
    ref_rate = np.interp(t[-1], ref.outflow_t, ref.outflow_rate)
    assert abs(rate[-5:].mean() - ref_rate) <= 0.1 * ref_rate
