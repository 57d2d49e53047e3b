"""Acceptance of the delivered scene runs/open_cell.toml against the paper's analytic stages.

Per output time, the relative L1 error of R and of h̃ (each against that frame's
own L1 norm of the exact field, floored at 5% of the largest such norm) must be
≤ 1%; R_max within 1%; the time of the outflow peak within 2% of t_exit; the DG
mass balance closes to 1e-10; SUPG's (strong inflow conditions) is bounded.
"""
import csv

import numpy as np
import pytest

from fem import analytic, scene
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


def test_every_frame_within_one_percent(open_cell_run):
    name, out, _ = open_cell_run
    s = summary(out)
    stages = {e["stage"] for e in s["errors"]}
    assert {"I", "II", "III"} <= stages
    for e in s["errors"]:
        assert e["rel_l1_R"] <= 0.01, (name, e)
        assert e["rel_l1_h_tilde"] <= 0.01, (name, e)


def test_amplitude_and_outflow_peak(open_cell_run):
    name, out, _ = open_cell_run
    s = summary(out)
    ev = analytic.events(scene.load(OPEN_CELL).open_cell())
    for k in ("t1", "t_exit", "t2", "t_end", "R_max"):
        assert s["analytic"][k] == pytest.approx(ev[k], rel=1e-14)
    assert abs(s["measured"]["R_max"] - ev["R_max"]) <= 0.01 * ev["R_max"]
    assert abs(s["measured"]["t_Qmax"] - ev["t_exit"]) <= 0.02 * ev["t_exit"]


def test_mass_balance(open_cell_run):
    name, out, _ = open_cell_run
    s = summary(out)
    assert abs(s["measured"]["mass_balance"]) <= MASS_BOUND[s["scheme"]], s["measured"]
    assert s["measured"]["R_min"] >= -1e-12


def test_outputs_and_table(open_cell_run):
    name, out, proc = open_cell_run
    s = summary(out)
    for f in ("fields.xdmf", "fields.h5", "outflow.csv", "summary.json", "report.png"):
        assert (out / f).is_file(), f
    for key in ("analytic", "measured", "errors", "wall_s", "steps", "cells", "scheme", "degree"):
        assert key in s
    assert set(s["wall_s"]) == {"jit", "solve", "total"}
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
