"""ParaView (pvbatch from python3-paraview) opens fields.xdmf, finds R and h_tilde and the output
times, and one array agrees with the analytic solution."""
import json
import shutil
import subprocess

import numpy as np
import pytest

from fem.core import analytic
from fem import run
from conftest import REPO, cli_env, small_scene

pytestmark = pytest.mark.skipif(shutil.which("pvbatch") is None, reason="pvbatch (python3-paraview) missing")


def test_pvbatch_reads_the_fields(tmp_path):
    out = tmp_path / "run"
    sc = small_scene(cells=200, degree=1, times=("0.5*t1", "t1", "t2"))
    r = run(sc, out=out)
    cell = sc.open_cell()
    k = 1
    from fem.core.fields import read_fields

    x = read_fields(out)["x"].reshape(-1)
    exact = analytic.h_tilde(cell, x, r.times[k])
    (tmp_path / "expected.json").write_text(json.dumps(
        {"times": r.times, "frame": k, "x": x.tolist(), "h_tilde": np.asarray(exact).tolist()}))
    proc = subprocess.run(["pvbatch", str(REPO / "tests" / "helpers" / "paraview_check.py"), str(out),
                           str(tmp_path / "expected.json")], env=cli_env(), capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "paraview ok" in proc.stdout


@pytest.mark.slow
def test_pvbatch_renders_a_2d_heap(tmp_path):
    """ParaView opens a 2-D run (h on the vertices, R, |∇h| and Q(R)s on the triangles), finds the
    arrays equal to fields.h5, and renders h warped by scalar, coloured by R: the image holds the
    coloured heap (not just the background)."""
    from fem.table import scene as table_scene
    from fem.table import run as table_run

    out = tmp_path / "cone"
    sc = table_scene.from_dict({"model": {"theta_n": 0.5}, "table": {"shape": "disc", "size": [30.0], "cell_size": 3.0},
                         "heap": {"h0": "theta_max * delta"}, "output": {"times": ["0.5*t1", "t1"]}}, name="cone")
    table_run.run(sc, out=out)
    png = tmp_path / "heap.png"
    # rendering needs an X server: a virtual one of our own (Xvfb, from ./dev's packages)
    for attempt in range(3):
        proc = _pvbatch_on_a_virtual_display(["pvbatch", str(REPO / "tests" / "helpers" / "paraview_table.py"), str(out),
                                              str(png)])
        if "bad X server connection" not in proc.stderr:
            break                      # (a display that refused pvbatch is the VM's, not fem's: retried)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "paraview surface ok" in proc.stdout
    import matplotlib.image as mpimg

    img = mpimg.imread(png)[..., :3]
    background = np.all(img > 0.97, axis=2)
    coloured = np.ptp(img, axis=2) > 0.2          # a colour-mapped pixel (not grey, not white)
    assert 0.05 < 1 - background.mean() < 0.95
    assert coloured.mean() > 0.02


def _pvbatch_on_a_virtual_display(cmd):
    """Run cmd with DISPLAY on an Xvfb of its own, which names its free display on a pipe once it
    is ready; the command waits for the display's socket too."""
    import os
    import time

    env = cli_env()
    xvfb = None
    if shutil.which("Xvfb"):
        # (no TCP, no abstract socket: a chroot on this host gets its own display, not the host's)
        xvfb = subprocess.Popen(["Xvfb", "-displayfd", "1", "-screen", "0", "640x480x24", "-nolisten", "tcp",
                                 "-nolisten", "local"],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        display = xvfb.stdout.readline().strip()
        env["DISPLAY"] = ":" + display
        deadline = time.monotonic() + 10.0
        while not os.path.exists(f"/tmp/.X11-unix/X{display}") and time.monotonic() < deadline:
            time.sleep(0.05)
    try:
        return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    finally:
        if xvfb is not None:
            xvfb.terminate()
            xvfb.wait(timeout=30)
