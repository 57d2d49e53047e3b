"""The fast paths of the explicit stepper: assembly, strided views, the subnormal flush, the P2 positivity test."""
from __future__ import annotations

import numpy as np
import pytest
import ufl
from mpi4py import MPI

from fem.core import compat, forms
from fem.model import paper_cell


@pytest.mark.parametrize("degree", [0, 1, 2])
def test_fast_assembly_equals_dolfinx(degree):
    from dolfinx.fem.petsc import assemble_vector

    x = np.sort(np.concatenate([[0.0, 1000.0], np.random.default_rng(1).uniform(0, 1000, 37)]))
    mesh = compat.interval_mesh(MPI.COMM_WORLD, x)
    W = compat.mixed_space(mesh, "DG", degree)
    u = compat.function(W)
    form = compat.compile_form(-forms.dg_residual(paper_cell().model, u, None, ufl.TestFunction(W), mesh))
    b = compat.create_vector(form)
    fast = compat.LinearFormAssembler(form, u, b)
    rng = np.random.default_rng(2)
    for _ in range(3):
        u.x.array[:] = rng.uniform(0.0, 20.0, len(u.x.array))
        fast.assemble()
        mine = b.getArray().copy()
        ref = assemble_vector(form)
        ref.ghostUpdate(addv=1, mode=1)   # ADD, REVERSE
        assert np.array_equal(mine, ref.getArray())


def test_fast_assembly_refuses_other_forms():
    mesh = compat.interval_mesh(MPI.COMM_WORLD, np.linspace(0, 1, 5))
    W = compat.mixed_space(mesh, "DG", 1)
    u, v = compat.function(W), compat.function(W)
    w = ufl.TestFunction(W)
    form = compat.compile_form(ufl.inner(u, w) * ufl.dx + ufl.inner(v, w) * ufl.dx)
    with pytest.raises(ValueError, match="only coefficient"):
        compat.LinearFormAssembler(form, u, compat.create_vector(form))


def _stepper(degree=1, cells=40, R0=0.0):
    from fem.open_cell import meshing
    from fem.open_cell.discretisation import Discretisation
    from fem.open_cell.cell_stepper import OpenCellStepper
    from conftest import small_scene

    sc = small_scene(cells=cells, degree=degree, cfl=0.3 if degree == 2 else 0.5)
    mesh = compat.interval_mesh(MPI.COMM_WORLD, meshing.scene_vertices(sc))
    disc = Discretisation(sc.open_cell(), mesh, sc.scheme, {})
    disc.set_initial(R0)
    return disc, OpenCellStepper(disc)


@pytest.mark.parametrize("degree", [0, 1, 2])
def test_strided_integrals_equal_indexed(degree):
    disc, _ = _stepper(degree)
    assert disc._R_block is not None
    a = np.random.default_rng(3).uniform(-1, 5, disc.n_owned)
    fast = disc.local_integrals(a)
    assert np.array_equal(disc.R_values(a).ravel(), a[disc.R_dofs])
    disc._R_block = None
    slow = disc.local_integrals(a)
    assert np.allclose(fast, slow, rtol=1e-14, atol=0)


def test_subnormal_values_are_flushed_and_nothing_else_changes():
    """A state with subnormal entries steps exactly as the same state with zeros there."""
    tiny = np.finfo(float).tiny
    results = []
    for value in (1e-310, 0.0):
        disc, st = _stepper(1)
        st.advance_to(1.0)
        a = st.X.getArray()
        a[disc.h_dofs[-5:]] = value             # h̃ is 0 nowhere yet: these entries are made up
        a[disc.R_dofs[-5:]] = value
        st.advance_to(2.0)
        b = st.X.getArray()
        own = b[: st.n]
        assert not np.any((own != 0) & (np.abs(own) < tiny))
        results.append(b.copy())
    assert np.array_equal(results[0], results[1])
    assert results[0][-1] > 0                    # the outflow entry is kept


def test_p2_positivity_bound_never_skips_a_needed_limit():
    from fem.open_cell.cell_stepper import PositivityLimiter

    disc, st = _stepper(2, cells=30)
    lim = PositivityLimiter(disc)
    assert lim.p2_view is not None
    rng = np.random.default_rng(4)
    skipped = 0
    for trial in range(300):
        a = np.zeros(disc.n_owned)
        R = disc.R_values(a)
        R[:] = rng.uniform(0.0, 1.0, R.shape) + rng.choice([0.0, 0.5], R.shape) * rng.uniform(-1, 1, R.shape)
        if trial % 3 == 0:                             # R ≥ 0 at the nodes, possibly dipping between
            R[:] = np.abs(R)
        elif trial % 3 == 1:                           # smooth and positive
            R[:] = 1.0 + 0.1 * rng.uniform(0.0, 1.0, R.shape)
        bottom = float(R.min())
        if not lim.may_be_negative(a, bottom):
            skipped += 1
            assert lim.apply(a.copy()) == 0            # the full test finds nothing to limit
    assert skipped > 0                                 # the bound does skip work
