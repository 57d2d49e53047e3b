"""The XDMF output is faithful to DG fields (DOLFINx 0.5.2's own writer averages them)."""
import numpy as np
import pytest
from dolfinx import fem as dfem
from dolfinx import io as dio
from dolfinx.mesh import create_interval
from mpi4py import MPI

from fem.fields import read_fields
from fem.run import run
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


def test_dolfinx_native_writer_would_average(tmp_path):
    """Why the discontinuous output mesh: DOLFINx 0.5.2 writes a DG1 field with one value per
    mesh vertex, so each jump between two cells is lost (one side's value survives)."""
    import h5py

    mesh = create_interval(MPI.COMM_SELF, 4, [0.0, 4.0])
    V = dfem.FunctionSpace(mesh, ("DG", 1))
    u = dfem.Function(V)
    xd = V.tabulate_dof_coordinates()[:, 0]
    for c in range(4):                      # piecewise constant 0, 1, 2, 3 with jumps
        dofs = V.dofmap.cell_dofs(c)
        u.x.array[dofs] = np.floor(xd[dofs].mean())
    with dio.XDMFFile(MPI.COMM_SELF, str(tmp_path / "native.xdmf"), "w") as f:
        f.write_mesh(mesh)
        f.write_function(u, 0.0)
    with h5py.File(tmp_path / "native.h5") as h5:
        values = np.asarray(h5["/Function/f/0"])[:, 0]
        xs = np.asarray(h5["/Mesh/mesh/geometry"])[:, 0]
    assert len(u.x.array) == 8 and len(values) == len(xs) == 5
    interior = (xs > 0) & (xs < 4)
    # at interior vertex k the field takes k-1 (left cell) and k (right cell); the file keeps one
    k = np.round(xs[interior])
    assert np.all((values[interior] == k) | (values[interior] == k - 1))
