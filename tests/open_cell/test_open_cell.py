"""Acceptance of the delivered scene runs/open_cell.toml against the paper's analytic stages.

Per output time, the relative L1 error of R and of h̃ (each against that frame's
own L1 norm of the exact field, floored at 5% of the largest such norm) must be
≤ 1%; R_max within 1%; the time of the outflow peak within 2% of t_exit; the DG
mass balance closes to 1e-10; SUPG's (strong inflow conditions) is bounded.
"""
import csv

import numpy as np
import pytest

from fem.core import analytic
from fem.open_cell import scene
from conftest import OPEN_CELL, run_cli, summary

CASES = {
    "default": [],
    "SUPG-P1": ["--set", 'scheme.family="supg"', "--set", 'scheme.ts="cn"'],
    "DG-P1": ["--set", 'scheme.family="dg"', "--set", "scheme.degree=1", "--set", 'scheme.ts="ssp"'],
}
MASS_BOUND = {"dg": 1e-10, "supg": 1e-3}


@pytest.fixture(scope="module", params=list(CASES))
def open_cell_run(request, tmp_path_factory):
    out = tmp_path_factory.mktemp(request.param) / "run"
    proc = run_cli("run", OPEN_CELL, "--out", out, "--quiet", *CASES[request.param])
    assert proc.returncode == 0, proc.stderr
    return request.param, out, proc


@pytest.mark.slow
def test_every_frame_within_one_percent(open_cell_run):
    name, out, _ = open_cell_run
    s = summary(out)
    stages = {e["stage"] for e in s["open_cell"]["errors"]}
    assert {"I", "II", "III"} <= stages
    for e in s["open_cell"]["errors"]:
        assert e["rel_l1_R"] <= 0.01, (name, e)
        assert e["rel_l1_h_tilde"] <= 0.01, (name, e)


def test_amplitude_and_outflow_peak(open_cell_run):
    name, out, _ = open_cell_run
    s = summary(out)
    ev = analytic.events(scene.load(OPEN_CELL).open_cell())
    for k in ("t1", "t_exit", "t2", "t_end", "R_max"):
        assert s["open_cell"]["analytic"][k] == pytest.approx(ev[k], rel=1e-14)
    assert abs(s["open_cell"]["measured"]["R_max"] - ev["R_max"]) <= 0.01 * ev["R_max"]
    assert abs(s["open_cell"]["measured"]["t_Qmax"] - ev["t_exit"]) <= 0.02 * ev["t_exit"]


def test_mass_balance(open_cell_run):
    name, out, _ = open_cell_run
    s = summary(out)
    assert abs(s["mass_balance"]) <= MASS_BOUND[s["open_cell"]["scheme"]], s["open_cell"]["measured"]
    assert s["open_cell"]["measured"]["R_min"] >= -1e-12


def test_the_delivered_run_does_not_warn(open_cell_run):
    """`./dev run` (this scene) prints no warning: the positivity device's work is a row of the table."""
    name, out, proc = open_cell_run
    assert "WARNING" not in proc.stderr, proc.stderr
    m = summary(out)["open_cell"]["measured"]
    rows = [ln for ln in proc.stdout.splitlines() if ln.startswith("positivity device")]
    assert len(rows) == (1 if m["negative_mean_cells"] else 0)


def test_outputs_and_table(open_cell_run):
    name, out, proc = open_cell_run
    s = summary(out)
    for f in ("fields.xdmf", "fields.h5", "outflow.csv", "summary.json", "report.png"):
        assert (out / f).is_file(), f
    for key in ("dimension", "t_reached", "wall_s", "mass_balance", "complete", "failure", "restarted_from",
                "steps", "open_cell"):
        assert key in s
    assert s["dimension"] == 1 and "table" not in s
    for key in ("analytic", "measured", "errors", "cells", "scheme", "degree", "jit_s"):
        assert key in s["open_cell"]
    assert set(s["wall_s"]) == {"setup", "solve", "total"}
    w = s["wall_s"]
    assert 0 < w["solve"] <= w["total"] and w["setup"] == pytest.approx(w["total"] - w["solve"], abs=1e-9)
    with open(out / "outflow.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t", "Q0"]
    assert len(rows) - 1 == s["steps"] + 1          # t = 0 and one row per step
    t, q = np.array(rows[1:], dtype=float).T
    assert np.all(np.diff(t) > 0)
    cell = scene.load(OPEN_CELL).open_cell()
    q_exact = analytic.outflow_closed(cell, t)
    assert np.max(np.abs(q - q_exact)) <= 0.02 * q_exact.max()
    assert "R_max" in proc.stdout and "rel L1 R" in proc.stdout
