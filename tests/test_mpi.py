"""`mpirun -n 2 fem run` gives the same fields as a serial run: bitwise for explicit DG, to 1e-10
relative for the implicit schemes (MUMPS in parallel, PETSc's LU in serial)."""
import shutil

import numpy as np
import pytest

from fem.core.fields import read_fields
from conftest import OPEN_CELL, run_cli, summary

pytestmark = [pytest.mark.mpi, pytest.mark.skipif(shutil.which("mpirun") is None, reason="no mpirun")]

CASES = {
    "DG-P1 explicit": ["--set", "mesh.cells=300"],
    "DG-P1 explicit, DOLFINx assembler": ["--set", "mesh.cells=300", "--set", 'scheme.assembler="dolfinx"'],
    "DG-P2 explicit": ["--set", "mesh.cells=150", "--set", "scheme.degree=2", "--set", "scheme.cfl=0.3"],
    "SUPG-P1 implicit": ["--set", "mesh.cells=100", "--set", 'scheme.family="supg"', "--set", 'scheme.ts="cn"'],
    "interpolated DG-P1": ["--scene", "interpolated.toml", "--set", "mesh.cells=300"],
}
TIMES = ["--set", 'output.times=["0.5*t1", "t1", "t_exit", "t2", "t2 + 0.2*(t_end - t2)"]']


@pytest.mark.slow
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
    assert abs(s1["mass_balance"] - s2["mass_balance"]) <= 1e-10


# -- 2-D tables ------------------------------------------------------------------------------------
CONE = """
[model]
theta_n = 0.5
eta = 0.1
[table]
shape = "disc"
size = [20.0]
cell_size = {cell}
[heap]
h0 = "theta_max * delta"
{scheme}[output]
times = ["t1", "t2"]
"""
SURFACE_SCENES = {
    "cone, the finite volume (the default), vertex direction": CONE.format(cell=2.0, scheme=""),
    "cone, the fitted Hamiltonian (a one-off gather, a scatter per stage)": CONE.format(
        cell=2.0, scheme='[scheme]\nhamiltonian = "fitted"\n'),
    "cone, DG-P0": CONE.format(cell=2.0, scheme='[scheme]\nlayer = "dg"\n'),
    "cone, DG-P1 with its limiter": CONE.format(cell=2.5, scheme="[scheme]\ndegree = 1\n"),
    "poured, interpolated, a wall, cell direction": """
[model]
exchange = "interpolated"
xi_prime = 3.0
theta_n = 0.5
eta = 0.1
[table]
shape = "rectangle"
size = [20.0, 16.0]
angle = 30.0
cell_size = 2.0
walls = ["left"]
[heap]
h0 = "0.3 * delta"
source = "0.05 * max(0, 4 - r)"
[scheme]
direction = "cell"
[output]
times = ["t1", "t2"]
""",
    "seeded cone, interpolated: the drained set (drain times reduced by a minimum, its layer sent across)": """
[model]
exchange = "interpolated"
xi_prime = 3.0
theta_n = 0.5
eta = 0.1
[table]
shape = "disc"
size = [30.0]
cell_size = 2.0
[heap]
h0 = "theta_max * delta"
R0 = 3.0
[output]
times = [10.0, 20.0]
""",
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(SURFACE_SCENES))
def test_a_2d_table_on_two_ranks_equals_one(case, tmp_path):
    """The same table, steps and fields on two ranks as on one, written in the same canonical order.
    The steepest descent is a max over the ranks (exact); the vertex sums and DOLFINx's facet
    assembly add in another order, so R agrees to round-off (about 1e-15), not bitwise."""
    import h5py

    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(SURFACE_SCENES[case])
    runs = {}
    for ranks in (None, 2):
        out = tmp_path / f"ranks{ranks or 1}"
        proc = run_cli("run", scene_file, "--quiet", "--out", out, ranks=ranks)
        assert proc.returncode == 0, proc.stderr
        runs[ranks or 1] = out
    s1, s2 = summary(runs[1]), summary(runs[2])
    assert (s1["ranks"], s2["ranks"]) == (1, 2)
    assert (s1["steps"], s1["table"]["triangles"], s1["table"]["vertices"]) == (s2["steps"], s2["table"]["triangles"], s2["table"]["vertices"])
    for out in runs.values():                    # the XDMF declares the triangles, not the R dofs
        xml = (out / "fields.xdmf").read_text()
        assert f'NumberOfElements="{s1["table"]["triangles"]}"' in xml and f'Dimensions="{s1["table"]["vertices"]} 3"' in xml
    with h5py.File(runs[1] / "fields.h5") as a, h5py.File(runs[2] / "fields.h5") as b:
        assert np.array_equal(a["mesh/geometry"][()], b["mesh/geometry"][()])
        assert np.array_equal(a["mesh/topology"][()], b["mesh/topology"][()])
        frames = sorted(k for k in a if k.startswith("frame"))
        assert frames == sorted(k for k in b if k.startswith("frame")) and len(frames) == 2
        for k in frames:
            for name in ("h", "R", "slope", "flux"):
                u, v = a[k][name][()], b[k][name][()]
                scale = max(float(np.max(np.abs(u))), 1e-300)
                assert np.max(np.abs(u - v)) <= 1e-12 * scale, (k, name, np.max(np.abs(u - v)) / scale)
    total = sum(abs(q) for q in s1["table"]["outflow"].values())     # a side may let out round-off only
    for side, q in s1["table"]["outflow"].items():
        assert abs(q - s2["table"]["outflow"][side]) <= 1e-12 * max(total, 1e-300)
    assert abs(s2["mass_balance"]) <= 1e-10 and s2["table"]["min_R"] >= 0.0
    if "drained set" in case:
        assert s1["table"]["drained_set"] and s2["table"]["drained_set"] and s2["table"]["drained_mass_moved"] > 0


