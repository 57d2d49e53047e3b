"""`fem convergence`: the common error measure, fitted orders, the ratios, the report files (the baselines' own
tests: tests/baselines)."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from conftest import OPEN_CELL, run_cli
from fem.core import analytic
from fem.reports import convergence
from fem.open_cell import diagnostics
from fem.model import paper_cell

from fem.baselines import pyclaw_mc


# -- the error measure -------------------------------------------------------------------
def test_exact_cell_averages_split_at_kinks():
    """|x − a| has a kink at a: split there, Gauss is exact; not split, it is not."""
    edges = np.linspace(0.0, 1.0, 8)
    a = 0.3141592653589793
    f = lambda x: np.abs(x - a) + x ** 2               # noqa: E731
    primitive = lambda x: 0.5 * (x - a) * np.abs(x - a) + x ** 3 / 3   # noqa: E731
    lo, hi = edges[:-1], edges[1:]
    exact = (primitive(hi) - primitive(lo)) / (hi - lo)
    split = diagnostics.exact_cell_averages(edges, f, breaks=[a])
    assert np.max(np.abs(split - exact)) < 1e-14
    unsplit = diagnostics.exact_cell_averages(edges, f)
    assert np.max(np.abs(unsplit - exact)) > 1e-6        # 2.4e-5 with 8 Gauss points


def test_fe_cell_averages_exact_for_p2():
    vertex_x = np.array([[0.0, 1.0], [1.0, 3.0]])
    node_x = np.array([[0.0, 0.5, 1.0], [1.0, 2.0, 3.0]])
    p = lambda x: 2 * x ** 2 - x + 1                 # noqa: E731
    avg = diagnostics.fe_cell_averages(vertex_x, node_x, p(node_x))
    exact = [(2 / 3 - 1 / 2 + 1), (2 * (27 - 1) / 3 - (9 - 1) / 2 + 2) / 2]
    assert np.allclose(avg, exact, rtol=1e-15, atol=0)


def test_kinks_are_the_fronts():
    cell = paper_cell()
    e = analytic.events(cell)
    t = 0.5 * e["t1"]
    k = analytic.kinks(cell, t)
    assert np.isclose(k[0], cell.v_uh * t) and np.isclose(k[1], float(analytic.x_dh(cell, t)), rtol=1e-9)


def test_wall_at_error_interpolates_without_extrapolating():
    rows = [{"cells": c, "rel_l1_R": 1e-2 * (c / 10.0) ** -2, "wall_s": 1e-3 * (c / 10.0) ** 1.5} for c in (10, 20, 40, 80)]
    # error ∝ c^-2, wall ∝ c^1.5: wall = 1e-3 (err/1e-2)^(-0.75), exact for log-log interpolation
    assert np.isclose(convergence.wall_at_error(rows, 1e-3), 1e-3 * 10 ** 0.75, rtol=1e-12)
    assert np.isnan(convergence.wall_at_error(rows, 1e-5))      # beyond the finest run
    assert np.isnan(convergence.wall_at_error(rows, 1e-1))      # coarser than the coarsest


def test_wall_at_error_follows_the_ladder():
    """A ladder whose error stalls: the first crossing along the ladder counts, between
    neighbouring meshes, not the runs nearest in error."""
    rows = [{"cells": 10, "rel_l1_R": 1e-3, "wall_s": 0.1}, {"cells": 20, "rel_l1_R": 1e-4, "wall_s": 0.2},
            {"cells": 40, "rel_l1_R": 1.2e-4, "wall_s": 0.5}]
    w = convergence.wall_at_error(rows, 1.1e-4)
    f = np.log(1.1e-4 / 1e-3) / np.log(1e-4 / 1e-3)
    assert np.isclose(w, 0.1 * 2.0 ** f, rtol=1e-12)
    shuffled = [rows[2], rows[0], rows[1]]
    assert convergence.wall_at_error(shuffled, 1.1e-4) == w


def test_ratios_pick_the_fastest_scheme():
    def ladder(name, kind, e0, w0):
        return [{"scheme": name, "kind": kind, "cells": c, "rel_l1_R": e0 * (c / 10) ** -2,
                 "wall_s": w0 * (c / 10) ** 1.5} for c in (10, 20, 40, 80, 160)]
    rows = (ladder("fe-a", "fe", 1e-2, 1e-3) + ladder("fe-b", "fe", 1e-2, 2e-3)
            + ladder("numpy-muscl", "baseline", 1e-2, 4e-3) + ladder("pyclaw-mc", "baseline", 1e-2, 5e-4))
    out = convergence.ratios(rows, levels=(1e-3, 1e-4))
    for r in out:
        assert r["best_fe"] == "fe-a"
        assert np.isclose(r["numpy-muscl_over_fe"], 4.0) and np.isclose(r["pyclaw-mc_over_fe"], 0.5)
    table = convergence.markdown_ratios(out)
    assert "| at t₁ | 1e-03 | fe-a |" in table and "| 4.00 |" in table and "| 2.00 |" in table


def test_full_avalanche_ratios_use_the_full_columns():
    """measure="full": the largest error to t_end against the time to t_end, not the t₁ pair."""
    rows = [{"scheme": n, "kind": k, "cells": c, "rel_l1_R": 1.0, "wall_s": 1.0,
             "rel_l1_R_full": 1e-2 * (c / 10) ** -2, "wall_full_s": w * (c / 10)}
            for n, k, w in (("fe-a", "fe", 3e-3), ("pyclaw-mc", "baseline", 1e-3)) for c in (10, 20, 40, 80)]
    out = convergence.ratios(rows, levels=(1e-3,), measure="full")
    assert out[0]["measure"] == "full" and out[0]["best_fe"] == "fe-a"
    assert np.isclose(out[0]["best_fe_wall_s"], 3e-3 * 10 ** 0.5, rtol=1e-12)
    assert np.isclose(out[0]["pyclaw-mc_over_fe"], 1 / 3, rtol=1e-12)
    assert "| to t_end | 1e-03 | fe-a |" in convergence.markdown_ratios(out)


# -- the command -------------------------------------------------------------------------
LADDER = "16,24,32,48,64"


def _read_csv(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_convergence_command_writes_the_report(tmp_path):
    schemes = "dg-p1-ssp,dg-p2-ssp,dg-p1-cn,numpy-godunov,numpy-muscl"
    if pyclaw_mc.available():
        schemes += ",pyclaw-mc"
    out = tmp_path / "wp"
    proc = run_cli("convergence", OPEN_CELL, "--out", out, "--schemes", schemes, "--cells", LADDER,
                   "--baseline-cells", "100,150,200,300,400", "--until", "t1", "--repeat", "1", "--quiet")
    assert proc.returncode == 0, proc.stderr
    rows = _read_csv(out / "work_precision.csv")
    for col in ("scheme", "cells", "dofs", "steps", "wall_s", "jit_s", "rel_l1_R", "linf_R", "rel_l1_h_tilde",
                "R_max_err", "rel_l1_R_full"):
        assert col in rows[0]
    names = schemes.split(",")
    assert [r["scheme"] for r in rows] == [n for n in names for _ in range(5)]
    per_cell = {"dg-p1-ssp": 4, "dg-p2-ssp": 6, "dg-p1-cn": 4, "numpy-godunov": 2, "numpy-muscl": 2, "pyclaw-mc": 2}
    for r in rows:
        assert float(r["wall_s"]) > 0 and int(r["steps"]) > 0 and float(r["rel_l1_R"]) > 0
        assert int(r["dofs"]) == per_cell[r["scheme"]] * int(r["cells"])
    # the table's ratios are those of its own rows
    ratio_rows = _read_csv(out / "ratios.csv")
    as_numbers = [{k: (float(v) if k in ("rel_l1_R", "wall_s") else (int(v) if k == "cells" else v))
                   for k, v in r.items()} for r in rows]
    for rr in ratio_rows:
        level = float(rr["level"])
        if rr["best_fe"]:
            fe = convergence.wall_at_error([r for r in as_numbers if r["scheme"] == rr["best_fe"]], level)
            assert np.isclose(float(rr["best_fe_wall_s"]), fe)
            muscl = convergence.wall_at_error([r for r in as_numbers if r["scheme"] == "numpy-muscl"], level)
            if np.isfinite(muscl):
                assert np.isclose(float(rr["numpy-muscl_over_fe"]), muscl / fe)
    orders = {r["scheme"]: r for r in _read_csv(out / "orders.csv")}
    assert set(orders) == set(names)
    assert 1.2 < float(orders["dg-p1-ssp"]["order_R"]) < 2.2
    assert 0.8 < float(orders["numpy-godunov"]["order_R"]) < 1.2
    for o in orders.values():
        assert np.isfinite(float(o["order_R"])) and int(o["points"]) == 5
    ratios = _read_csv(out / "ratios.csv")
    assert [float(r["level"]) for r in ratios] == [1e-3, 1e-4, 1e-5]
    assert "numpy-muscl_over_fe" in ratios[0]
    assert (out / "work_precision.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    info = json.loads((out / "work_precision.json").read_text())
    assert info["rows"] and info["orders"] and "ratios" in info
    assert "| error | rel. L1 of R |" in proc.stdout and "| at t₁ |" in proc.stdout


def test_convergence_full_avalanche_columns(tmp_path):
    """To t_end: the t1 columns equal those of a run that stops at t1, the *_full columns are
    the later frames' larger errors, and the FE mass balance holds over the whole avalanche."""
    common = ["--schemes", "dg-p1-ssp,numpy-muscl", "--cells", "20,40", "--baseline-cells", "50,100",
              "--repeat", "1", "--quiet"]
    full = run_cli("convergence", OPEN_CELL, "--out", tmp_path / "full", *common)
    assert full.returncode == 0, full.stderr
    short = run_cli("convergence", OPEN_CELL, "--out", tmp_path / "t1", *common, "--until", "t1")
    assert short.returncode == 0, short.stderr
    for r, q in zip(_read_csv(tmp_path / "full" / "work_precision.csv"), _read_csv(tmp_path / "t1" / "work_precision.csv")):
        assert (r["scheme"], r["cells"]) == (q["scheme"], q["cells"])
        assert float(r["rel_l1_R"]) == float(q["rel_l1_R"])          # the same steps up to t1
        assert float(r["rel_l1_R_full"]) >= float(q["rel_l1_R_full"]) >= float(q["rel_l1_R"])
        assert float(r["rel_l1_R_full"]) > 2 * float(r["rel_l1_R"])          # stage III is harder
        assert int(r["steps_full"]) > 5 * int(r["steps"])
        if r["kind"] == "fe":
            assert abs(float(r["mass_balance"])) < 1e-11


