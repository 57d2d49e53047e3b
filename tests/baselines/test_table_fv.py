"""The Cartesian finite-volume baseline of the tables (fem/baselines/table_fv.py): its ghost cells, and its
own convergence on the 30° strip, the cone and the aligned strip, with its balance exact and R ≥ 0."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import CONE
from fem.baselines import table_fv
from fem.reports import convergence as convergence2d
from fem.table import exact as exact2d
from fem.table import scene as table_scene

def test_ghost_cells_mirror_a_plane_exactly(strip_ref):
    """At the open bottom, −h of the mirror image continues the plane θ δ through h = 0; at the walls
    (where it is parallel to the plane's gradient) +h does; a constant R is kept."""
    sc = strip_ref.scene
    s = table_fv.Solver(sc, 100.0 / 57)
    X, Y = s.grid.centres()
    P = np.stack([X.ravel(), Y.ravel()], axis=1)
    plane = (0.7 * ((P @ strip_ref.back.T)[:, 1] + 50.0)).reshape(X.shape)    # 0.7 × signed distance to the bottom
    h = np.where(s.on, plane, 0.0)
    R = np.where(s.on, 2.5, 0.0)
    s.fill(h, R)
    g = tuple(s.grid.ghosts.T)
    local = np.stack([X[g], Y[g]], axis=1) @ strip_ref.back.T
    # away from the top wall (across which the plane's gradient is not parallel) and from beyond the
    # bottom corners (where a ghost takes the kind of one side)
    plain = (local[:, 1] < 40.0) & ((np.abs(local[:, 0]) <= 5.0) | (local[:, 1] >= -50.0))
    assert plain.sum() > 100 and len(g[0]) > 150
    assert np.max(np.abs(h[g][plain] - plane[g][plain])) < 1e-11
    assert np.max(np.abs(R[g] - 2.5)) < 1e-12


@pytest.fixture(scope="module")
def strip_fv(strip_ref):
    return {cells: table_fv.solve(strip_ref.scene, 100.0 / cells, strip_ref.times) for cells in (40, 80, 160)}


def test_the_cartesian_baseline_converges_on_the_strip(strip_ref, strip_fv):
    """Its own convergence against the exact open cell at 30° (measured 1.21e-2, 7.19e-3, 3.97e-3 at
    t₁: a fitted order 0.80), with its balance exact and R ≥ 0."""
    errs = []
    for cells, r in strip_fv.items():
        P = np.stack([r.x, r.y], axis=1)
        errs.append(convergence2d.rel_l1(1.0, r.R[0], strip_ref.R(P, 0)))
        assert abs(r.mass + r.outflow - r.mass0) / r.mass0 < 1e-12
        assert min(R.min() for R in r.R) >= -1e-12 * max(R.max() for R in r.R)
        assert r.steps_at[0] > 0 and r.wall_at[0] > 0
    order = -np.polyfit(np.log([40, 80, 160]), np.log(errs), 1)[0]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 6e-3
    assert order > 0.6, (errs, order)


def test_the_cartesian_baseline_converges_on_the_cone():
    """Against the radial reduction at t₁ (measured 2.13%, 0.78%, 0.29% at cells of 2, 1, 0.5 d: a
    fitted order 1.4). Without the sub-cell fix beside the open rim it stopped at 1.7%."""
    ref = convergence2d.TableReference(table_scene.load(CONE))
    errs = []
    for cells in (20, 40, 80):
        r = table_fv.solve(ref.scene, 40.0 / cells, ref.times[:ref.i1 + 1])
        P = np.stack([r.x, r.y], axis=1)
        errs.append(convergence2d.rel_l1(1.0, r.R[ref.i1], ref.R(P, ref.i1)))
        assert abs(r.mass + r.outflow - r.mass0) / r.mass0 < 1e-12
    order = -np.polyfit(np.log([20, 40, 80]), np.log(errs), 1)[0]
    assert errs[2] < 5e-3 and order > 1.0, (errs, order)


def test_the_cartesian_baseline_on_the_aligned_strip():
    """At 0° the grid is aligned: h converges at first order or better (measured 6.1e-4, 2.5e-4,
    1.05e-4 at cells of 2.5, 1.25, 0.625 d) and R within 0.4% at 1.25 d."""
    sc = exact2d.strip_scene(angle=0.0)
    ref = convergence2d.TableReference(sc)
    eh = []
    for cells in (40, 80):
        r = table_fv.solve(sc, 100.0 / cells, ref.times[:1])
        P = np.stack([r.x, r.y], axis=1)
        eh.append(convergence2d.rel_l1(1.0, r.h[0], ref.h(P, 0)))
        eR = convergence2d.rel_l1(1.0, r.R[0], ref.R(P, 0))
    assert eh[1] < 0.55 * eh[0] and eR < 4e-3, (eh, eR)
