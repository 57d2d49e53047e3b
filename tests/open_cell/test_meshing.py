"""Graded meshes from the scene and mesh files from meshes/ (read with meshio)."""
import numpy as np
import pytest

from fem import SceneError
from fem.open_cell.meshing import graded_vertices, read_vertices
from conftest import OPEN_CELL, REPO, run_cli, summary


@pytest.mark.parametrize("where", ["top", "bottom", "both"])
def test_graded_vertices(where):
    x = graded_vertices(1000.0, 200, 100.0, where)
    h = np.diff(x)
    assert len(x) == 201 and x[0] == 0.0 and x[-1] == pytest.approx(1000.0, rel=1e-15)
    assert np.all(h > 0)
    assert h.max() / h.min() == pytest.approx(100.0, rel=1e-9)
    small = {"top": h[-1], "bottom": h[0], "both": min(h[0], h[-1])}[where]
    assert small == pytest.approx(h.min())


def test_mesh_files_match_their_generator():
    for name, where in (("graded_top_400", "top"), ("graded_both_400", "both")):
        x = read_vertices(REPO / "meshes" / f"{name}.msh", 1000.0)
        assert np.allclose(x, graded_vertices(1000.0, 400, 10.0, where), rtol=0, atol=1e-10)


def test_mesh_file_must_span_the_cell():
    with pytest.raises(SceneError, match="spans"):
        read_vertices(REPO / "meshes" / "graded_top_400.msh", 500.0)


@pytest.mark.slow
def test_open_cell_on_a_graded_mesh_file(tmp_path):
    out = tmp_path / "graded"
    proc = run_cli("run", OPEN_CELL, "--out", out, "--quiet", "--set", 'mesh.file="../meshes/graded_top_400.msh"',
                   "--set", 'output.times=["0.5*t1", "t1", "t_exit", "t2", "t2 + 0.2*(t_end - t2)"]')
    assert proc.returncode == 0, proc.stderr
    s = summary(out)
    assert s["open_cell"]["cells"] == 400
    assert max(e["rel_l1_R"] for e in s["open_cell"]["errors"]) <= 0.01
    assert abs(s["mass_balance"]) <= 1e-10
    assert s["open_cell"]["measured"]["cfl_max"] <= 1.1 * s["open_cell"]["cfl"]      # Δt follows the smallest cell