@pytest.mark.parametrize("args, message", [
    (["--schemes", "dg-p9"], "unknown scheme"),
    (["--cells", "20"], "at least 2 increasing"),
    (["--cells", "40,20"], "at least 2 increasing"),
    (["--cells", "a,b"], "comma-separated integers"),
    (["--repeat", "0"], "--repeat must be"),
])
def test_convergence_bad_input(tmp_path, args, message):
    proc = run_cli("convergence", OPEN_CELL, "--out", tmp_path / "wp", *args)
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "wp").exists()


def test_convergence_refuses_a_scene_without_reference(tmp_path):
    proc = run_cli("convergence", OPEN_CELL.with_name("interpolated.toml"), "--out", tmp_path / "wp")
    assert proc.returncode == 2 and "no exact or reference solution" in proc.stderr
    assert not (tmp_path / "wp").exists()


def test_convergence_keeps_an_existing_folder(tmp_path):
    out = tmp_path / "wp"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    proc = run_cli("convergence", OPEN_CELL, "--out", out, "--schemes", "numpy-godunov",
                   "--baseline-cells", "20,40", "--until", "t1")
    assert proc.returncode == 2 and "exists" in proc.stderr
    assert (out / "keep.txt").read_text() == "mine"


@pytest.mark.mpi
@pytest.mark.skipif(__import__("shutil").which("mpirun") is None, reason="no mpirun")
def test_convergence_refuses_mpirun(tmp_path):
    """Timings of one process each: under mpirun the methods would compete for the cores."""
    proc = run_cli("convergence", OPEN_CELL, "--out", tmp_path / "wp", "--schemes", "numpy-godunov",
                   "--baseline-cells", "20,40", ranks=2)
    assert proc.returncode == 2 and "one process" in proc.stderr
    assert not (tmp_path / "wp").exists()
