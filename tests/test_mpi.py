"""`mpirun -n 2 fem run` gives the same fields as a serial run: bitwise for explicit DG, to 1e-10
relative for the implicit schemes (MUMPS in parallel, PETSc's LU in serial)."""
import shutil

import numpy as np
import pytest

from fem.fields import read_fields
from conftest import OPEN_CELL, run_cli, summary

pytestmark = [pytest.mark.mpi, pytest.mark.skipif(shutil.which("mpirun") is None, reason="no mpirun")]

CASES = {
    "DG-P1 explicit": ["--set", "mesh.cells=300"],
    "DG-P1 explicit, DOLFINx assembler": ["--set", "mesh.cells=300", "--set", 'scheme.assembler="dolfinx"'],
    "DG-P2 explicit": ["--set", "mesh.cells=150", "--set", "scheme.degree=2", "--set", "scheme.cfl=0.3"],
    "SUPG-P1 implicit": ["--set", "mesh.cells=200", "--set", 'scheme.family="supg"', "--set", 'scheme.ts="cn"'],
    "interpolated DG-P1": ["--scene", "interpolated.toml", "--set", "mesh.cells=300"],
}
TIMES = ["--set", 'output.times=["0.5*t1", "t1", "t_exit", "t2", "t2 + 0.2*(t_end - t2)"]']


@pytest.mark.parametrize("case", list(CASES))
def test_serial_equals_two_ranks(case, tmp_path):
    extra = list(CASES[case])
    scene_file = OPEN_CELL
    if extra[:1] == ["--scene"]:
        scene_file, extra = OPEN_CELL.with_name(extra[1]), extra[2:]
    args = ["run", scene_file, "--quiet", *extra, *TIMES]
    serial = run_cli(*args, "--out", tmp_path / "serial")
    assert serial.returncode == 0, serial.stderr
    parallel = run_cli(*args, "--out", tmp_path / "parallel", ranks=2)
    assert parallel.returncode == 0, parallel.stderr
    s1, s2 = summary(tmp_path / "serial"), summary(tmp_path / "parallel")
    assert (s1["ranks"], s2["ranks"]) == (1, 2)
    assert s1["steps"] == s2["steps"]
    a, b = read_fields(tmp_path / "serial"), read_fields(tmp_path / "parallel")
    assert np.array_equal(a["x"], b["x"])
    assert a["times"] == b["times"]
    bitwise = "explicit" in case or "interpolated" in case        # explicit DG, SSP-RK3
    for name in ("R", "h_tilde"):
        scale = max(np.max(np.abs(u)) for u in a[name])   # the field's size over the run
        for u, v in zip(a[name], b[name]):
            if bitwise:
                assert np.array_equal(u, v), (name, np.max(np.abs(u - v)))
            else:
                assert np.max(np.abs(u - v)) <= 1e-10 * scale, (name, np.max(np.abs(u - v)), scale)
    assert abs(s1["measured"]["mass_balance"] - s2["measured"]["mass_balance"]) <= 1e-10