@pytest.mark.slow
def test_the_tests_two_rank_server_runs_as_a_fresh_mpirun(tmp_path, monkeypatch):
    """The 2-rank runs of these tests go to one long-lived `mpirun -n 2` server (tests/conftest.py,
    TwoRanks): after other jobs it gives what a new `mpirun -n 2 python -m fem` gives, the same
    exit status, the same output lines (but the wall times), the same steps, and the printed numbers
    and the fields to round-off (DOLFINx 0.5.2 may partition the same table differently from one run
    to the next), and an error
    as one line from rank 0.  The job's environment reaches the server's ranks: without the mesh
    cache both runs mesh the table and say so."""
    import h5py

    monkeypatch.setenv("FEM_MESH_CACHE", "off")

    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(SURFACE_SCENES["cone, the finite volume (the default), vertex direction"])
    runs = {}
    for fresh in (False, True):
        out = tmp_path / ("fresh" if fresh else "server")
        runs[fresh] = (run_cli("run", scene_file, "--out", out, ranks=2, fresh=fresh), out)
    def untimed(line: str) -> str:                 # a progress line ends with its elapsed time
        return line.rsplit(" ", 2)[0] if line.startswith("progress") else line

    def fems(proc) -> list[str]:                    # fem's lines, not mpirun's own (OpenMPI may warn on stderr)
        err = [ln for ln in proc.stderr.splitlines() if ln.startswith(("INFO ", "WARNING ", "ERROR ", "fem:", "progress"))]
        return [untimed(ln) for ln in proc.stdout.splitlines() + err
                if ln.strip() and not ln.startswith(("wall time", "compilation", "outputs in"))]

    def same(a: str, b: str) -> bool:              # numbers to round-off (the partition may differ)
        ta, tb = a.split(), b.split()
        if len(ta) != len(tb):
            return False
        for x, y in zip(ta, tb):
            if x != y:
                try:
                    fx, fy = float(x), float(y)
                except ValueError:
                    return False
                if abs(fx - fy) > 1e-9 * max(abs(fx), abs(fy)) + 1e-12:
                    return False
        return True

    lines = {fresh: fems(proc) for fresh, (proc, _) in runs.items()}
    assert runs[False][0].returncode == runs[True][0].returncode == 0, runs[False][0].stderr + runs[True][0].stderr
    assert len(lines[False]) == len(lines[True]) and all(map(same, lines[False], lines[True])), lines
    (_, a_out), (_, b_out) = runs[False], runs[True]
    assert summary(a_out)["steps"] == summary(b_out)["steps"] and summary(a_out)["ranks"] == 2
    with h5py.File(a_out / "fields.h5") as a, h5py.File(b_out / "fields.h5") as b:
        frames = sorted(k for k in a if k.startswith("frame"))
        assert frames == sorted(k for k in b if k.startswith("frame")) and frames
        for k in frames:
            for name in ("h", "R"):
                u, v = a[k][name][()], b[k][name][()]
                assert np.max(np.abs(u - v)) <= 1e-12 * float(np.max(np.abs(u))), (k, name)
    bad = tmp_path / "bad.toml"
    bad.write_text(SURFACE_SCENES["cone, the finite volume (the default), vertex direction"].replace(
        'shape = "disc"', 'shape = "hexagon"'))
    errors = {}
    for fresh in (False, True):
        proc = run_cli("run", bad, "--out", tmp_path / f"bad{fresh}", ranks=2, fresh=fresh)
        errors[fresh] = (proc.returncode, [ln for ln in proc.stderr.splitlines() if ln.startswith("fem: error:")])
    assert errors[False] == errors[True] and errors[False][0] == 2 and len(errors[False][1]) == 1, errors
