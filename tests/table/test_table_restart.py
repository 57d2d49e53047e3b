"""2-D runs lose nothing: a restart from a checkpoint equals the uninterrupted run to the last bit;
SIGTERM/SIGINT stop after a complete step with a checkpoint and valid outputs marked incomplete;
a checkpoint of another scene, of a 1-D run, or a damaged one is refused with one line."""
from __future__ import annotations

import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from conftest import OPEN_CELL, REPO, cli_env, run_cli, summary

# a poured open disc with the interpolated exchange and DG-P1 (its limiter, its three values per
# triangle), so that the checkpoint carries every kind of state
SCENE = """
[model]
exchange = "interpolated"
velocity = "linear"
xi_prime = 3.0
v_uh = 3.0
theta_n = 0.5
[table]
shape = "disc"
size = [12.0]
cell_size = {cell}
[heap]
h0 = "0.2 * delta"
source = "min(1, max(0, 3 - r))"
[scheme]
degree = 1
[output]
times = {times}
"""
FULL, HALF = "[10.0, 25.0]", "[10.0]"
LONG = "[2.0, 4.0, 60.0]"          # long enough to be stopped between its second and last output


def _scene(tmp_path, times: str, cell: float = 2.0, name: str = "disc"):
    path = tmp_path / f"{name}.toml"
    path.write_text(SCENE.format(times=times, cell=cell))
    return path


def assert_same_fields(a, b) -> None:
    """The same frames in fields.h5, bit for bit, the same outflow record and the same steps."""
    with h5py.File(a / "fields.h5", "r") as fa, h5py.File(b / "fields.h5", "r") as fb:
        frames = sorted(k for k in fa if k.startswith("frame"))
        assert frames == sorted(k for k in fb if k.startswith("frame")) and frames
        for k in frames:
            for name in ("h", "R", "slope", "flux"):
                assert np.array_equal(fa[k][name][()], fb[k][name][()]), (k, name)
    assert (a / "outflow.csv").read_text() == (b / "outflow.csv").read_text()
    sa, sb = summary(a), summary(b)
    assert sb["complete"] is True and sb["table"]["mass_initial"] > 0
    assert abs(sb["mass_balance"]) <= 1e-10
    for key in ("wall_s", "restarted_from"):
        sa.pop(key), sb.pop(key)
    assert sa == sb                            # steps, times, masses, poured, outflow, min R, ...
    assert sa["dimension"] == 2 and "open_cell" not in sa
    assert set(sb["table"]) >= {"triangles", "vertices", "mass_initial", "mass_final", "poured", "outflow", "times"}


