"""The command line as a user meets it: bad input gets one line, exit 2, no traceback, and
nothing is lost; PETSc options reach the solvers; `fem view` renders a run."""
import math

import numpy as np
import pytest

from fem import SolverError
from conftest import OPEN_CELL, REPO, run_cli, small_scene, summary
from in_process import run_fem

QUICK = ["--set", "mesh.cells=50", "--set", 'output.times=["0.25*t1"]', "--quiet"]


def write(tmp_path, text, name="scene.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def scene_text(**sections) -> str:
    base = {"model": "", "cell": "L = 1000.0", "mesh": "cells = 50", "scheme": "",
            "output": 'times = ["0.25*t1"]'}
    base.update(sections)
    return "\n".join(f"[{k}]\n{v}" for k, v in base.items())


BAD_SCENES = {
    "malformed TOML": "[model\nd = 1",
    "empty file": "",
    "unknown section": scene_text() + "\n[extra]\na = 1",
    "unknown key": scene_text(model="dd = 1.0"),
    "wrong type": scene_text(mesh='cells = "many"'),
    "fractional cells": scene_text(mesh="cells = 10.5"),
    "zero cells": scene_text(mesh="cells = 0"),
    "nan": scene_text(model="eta = nan"),
    "inf": scene_text(cell="L = inf"),
    "L <= 0": scene_text(cell="L = -5.0"),
    "d <= 0": scene_text(model="d = 0.0"),
    "gamma <= 0": scene_text(model="gamma = -1.0"),
    "v_uh <= 0": scene_text(model="v_uh = 0.0"),
    "eta <= 0": scene_text(model="eta = 0.0"),
    "eta >= pi/2": scene_text(model="eta = 1.6"),
    "degree 0 with SUPG": scene_text(scheme='family = "supg"\ndegree = 0\nts = "cn"'),
    "unknown scheme": scene_text(scheme='family = "fv"'),
    "unknown model": scene_text(model='velocity = "cubic"'),
    "unknown TS type": scene_text(scheme='ts = "magic"'),
    "explicit SUPG": scene_text(scheme='family = "supg"\nts = "ssp"'),
    "explicit CFL over its limit": scene_text(scheme="degree = 2\ncfl = 0.5"),
    "times unsorted": scene_text(output='times = ["t1", "0.5*t1"]'),
    "times negative": scene_text(output="times = [-1.0]"),
    "unknown name in a time": scene_text(output='times = ["t3"]'),
    "bad time expression": scene_text(output='times = ["t1 +"]'),
    "interpolated without a seed layer": scene_text(model='exchange = "interpolated"\nxi_prime = 3.0'),
    "negative inflow layer": scene_text(cell="L = 1000.0\nR_in = -1.0"),
    "R0 expression with bad syntax": scene_text(cell='L = 1000.0\nR0 = "10*(x"'),
    "R0 expression with an unknown name": scene_text(cell='L = 1000.0\nR0 = "10*y"'),
    "R0 expression calling what it may not": scene_text(cell='L = 1000.0\nR0 = "__import__(\'os\')"'),
    "R0 expression negative somewhere": scene_text(cell='L = 1000.0\nR0 = "x - 500"'),
    "R0 expression not finite": scene_text(cell='L = 1000.0\nR0 = "1/(x - 500)"'),
    "R0 expression overflowing": scene_text(cell='L = 1000.0\nR0 = "10.0**400"'),
    "R0 of the wrong type": scene_text(cell="L = 1000.0\nR0 = true"),
    "R0 singular at a mesh node the check grid misses": scene_text(
        cell='L = 1000.0\nR0 = "abs(1/(x - 500.125))"', mesh="cells = 8000"),
    "interpolated seed that is zero everywhere": scene_text(model='exchange = "interpolated"\nxi_prime = 3.0',
                                                            cell='L = 1000.0\nR0 = "0*x"'),
    "the dead zone with SUPG": scene_text(model='exchange = "interpolated"\nxi_prime = 3.0',
                                          cell="L = 1000.0\nR0 = 10.0", scheme='family = "supg"\nts = "cn"'),
    "a key the model does not use": scene_text(model="v0 = 2.0"),
    "negative power-law exponent": scene_text(model='velocity = "power"\nalpha = -1.0'),
    "an overflowing power law": scene_text(model='velocity = "power"\nd = 0.01\nalpha = 200.0'),
    "an overflowing output time": scene_text(output='times = ["1%s"]' % ("0" * 400)),
    "a grading that makes empty cells": scene_text(mesh="cells = 2\ngrading = 1e17"),
    "too many cells": scene_text(mesh="cells = 1099511627776"),
    "missing mesh file": scene_text(mesh='file = "nowhere.msh"'),
    "corrupt mesh file": scene_text(mesh='file = "corrupt.msh"'),
    # found by the fuzzer (tests/helpers/fuzzing.py): a run that would never end, a cell naming no vertex
    "an output time beyond the step budget": scene_text(output='times = ["1e300"]'),
    "a mesh file whose cells name no vertex": scene_text(mesh='file = "bad_cells.xdmf"'),
}


@pytest.mark.parametrize("case", list(BAD_SCENES))
def test_bad_scene(case, tmp_path):
    (tmp_path / "corrupt.msh").write_text("$MeshFormat\nthis is not a mesh\n")
    if "name no vertex" in case:
        import meshio

        x = np.linspace(0.0, 1000.0, 9)
        cells = np.stack([np.arange(8), np.arange(1, 9)], axis=1)
        cells[2] = [2, 40]
        meshio.write(tmp_path / "bad_cells.xdmf", meshio.Mesh(np.stack([x, 0 * x], axis=1), [("line", cells)]))
    path = write(tmp_path, BAD_SCENES[case])
    out = tmp_path / "out"
    proc = run_fem("run", path, "--out", out, "--quiet", cwd=REPO)   # in this process: 50 cases, no start-ups
    assert proc.returncode == 2, (case, proc.stdout, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("fem: error:"), (case, proc.stderr)
    assert "Traceback" not in proc.stderr
    assert not out.exists()
    assert not list(tmp_path.glob(".out.tmp-*"))


def test_missing_scene_path(tmp_path):
    proc = run_cli("run", tmp_path / "nope.toml")
    assert proc.returncode == 2 and "does not exist" in proc.stderr and "Traceback" not in proc.stderr


def test_bad_set_syntax(tmp_path):
    proc = run_cli("run", OPEN_CELL, "--set", "cells=5", "--out", tmp_path / "o")
    assert proc.returncode == 2 and "section.key=value" in proc.stderr


def test_existing_output_is_kept_unless_overwrite(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "precious.txt").write_text("keep me")
    proc = run_cli("run", OPEN_CELL, "--out", out, *QUICK)
    assert proc.returncode == 2 and "--overwrite" in proc.stderr
    assert (out / "precious.txt").read_text() == "keep me"
    # a failing run with --overwrite still loses nothing
    proc = run_cli("run", OPEN_CELL, "--out", out, "--overwrite", *QUICK, "--set", "scheme.cfl=5.0")
    assert proc.returncode == 2
    assert (out / "precious.txt").read_text() == "keep me"
    proc = run_cli("run", OPEN_CELL, "--out", out, "--overwrite", *QUICK)
    assert proc.returncode == 0, proc.stderr
    assert not (out / "precious.txt").exists() and (out / "summary.json").is_file()
    assert not list(tmp_path.glob(".out.*"))


def test_unwritable_output_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    proc = run_cli("run", OPEN_CELL, "--out", blocker / "out", *QUICK)
    assert proc.returncode == 2 and "cannot create" in proc.stderr and "Traceback" not in proc.stderr


def test_petsc_options_reach_the_solver(tmp_path):
    """-snes_max_it 1 makes Newton fail: the error names the TS and SNES reasons."""
    proc = run_cli("run", OPEN_CELL, "--out", tmp_path / "o", *QUICK, "--set", 'scheme.family="supg"',
                   "--set", 'scheme.ts="cn"', "-snes_max_it", "1")
    assert proc.returncode == 2, proc.stderr
    assert "SNES reason DIVERGED_MAX_IT" in proc.stderr and "TS reason" in proc.stderr
    assert summary(tmp_path / "o")["complete"] is False      # partial output kept, marked incomplete
    proc = run_cli("run", OPEN_CELL, "--out", tmp_path / "o2", *QUICK, "-ts_type", "beuler")
    assert proc.returncode == 2 and "does not match" in proc.stderr
    proc = run_cli("run", OPEN_CELL, "--out", tmp_path / "o3", *QUICK, "-ts_type", "euler")
    assert proc.returncode == 2 and "overrides" in proc.stderr
    # an SSP method with a smaller coefficient (rks3, 9 stages: 6; rks2, 2 stages: 1) is checked too
    proc = run_cli("run", OPEN_CELL, "--out", tmp_path / "o4", *QUICK, "-ts_ssp_type", "rks2", "-ts_ssp_nstages", "2")
    assert proc.returncode == 2 and "coefficient 1" in proc.stderr and "0.3333" in proc.stderr
    proc = run_cli("run", OPEN_CELL, "--out", tmp_path / "o5", *QUICK, "-ts_ssp_type", "rks3", "-ts_ssp_nstages", "9")
    assert proc.returncode == 0, proc.stderr


def test_bad_petsc_option(tmp_path):
    proc = run_cli("run", OPEN_CELL, "--out", tmp_path / "o", *QUICK, "-ts_ssp_type", "nonsense")
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "PETSc options" in lines[0], proc.stderr


@pytest.mark.mpi
@pytest.mark.slow
def test_bad_mesh_file_under_mpi_fails_cleanly(tmp_path):
    """Rank 0 reads the mesh: its error must reach every rank (no deadlock, one line), and
    `mpirun -n 2 python -m fem` exits non-zero (a process of its own, not the tests' 2-rank server)."""
    (tmp_path / "corrupt.msh").write_text("$MeshFormat\nnot a mesh\n")
    path = write(tmp_path, scene_text(mesh='file = "corrupt.msh"'))
    proc = run_cli("run", path, "--out", tmp_path / "o", "--quiet", ranks=2, timeout=120, fresh=True)
    assert proc.returncode != 0 and "cannot be read" in proc.stderr and "Traceback" not in proc.stderr


def test_supg_inflow_condition_holds_only_at_the_boundary_node():
    """On a mesh refined by 1000 at x = L, R = 0 is imposed on the x = L node only."""
    from mpi4py import MPI

    from fem.core import compat
    from fem.open_cell import meshing
    from fem.open_cell.discretisation import Discretisation

    sc = small_scene(cells=1000, family="supg", ts="cn")
    x = meshing.graded_vertices(sc.cell.L, 1000, 1000.0, "top")
    disc = Discretisation(sc.open_cell(), compat.interval_mesh(MPI.COMM_WORLD, x), sc.scheme, {})
    assert [len(bc.dof_indices()[0]) for bc in disc.bcs] == [1, 1]


def test_nan_is_caught_in_the_step_it_appears():
    from mpi4py import MPI

    from fem.core import compat
    from fem.open_cell.discretisation import Discretisation
    from fem.open_cell.cell_stepper import OpenCellStepper

    sc = small_scene(cells=20)
    mesh = compat.uniform_interval_mesh(MPI.COMM_WORLD, 20, sc.cell.L)
    disc = Discretisation(sc.open_cell(), mesh, sc.scheme, {})
    disc.set_initial()
    stepper = OpenCellStepper(disc)
    stepper.advance_to(1.0)
    steps = stepper.steps
    stepper.X.getArray()[disc.R_dofs[3]] = math.nan
    with pytest.raises(SolverError, match=r"non-finite value in field (h_tilde, )?R(, h_tilde)? at step") as info:
        stepper.advance_to(2.0)
    assert f"step {steps + 1}," in str(info.value) and "dt =" in str(info.value)


def test_view_renders_a_png(tmp_path):
    out = tmp_path / "out"
    assert run_cli("run", OPEN_CELL, "--out", out, *QUICK).returncode == 0
    proc = run_cli("view", out)
    assert proc.returncode == 0, proc.stderr
    png = out / "view.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import matplotlib.image

    img = matplotlib.image.imread(png)
    assert img.shape[0] > 100 and np.std(img[..., :3]) > 0.05     # not a blank picture
    proc = run_cli("view", tmp_path / "missing")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def test_main_command_prints_the_table(tmp_path):
    proc = run_cli("run", OPEN_CELL, "--out", tmp_path / "o", *QUICK)
    assert proc.returncode == 0
    s = summary(tmp_path / "o")
    assert f"{s['open_cell']['analytic']['R_max']:.6g}" in proc.stdout
    assert f"{s['mass_balance']:.3e}" in proc.stdout


def test_graded_mesh_that_rounded_its_last_vertex_runs(tmp_path):
    """Found by the fuzzer: 20 cells graded by 2 ended at L·(1 − 1e-16), and the fused stage refused the
    mesh with a traceback.  The last vertex is now L exactly."""
    from fem.open_cell.meshing import graded_vertices

    for g in np.linspace(1.01, 5.0, 200):
        for n in (2, 7, 20, 50, 500):
            for where in ("top", "bottom", "both"):
                x = graded_vertices(1000.0, n, float(g), where)
                assert x[0] == 0.0 and x[-1] == 1000.0
    proc = run_cli("run", write(tmp_path, scene_text(mesh="cells = 20\ngrading = 2.0")), "--out", tmp_path / "o",
                   "--quiet")
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr


def test_degenerate_analytic_events_print_without_a_division(tmp_path):
    """Found by the fuzzer: with d = 1e20 (≫ L) the analytic R_max and t_exit are 0, and the table of
    `fem run` divided by them after a finished run.  The relative difference is now '–'."""
    proc = run_cli("run", write(tmp_path, scene_text(model="d = 100000000000000000000", mesh="cells = 8",
                                                     output='times = ["0.02*t1"]')), "--out", tmp_path / "o")
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert "–" in proc.stdout.splitlines()[3]
