"""No lost output: checkpoint/restart equals an uninterrupted run; SIGINT/SIGTERM leave valid,
closed outputs marked incomplete, from which the run continues."""
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from fem.core.fields import read_fields
from conftest import OPEN_CELL, REPO, cli_env, run_cli, summary

SMALL = ["--quiet", "--set", "mesh.cells=200"]
HALF, FULL = 'output.times=["0.5*t1", "t1"]', 'output.times=["0.5*t1", "t1", "t2"]'
SCHEMES = {"DG-P1 ssp": [], "SUPG-P1 cn": ["--set", 'scheme.family="supg"', "--set", 'scheme.ts="cn"',
                                               "--set", "mesh.cells=100"]}     # implicit: fewer steps


def assert_same_run(a, b, rtol=1e-13):
    fa, fb = read_fields(a), read_fields(b)
    assert fa["times"] == fb["times"]
    for name in ("R", "h_tilde"):
        scale = max(np.abs(u).max() for u in fa[name])
        for u, v in zip(fa[name], fb[name]):
            assert np.max(np.abs(u - v)) <= rtol * scale, name
    sa, sb = summary(a), summary(b)
    assert sa["steps"] == sb["steps"]
    assert sb["mass_balance"] == pytest.approx(sa["mass_balance"], abs=1e-13)
    assert sa["open_cell"]["measured"]["R_max"] == pytest.approx(sb["open_cell"]["measured"]["R_max"], rel=1e-13)
    ta = np.loadtxt(a / "outflow.csv", delimiter=",", skiprows=1)
    tb = np.loadtxt(b / "outflow.csv", delimiter=",", skiprows=1)
    assert ta.shape == tb.shape and np.allclose(ta, tb, rtol=1e-12, atol=1e-12 * ta[:, 1].max())


@pytest.mark.slow
@pytest.mark.parametrize("ranks", [None, pytest.param(2, marks=pytest.mark.mpi)])   # mpi: the 2-rank case
@pytest.mark.parametrize("scheme", list(SCHEMES))
def test_restart_equals_an_uninterrupted_run(scheme, ranks, tmp_path):
    args = [*SMALL, *SCHEMES[scheme]]
    full = run_cli("run", OPEN_CELL, *args, "--set", FULL, "--out", tmp_path / "full", ranks=ranks)
    half = run_cli("run", OPEN_CELL, *args, "--set", HALF, "--out", tmp_path / "half", ranks=ranks)
    assert full.returncode == 0 and half.returncode == 0, full.stderr + half.stderr
    rest = run_cli("run", OPEN_CELL, *args, "--set", FULL, "--out", tmp_path / "rest",
                   "--restart", tmp_path / "half", ranks=ranks)
    assert rest.returncode == 0, rest.stderr
    assert summary(tmp_path / "rest")["restarted_from"] == str(tmp_path / "half")
    assert_same_run(tmp_path / "full", tmp_path / "rest")


@pytest.mark.mpi
@pytest.mark.slow
def test_restart_on_two_ranks_from_a_serial_checkpoint(tmp_path):
    assert run_cli("run", OPEN_CELL, *SMALL, "--set", FULL, "--out", tmp_path / "full").returncode == 0
    assert run_cli("run", OPEN_CELL, *SMALL, "--set", HALF, "--out", tmp_path / "half").returncode == 0
    rest = run_cli("run", OPEN_CELL, *SMALL, "--set", FULL, "--out", tmp_path / "rest",
                   "--restart", tmp_path / "half", ranks=2)
    assert rest.returncode == 0, rest.stderr
    assert_same_run(tmp_path / "full", tmp_path / "rest", rtol=1e-10)


def test_restart_refuses_a_different_scene_or_no_checkpoint(tmp_path):
    assert run_cli("run", OPEN_CELL, *SMALL, "--set", HALF, "--out", tmp_path / "half").returncode == 0
    other = run_cli("run", OPEN_CELL, *SMALL, "--set", FULL, "--set", "model.eta=0.2", "--out", tmp_path / "o",
                    "--restart", tmp_path / "half")
    assert other.returncode == 2 and "different model" in other.stderr and "Traceback" not in other.stderr
    none = run_cli("run", OPEN_CELL, *SMALL, "--set", FULL, "--out", tmp_path / "o2", "--restart", tmp_path)
    assert none.returncode == 2 and "no checkpoint" in none.stderr
    fewer = run_cli("run", OPEN_CELL, *SMALL, "--set", 'output.times=["0.5*t1"]', "--out", tmp_path / "o3",
                    "--restart", tmp_path / "half")
    assert fewer.returncode == 2 and "nothing to continue" in fewer.stderr and "Traceback" not in fewer.stderr
    earlier = run_cli("run", OPEN_CELL, *SMALL, "--set", 'output.times=["0.5*t1", "t1", "0.9*t1", "t2"]',
                      "--out", tmp_path / "o4", "--restart", tmp_path / "half")
    assert earlier.returncode == 2 and "Traceback" not in earlier.stderr


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_leaves_valid_outputs_and_the_run_continues(sig, tmp_path):
    out = tmp_path / "run"
    times = 'output.times=["0.05*t1", "0.1*t1", "t1", "t_exit", "0.5*t2"]'
    cmd = [sys.executable, "-m", "fem", "run", str(OPEN_CELL), "--quiet", "--set", "mesh.cells=1000",
           "--set", times, "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=REPO, env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not list(tmp_path.glob(".run.tmp-*/checkpoint.h5")):
        time.sleep(0.2)
    time.sleep(0.5)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, stderr
    assert "interrupted by signal" in stderr and "Traceback" not in stderr
    s = summary(out)
    assert s["complete"] is False and 0 < s["t_reached"] < 0.5 * s["open_cell"]["analytic"]["t2"]
    fields = read_fields(out)                  # a valid, closed XDMF with the frames reached
    assert len(fields["times"]) == len(s["open_cell"]["errors"]) >= 1
    assert (out / "checkpoint.h5").is_file()
    rest = run_cli("run", OPEN_CELL, "--quiet", "--set", "mesh.cells=1000", "--set", times,
                   "--out", tmp_path / "rest", "--restart", out)
    assert rest.returncode == 0, rest.stderr
    s2 = summary(tmp_path / "rest")
    assert s2["complete"] is True and len(s2["open_cell"]["errors"]) == 5
    assert abs(s2["mass_balance"]) <= 1e-10
    assert json.loads((tmp_path / "rest" / "summary.json").read_text())["t_reached"] == pytest.approx(
        0.5 * s["open_cell"]["analytic"]["t2"], rel=1e-12)