def _start_and_wait(tmp_path, scene, *patterns: str, poll: float = 0.05):
    """`fem run SCENE --out tmp_path/run` as a new process, returned once each glob pattern (in the
    run's temporary folder) has matched, in turn."""
    cmd = [sys.executable, "-m", "fem", "run", str(scene), "--quiet", "--out", str(tmp_path / "run")]
    proc = subprocess.Popen(cmd, cwd=REPO, env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    for pattern in patterns:
        while time.time() < deadline and not list(tmp_path.glob(f".run.tmp-*/{pattern}")):
            time.sleep(poll)
    return proc


@pytest.fixture(scope="module")
def long_run(tmp_path_factory):
    """The uninterrupted run of the LONG scene, which the stopped and killed runs must reproduce."""
    folder = tmp_path_factory.mktemp("long")
    scene = _scene(folder, LONG)
    p = run_cli("run", scene, "--quiet", "--out", folder / "full")
    assert p.returncode == 0, p.stderr
    return folder / "full"


@pytest.mark.slow
def test_restart_equals_an_uninterrupted_run(tmp_path):
    full = run_cli("run", _scene(tmp_path, FULL), "--quiet", "--out", tmp_path / "full")
    half = run_cli("run", _scene(tmp_path, HALF, name="half"), "--quiet", "--out", tmp_path / "half")
    assert full.returncode == 0 and half.returncode == 0, full.stderr + half.stderr
    assert (tmp_path / "half" / "checkpoint.h5").is_file()
    rest = run_cli("run", _scene(tmp_path, FULL), "--quiet", "--out", tmp_path / "rest",
                   "--restart", tmp_path / "half")
    assert rest.returncode == 0, rest.stderr
    assert summary(tmp_path / "rest")["restarted_from"] == str(tmp_path / "half")
    assert_same_fields(tmp_path / "full", tmp_path / "rest")


@pytest.mark.slow
@pytest.mark.mpi
def test_restart_on_two_ranks_from_a_serial_checkpoint(tmp_path):
    """The checkpoint is in the canonical order of the table: two ranks continue a serial run (to
    round-off, as two ranks agree with one: tests/test_mpi.py)."""
    assert run_cli("run", _scene(tmp_path, FULL), "--quiet", "--out", tmp_path / "full").returncode == 0
    assert run_cli("run", _scene(tmp_path, HALF, name="half"), "--quiet", "--out", tmp_path / "half").returncode == 0
    rest = run_cli("run", _scene(tmp_path, FULL), "--quiet", "--out", tmp_path / "rest",
                   "--restart", tmp_path / "half", ranks=2)
    assert rest.returncode == 0, rest.stderr
    with h5py.File(tmp_path / "full" / "fields.h5", "r") as fa, h5py.File(tmp_path / "rest" / "fields.h5", "r") as fb:
        assert np.array_equal(fa["mesh/topology"][()], fb["mesh/topology"][()])
        assert np.array_equal(fa["frame0/h"][()], fb["frame0/h"][()])        # restored, not recomputed
        for name in ("h", "R"):
            u, v = fa[f"frame1/{name}"][()], fb[f"frame1/{name}"][()]
            assert np.max(np.abs(u - v)) <= 1e-12 * np.abs(u).max(), name
    assert summary(tmp_path / "rest")["steps"] == summary(tmp_path / "full")["steps"]


def test_restart_refuses_another_scene_a_1d_checkpoint_and_a_damaged_one(tmp_path):
    assert run_cli("run", _scene(tmp_path, HALF, name="half"), "--quiet", "--out", tmp_path / "half").returncode == 0

    def refused(scene, folder, words: str, out: str):
        p = run_cli("run", scene, "--quiet", "--out", tmp_path / out, "--restart", folder)
        assert p.returncode == 2 and words in p.stderr and "Traceback" not in p.stderr, p.stderr
        assert p.stderr.count("fem: error:") == 1
        assert not (tmp_path / out).exists()

    refused(_scene(tmp_path, FULL, cell=2.5, name="other"), tmp_path / "half", "different model, table", "o1")
    refused(_scene(tmp_path, FULL), tmp_path, "no checkpoint", "o2")
    one_d = run_cli("run", OPEN_CELL, "--quiet", "--set", "mesh.cells=50", "--set", 'output.times=["0.5*t1"]',
                    "--out", tmp_path / "oned")
    assert one_d.returncode == 0, one_d.stderr
    refused(_scene(tmp_path, FULL), tmp_path / "oned", "written by a 1-D run", "o3")
    p = run_cli("run", OPEN_CELL, "--quiet", "--set", "mesh.cells=50", "--set", 'output.times=["0.5*t1", "t1"]',
                "--out", tmp_path / "o4", "--restart", tmp_path / "half")
    assert p.returncode == 2 and "written by a 2-D run" in p.stderr and "Traceback" not in p.stderr, p.stderr
    with h5py.File(tmp_path / "half" / "checkpoint.h5", "r+") as h5:       # one value changed
        h5["state/h"][3] += 1e-9
    refused(_scene(tmp_path, FULL), tmp_path / "half", "corrupt", "o5")


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_leaves_valid_outputs_and_the_run_continues_bitwise(sig, tmp_path, long_run):
    """Stopped by a signal between two output times, the run keeps a checkpoint at the step it
    reached; continued from there, it ends with the fields of a run that was never stopped."""
    scene = _scene(tmp_path, LONG)
    out = tmp_path / "run"
    proc = _start_and_wait(tmp_path, scene, "fields.h5", "checkpoint.h5", poll=0.1)
    time.sleep(0.3)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, stderr
    assert "interrupted by signal" in stderr and "Traceback" not in stderr
    s = summary(out)
    assert s["complete"] is False and 2.0 <= s["t_reached"] < 60.0, s["t_reached"]
    with h5py.File(out / "checkpoint.h5", "r") as h5:
        assert h5.attrs["t"] == s["t_reached"]
    with h5py.File(out / "fields.h5", "r") as h5:                    # valid and closed
        assert len([k for k in h5 if k.startswith("frame")]) == len(s["table"]["times"]) >= 1
    rest = run_cli("run", scene, "--quiet", "--out", tmp_path / "rest", "--restart", out)
    assert rest.returncode == 0, rest.stderr
    assert_same_fields(long_run, tmp_path / "rest")


@pytest.mark.slow
def test_kill_9_after_a_checkpoint_loses_nothing_and_resumes_bitwise(tmp_path, long_run):
    """SIGKILL after the first checkpoint: the dead run's folder is kept (it holds a valid checkpoint),
    and continuing it into the same --out gives the fields of an uninterrupted run, bit for bit."""
    from fem.open_cell import checkpoint

    scene = _scene(tmp_path, LONG)
    out = tmp_path / "run"
    proc = _start_and_wait(tmp_path, scene, "checkpoint.h5")
    time.sleep(0.3)
    assert proc.poll() is None, "the run finished before the kill"
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert not out.exists()
    stale = sorted(tmp_path.glob(".run.tmp-*"))
    assert len(stale) == 1 and checkpoint.valid_time(stale[0] / checkpoint.NAME) is not None
    again = run_cli("run", scene, "--quiet", "--out", out, "--restart", stale[0])
    assert again.returncode == 0, again.stderr
    assert sorted(tmp_path.glob(".run.tmp-*")) == []           # continued, then removed
    assert_same_fields(long_run, out)


@pytest.mark.slow
def test_a_signal_before_the_first_output_time_keeps_a_checkpoint(tmp_path, long_run):
    """Stopped before its first output time (here as soon as its output folder exists), the run
    still stops after one complete step, with a checkpoint, a valid fields.xdmf without frames and
    the summary marked incomplete; continued, it is the uninterrupted run."""
    scene = _scene(tmp_path, LONG)
    out = tmp_path / "run"
    proc = _start_and_wait(tmp_path, scene, "fields.xdmf", poll=0.01)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, stderr
    s = summary(out)
    assert s["complete"] is False and s["table"]["times"] == [] and 0 < s["t_reached"] < 2.0, s
    assert (out / "checkpoint.h5").is_file() and (out / "fields.xdmf").is_file()
    rest = run_cli("run", scene, "--quiet", "--out", tmp_path / "rest", "--restart", out)
    assert rest.returncode == 0, rest.stderr
    assert_same_fields(long_run, tmp_path / "rest")


def test_a_solver_failure_keeps_the_frames_and_the_last_checkpoint(tmp_path, monkeypatch):
    """A state that stops being finite (injected after t = 3) ends the run with one error, and the
    frames and checkpoint written before it are kept, marked incomplete, beside an existing --out."""
    from fem.table import scene as table_scene
    from fem.table import run as table_run
    from fem.core.errors import SolverError
    from fem.table.scheme import TableScheme

    rates = TableScheme.rates

    def broken(self, t, h, R, dh, dR, outflow=None):
        rates(self, t, h, R, dh, dR, outflow)
        if t > 3.0:
            dR[:] = np.nan
    monkeypatch.setattr(TableScheme, "rates", broken)
    sc = table_scene.load(_scene(tmp_path, LONG))
    (tmp_path / "out").mkdir()
    with pytest.raises(SolverError, match=r"non-finite value in field R(, h)? at step") as err:
        table_run.run(sc, out=tmp_path / "out", overwrite=True)
    failed = tmp_path / "out.failed"
    assert str(failed) in str(err.value)
    s = summary(failed)
    assert s["complete"] is False and "non-finite value in field R" in s["failure"] and s["table"]["times"] == [2.0]
    with h5py.File(failed / "checkpoint.h5", "r") as h5:
        assert h5.attrs["t"] == 2.0 and h5.attrs["frames"] == 1
    with h5py.File(failed / "fields.h5", "r") as h5:
        assert [k for k in h5 if k.startswith("frame")] == ["frame0"]
    assert list((tmp_path / "out").iterdir()) == []            # the old results untouched
