"""`fem sweep`: cases spread over MPI sub-communicators, one table, bad sweep files refused."""
from __future__ import annotations

import csv
import shutil

import pytest

from conftest import OPEN_CELL, REPO, run_cli

needs_mpi = pytest.mark.skipif(shutil.which("mpirun") is None, reason="no mpirun")

SWEEP = f'''scene = "{OPEN_CELL}"
ranks_per_scene = RPS
[set]
"mesh.cells" = 60
"output.times" = ["0.5*t1", "t1"]
[vary]
"cell.L" = [500.0, 1000.0]
"model.eta" = [0.05, 0.1]
'''


def _write(tmp_path, text, name="sweep.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _rows(folder):
    with open(folder / "sweep.csv") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
@pytest.mark.mpi
@needs_mpi
@pytest.mark.parametrize("rps", [1, 2])
def test_sweep_on_two_ranks_equals_serial(tmp_path, rps):
    sweep = _write(tmp_path, SWEEP.replace("RPS", str(rps)))
    serial = run_cli("sweep", _write(tmp_path, SWEEP.replace("RPS", "1"), "serial.toml"),
                     "--out", tmp_path / "serial", "--quiet")
    assert serial.returncode == 0, serial.stderr
    par = run_cli("sweep", sweep, "--out", tmp_path / "par", "--quiet", ranks=2)
    assert par.returncode == 0, par.stderr
    a, b = _rows(tmp_path / "serial"), _rows(tmp_path / "par")
    assert [r["case"] for r in b] == ["0", "1", "2", "3"]
    assert [(r["cell.L"], r["model.eta"]) for r in b] == [("500.0", "0.05"), ("500.0", "0.1"),
                                                           ("1000.0", "0.05"), ("1000.0", "0.1")]
    for ra, rb in zip(a, b):
        assert rb["status"] == "ok" and int(rb["ranks"]) == rps
        for key in ("R_max", "t_Qmax", "max_rel_l1_R", "outflow_total"):
            assert abs(float(ra[key]) - float(rb[key])) <= 1e-12 * abs(float(ra[key])), key
        assert ra["steps"] == rb["steps"]
        assert abs(float(rb["R_max_rel_err"])) < 2e-2          # 60 cells against the closed form
        assert abs(float(rb["mass_balance"])) < 1e-11
    # R_max depends on η L only (seed Eq. Rmax): cases 1 and 2 have the same product
    assert float(b[1]["R_max_exact"]) == pytest.approx(float(b[2]["R_max_exact"]), rel=1e-14)
    assert (tmp_path / "par" / "sweep.png").is_file()


@pytest.mark.slow
@pytest.mark.mpi
@needs_mpi
def test_a_failing_case_is_a_row_and_exit_2(tmp_path):
    """Case 1 (ξ' = 0.001, Crank–Nicolson at CFL 20) fails its first Newton solve on its own rank;
    the other rank's case (CFL 0.5) finishes, the table is written, the command exits 2."""
    sweep = _write(tmp_path, f'''scene = "{OPEN_CELL}"
[set]
"model.exchange" = "interpolated"
"model.xi_prime" = 0.001
"cell.R0" = 10.0
"mesh.cells" = 400
"scheme.ts" = "cn"
"output.times" = ["0.05*t1"]
"output.resolution_check" = false
[vary]
"scheme.cfl" = [0.5, 20.0]
''')
    proc = run_cli("sweep", sweep, "--out", tmp_path / "out", "--quiet", ranks=2)
    assert proc.returncode == 2 and "1 of 2 sweep case(s) failed (1)" in proc.stderr, proc.stderr
    rows = _rows(tmp_path / "out")
    assert rows[0]["status"] == "ok" and rows[1]["status"].startswith("failed: time stepping failed")
    assert rows[1]["R_max"] == ""


@pytest.mark.parametrize("text, message", [
    ("scene = 'nowhere.toml'\n[vary]\n'cell.L' = [1.0]\n", "does not exist"),
    (f"scene = '{OPEN_CELL}'\ncolour = 1\n[vary]\n'cell.L' = [1.0]\n", "unknown key"),
    (f"scene = '{OPEN_CELL}'\n[vary]\n", "[vary] is empty"),
    (f"scene = '{OPEN_CELL}'\n[vary]\n'cell.L' = 5.0\n", "non-empty list"),
    (f"scene = '{OPEN_CELL}'\n[vary]\n'model.eta' = [0.1, -1.0]\n", "case 1"),
    (f"scene = '{OPEN_CELL}'\nranks_per_scene = 0\n[vary]\n'cell.L' = [1.0]\n", "ranks_per_scene"),
    ("scene = [\n", "malformed TOML"),
])
def test_bad_sweep_files(tmp_path, text, message):
    proc = run_cli("sweep", _write(tmp_path, text), "--out", tmp_path / "out")
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
@pytest.mark.mpi
@needs_mpi
def test_sweep_refuses_groups_that_do_not_divide(tmp_path):
    proc = run_cli("sweep", _write(tmp_path, SWEEP.replace("RPS", "3")), "--out", tmp_path / "out", ranks=2)
    assert proc.returncode == 2 and "cannot be split" in proc.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
@pytest.mark.mpi
@needs_mpi
def test_strong_scaling_script_small(tmp_path):
    """The benchmark's machinery on a small mesh: both rank counts give the same fields."""
    import subprocess
    import sys

    from conftest import cli_env

    out = tmp_path / "scaling"
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "strong_scaling.py"), "--out", str(out),
                           "--cells", "4000", "--until", "0.01*t1"], cwd=REPO, env=cli_env(),
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    with open(out / "strong_scaling.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["ranks"]) for r in rows] == [1, 2]
    assert all(float(r["max_diff_vs_1_rank"]) == 0.0 for r in rows)     # explicit DG: bitwise
    assert float(rows[0]["speedup"]) == 1.0 and float(rows[1]["solve_s"]) > 0
