"""ParaView (pvbatch from python3-paraview) opens fields.xdmf, finds R and h_tilde and the output
times, and one array agrees with the analytic solution."""
import json
import shutil
import subprocess

import numpy as np
import pytest

from fem import analytic
from fem.run import run
from conftest import REPO, cli_env, small_scene

pytestmark = pytest.mark.skipif(shutil.which("pvbatch") is None, reason="pvbatch (python3-paraview) missing")


def test_pvbatch_reads_the_fields(tmp_path):
    out = tmp_path / "run"
    sc = small_scene(cells=200, degree=1, times=("0.5*t1", "t1", "t2"))
    r = run(sc, out=out)
    cell = sc.open_cell()
    k = 1
    from fem.fields import read_fields

    x = read_fields(out)["x"].reshape(-1)
    exact = analytic.h_tilde(cell, x, r.times[k])
    (tmp_path / "expected.json").write_text(json.dumps(
        {"times": r.times, "frame": k, "x": x.tolist(), "h_tilde": np.asarray(exact).tolist()}))
    proc = subprocess.run(["pvbatch", str(REPO / "tests" / "paraview_check.py"), str(out),
                           str(tmp_path / "expected.json")], env=cli_env(), capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "paraview ok" in proc.stdout
