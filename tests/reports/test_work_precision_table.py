"""`fem convergence` on 2-D scenes: the exact cases' measure, the report files, refusals (the Cartesian
baseline's own tests: tests/baselines/test_table_fv.py)."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from mpi4py import MPI

from conftest import CONE, REPO, STRIP, run_cli
from fem.reports import convergence as convergence2d
from fem.table import exact as exact2d
from fem.table import scene as table_scene
from fem.core.errors import SceneError

# -- the measure --------------------------------------------------------------------------------
def test_the_report_measures_the_strip_as_fem_exact2d_does(strip_ref):
    """The same run, measured by the report and by fem.table.exact (the docs' strip table): the same
    rel. L1 of R at t₁ and t₂, to round-off."""
    row = convergence2d._table_fe_run(strip_ref, convergence2d.TABLE_METHODS["fv-muscl"], 40, strip_ref.times, MPI.COMM_WORLD)
    _, errs = exact2d.strip_errors(exact2d.strip_scene(angle=30.0, cell=2.5))          # the default: fv
    assert strip_ref.times == pytest.approx([strip_ref.events["t1"], strip_ref.events["t2"]], rel=1e-14)
    assert row["rel_l1_R"] == pytest.approx(errs[0, 0], rel=1e-12)
    assert row["rel_l1_R_full"] == pytest.approx(errs[:, 0].max(), rel=1e-12)
    assert abs(row["mass_balance"]) < 1e-12 and len(row["wall_at"]) == 2 and row["steps_at"][0] > 0


def test_scenes_without_an_exact_solution_are_refused():
    for data in ({"table": {"shape": "disc", "size": [40.0], "cell_size": 4.0}, "heap": {"h0": "0.5 * delta"}},
                 {"table": {"shape": "disc", "size": [40.0], "cell_size": 4.0}, "heap": {"source": 0.1}},
                 {"table": {"shape": "rectangle", "size": [10.0, 100.0], "cell_size": 4.0},
                  "heap": {"h0": "theta_max * delta"}},
                 {"model": {"exchange": "interpolated", "xi_prime": 3.0}, "table": {"shape": "disc", "size": [40.0]},
                  "heap": {"h0": "theta_max * delta", "R0": 0.5}}):
        with pytest.raises(SceneError, match="no exact 2-D solution"):
            convergence2d.TableReference(table_scene.from_dict(data))


# -- the command --------------------------------------------------------------------------------
def test_convergence_on_a_2d_scene_writes_the_report(tmp_path):
    out = tmp_path / "wp"
    p = run_cli("convergence", str(STRIP), "--out", str(out), "--cells", "20,28", "--baseline-cells", "20,28",
                "--repeat", "1", "--quiet")
    assert p.returncode == 0, p.stderr
    assert "FE / FV" in p.stdout
    rows = list(csv.DictReader(open(out / "work_precision.csv")))
    names = ("fv-muscl", "fv-fitted", "dg-p0-ssp", "dg-p1-ssp", "cartesian-muscl")
    assert [r["scheme"] for r in rows] == [n for n in names for _ in range(2)]
    for name in names:
        e = [float(r["rel_l1_R"]) for r in rows if r["scheme"] == name]
        assert max(e) < 0.05, (name, e)
        if name != "fv-fitted":      # on the strip the fitted Hamiltonian's R does not fall from 20 to 28 cells
            assert e[1] < e[0], (name, e)   # (0.96%, 1.06% here; its order there is 0.61: docs/2d.md)
    info = json.loads((out / "work_precision.json").read_text())
    assert info["reference"] == "strip" and [r["level"] for r in info["ratios"]] == [1e-2, 3e-3]
    assert (out / "work_precision.png").stat().st_size > 10_000 and (out / "orders.csv").is_file()


def test_convergence_refuses_a_2d_scene_without_an_exact_solution(tmp_path):
    out = tmp_path / "wp"
    p = run_cli("convergence", str(REPO / "runs" / "pour_disc.toml"), "--out", str(out), "--quiet")
    assert p.returncode != 0 and "no exact 2-D solution" in p.stderr and not out.exists()
    p = run_cli("convergence", str(CONE), "--out", str(out), "--schemes", "dg-p0-ssp,nope", "--quiet")
    assert p.returncode != 0 and "unknown 2-D scheme" in p.stderr and not out.exists()


def test_the_spread_script_takes_each_runs_ratio():
    """benchmarks/table_ratio_spread.py: the smallest, median and largest FE / FV over the runs;
    a level one run does not reach has no spread."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("table_ratio_spread", REPO / "benchmarks" / "table_ratio_spread.py")
    spread_mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(spread_mod)

    runs = [[{"level": "0.01", "best_fe": "dg-p0-ssp", "best_fe_wall_s": "2.0", "cartesian_muscl_wall_s": "0.04",
              "fe_over_fv": str(2.0 / 0.04)},
             {"level": "0.003", "best_fe": "", "best_fe_wall_s": "nan", "cartesian_muscl_wall_s": "1.0",
              "fe_over_fv": "nan"}]
            for _ in range(3)]
    runs[1][0]["fe_over_fv"], runs[2][0]["fe_over_fv"] = "70.0", "40.0"
    rows = spread_mod.spread("strip30", runs)
    assert (rows[0]["fe_over_fv_min"], rows[0]["fe_over_fv_median"], rows[0]["fe_over_fv_max"]) == (40.0, 50.0, 70.0)
    assert rows[0]["fe_over_fv_runs"] == "50 70 40" and np.isnan(rows[1]["fe_over_fv_median"])
