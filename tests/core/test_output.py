"""The XDMF output is faithful to DG fields (DOLFINx's own writer is not: 0.5.2 keeps one
value per vertex, 0.9 refuses a DG field)."""
import numpy as np
import pytest
from dolfinx import io as dio
from mpi4py import MPI

from fem.core import compat
from fem.core.fields import read_fields
from fem import run
from conftest import small_scene


@pytest.mark.parametrize("degree", [0, 1, 2])
def test_written_fields_are_the_dg_nodal_values(degree, tmp_out):
    r = run(small_scene(cells=60, degree=degree, cfl=0.3, times=("0.5*t1", "t1")), out=tmp_out)
    data = read_fields(tmp_out)
    assert data["times"] == pytest.approx(r.times, rel=1e-15)
    k = max(degree, 1)
    assert data["x"].shape == (60 * k, 2)
    for name in ("R", "h_tilde"):
        for frame, written in zip(r.frames[name], data[name]):
            if degree == 0:
                expected = np.repeat(frame, 2, axis=1)
            else:
                expected = np.stack([frame[:, :-1], frame[:, 1:]], axis=2).reshape(-1, 2)
            assert np.allclose(written, expected, rtol=1e-13, atol=1e-13 * np.abs(expected).max())
    # the output keeps the jumps between cells: left and right values at interior vertices differ
    R = data["R"][-1]
    jumps = np.abs(R[1:, 0] - R[:-1, 1])
    assert jumps.max() > 1e-6


def test_dolfinx_native_writer_is_not_faithful(tmp_path):
    """Why the discontinuous output mesh: DOLFINx's XDMF writer cannot keep a DG1 field.
    DOLFINx 0.5.2 writes one value per mesh vertex, so each jump between two cells is lost
    (one side's value survives); DOLFINx 0.9 refuses the field (its dof layout is not the
    mesh's)."""
    import h5py

    mesh = compat.uniform_interval_mesh(MPI.COMM_SELF, 4, 4.0)
    V = compat.scalar_space(mesh, "DG", 1)
    u = compat.function(V, "f")
    xd = compat.dof_x(V)
    for c in range(4):                      # piecewise constant 0, 1, 2, 3 with jumps
        dofs = V.dofmap.cell_dofs(c)
        u.x.array[dofs] = np.floor(xd[dofs].mean())
    try:
        with dio.XDMFFile(MPI.COMM_SELF, str(tmp_path / "native.xdmf"), "w") as f:
            f.write_mesh(mesh)
            f.write_function(u, 0.0)
    except RuntimeError as exc:             # DOLFINx 0.9
        assert "dof layouts do not match" in str(exc)
        return
    with h5py.File(tmp_path / "native.h5") as h5:
        values = np.asarray(h5["/Function/f/0"])[:, 0]
        xs = np.asarray(h5["/Mesh/mesh/geometry"])[:, 0]
    assert len(u.x.array) == 8 and len(values) == len(xs) == 5
    interior = (xs > 0) & (xs < 4)
    # at interior vertex k the field takes k-1 (left cell) and k (right cell); the file keeps one
    k = np.round(xs[interior])
    assert np.all((values[interior] == k) | (values[interior] == k - 1))
