"""The fast linear-form assembler (fem.compat.LinearFormAssembler) equals DOLFINx's own."""
from __future__ import annotations

import numpy as np
import pytest
import ufl
from mpi4py import MPI

from fem import compat, forms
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
