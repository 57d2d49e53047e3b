"""Failures without warning: kill -9 (stale folders, the lock, resuming), torn and damaged
checkpoints, a mesh file changed under a checkpoint, and restarts of methods with a history."""
from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from fem.open_cell import checkpoint
from fem.core.fields import read_fields
from conftest import OPEN_CELL, REPO, cli_env, run_cli

# a run of about 8 s (4 s of start-up) with a checkpoint at each of 30 output times
LONG = ["--quiet", "--set", "mesh.cells=400",
        "--set", "output.times=[" + ", ".join(f'"{k / 30:.4f}*t_end"' for k in range(1, 31)) + "]"]
SHORT = ["--quiet", "--set", "mesh.cells=100", "--set", 'output.times=["0.5*t1", "t1", "t2"]']


def _start(out, *extra):
    cmd = [sys.executable, "-m", "fem", "run", str(OPEN_CELL), *LONG, "--out", str(out), *extra]
    return subprocess.Popen(cmd, cwd=REPO, env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _digest(folder) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()


def _stale(out):
    return sorted(out.parent.glob(f".{out.name}.tmp-*"))


@pytest.mark.slow
def test_kill_9_at_random_moments_loses_nothing_and_resumes_bitwise(tmp_path):
    """SIGKILL at 4 moments (2 of them while a checkpoint is being written): --out holds the old
    results untouched (or, killed after its swap, the new complete ones); the dead run's folder is found; resuming from it (or, without a valid
    checkpoint, running again) gives the uninterrupted fields bitwise (explicit DG)."""
    out = tmp_path / "R"
    ref = run_cli("run", OPEN_CELL, *LONG, "--out", out)
    assert ref.returncode == 0, ref.stderr
    reference, digest = read_fields(out), _digest(out)
    rng = np.random.default_rng(12)
    moments = [("checkpoint", None)] * 2 + [("random", float(d)) for d in rng.uniform(3.0, 7.5, 2)]
    killed_mid_write = 0
    for kind, delay in moments:
        proc = _start(out, "--overwrite")
        deadline = time.time() + 60
        if kind == "checkpoint":                 # the moment the next checkpoint is being written
            while time.time() < deadline and proc.poll() is None and not list(
                    tmp_path.glob(".R.tmp-*/checkpoint.h5.tmp")):
                time.sleep(0.0005)
        else:
            time.sleep(delay)
        if proc.poll() is not None:              # finished before the kill: nothing to test this time
            proc.communicate()
            continue
        killed_mid_write += bool(list(tmp_path.glob(".R.tmp-*/checkpoint.h5.tmp")))
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=60)
        if _digest(out) != digest:               # killed after its swap into place: the new, complete run
            assert json.loads((out / "summary.json").read_text())["complete"] is True
            _assert_fields(reference, read_fields(out))
        stale = _stale(out)
        assert len(stale) <= 1
        t = checkpoint.valid_time(stale[0] / checkpoint.NAME) if stale else None
        if not stale:                            # killed before it made its folder: run it again
            again = run_cli("run", OPEN_CELL, *LONG, "--out", out, "--overwrite")
            assert again.returncode == 0, again.stderr
        elif t is None:
            again = run_cli("run", OPEN_CELL, *LONG, "--out", out, "--overwrite")
            assert again.returncode == 0 and "without a valid checkpoint" in again.stderr, again.stderr
        else:
            again = run_cli("run", OPEN_CELL, *LONG, "--out", out, "--overwrite", "--restart", stale[0])
            assert again.returncode == 0, again.stderr
            assert "died" not in again.stderr    # the folder it continues is not reported as stale
        assert _stale(out) == []                 # continued or removed: nothing is left behind
        _assert_fields(reference, read_fields(out))
        digest = _digest(out)
    assert killed_mid_write >= 1


def _assert_fields(reference, fields):
    assert fields["times"] == reference["times"]
    for name in ("R", "h_tilde"):
        for u, v in zip(reference[name], fields[name]):
            assert np.array_equal(u, v), name


def test_a_stale_folder_with_a_checkpoint_is_reported_and_kept(tmp_path):
    """The next run on --out says in one line how to continue the dead run, and keeps its folder."""
    out = tmp_path / "R"
    proc = _start(out)
    deadline = time.time() + 60
    while time.time() < deadline and not list(tmp_path.glob(".R.tmp-*/checkpoint.h5")):
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    stale = _stale(out)
    assert len(stale) == 1 and checkpoint.valid_time(stale[0] / checkpoint.NAME) is not None
    nxt = run_cli("run", OPEN_CELL, *SHORT, "--out", out)
    assert nxt.returncode == 0, nxt.stderr
    lines = [ln for ln in nxt.stderr.splitlines() if "died" in ln]
    assert len(lines) == 1 and f"--restart {stale[0]}" in lines[0]
    assert _stale(out) == stale


def test_two_runs_on_one_folder_are_refused_and_the_lock_dies_with_its_process(tmp_path):
    out = tmp_path / "R"
    first = _start(out)
    deadline = time.time() + 60
    while time.time() < deadline and not _stale(out):
        time.sleep(0.05)
    second = run_cli("run", OPEN_CELL, *SHORT, "--out", out, "--overwrite")
    assert second.returncode == 2 and f"another run (pid {first.pid}) is writing to" in second.stderr
    assert "Traceback" not in second.stderr
    first.send_signal(signal.SIGKILL)
    first.communicate(timeout=60)
    third = run_cli("run", OPEN_CELL, *SHORT, "--out", out, "--overwrite")
    assert third.returncode == 0, third.stderr


def _checkpoint(tmp_path, *extra):
    half = tmp_path / "half"
    r = run_cli("run", OPEN_CELL, "--quiet", "--set", "mesh.cells=100", "--set", 'output.times=["0.5*t1"]',
                *extra, "--out", half)
    assert r.returncode == 0, r.stderr
    return half


def _restart(tmp_path, half, *extra):
    return run_cli("run", OPEN_CELL, *SHORT, *extra, "--out", tmp_path / "rest", "--restart", half)


def _one_error_line(r, text):
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("fem: error:")]
    assert r.returncode == 2 and len(lines) == 1 and text in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_a_truncated_checkpoint_is_refused(tmp_path):
    half = _checkpoint(tmp_path)
    path = half / checkpoint.NAME
    with open(path, "rb+") as fh:
        fh.truncate(os.path.getsize(path) // 2)
    _one_error_line(_restart(tmp_path, half), "checkpoint")
    assert not (tmp_path / "rest").exists()


@pytest.mark.parametrize("dataset", ["state/R", "state/h_tilde", "record/Q0"])
def test_a_bit_flip_in_a_checkpoint_is_refused(tmp_path, dataset):
    import h5py

    half = _checkpoint(tmp_path)
    path = half / checkpoint.NAME
    with h5py.File(path, "r") as h5:
        offset = h5[dataset].id.get_offset()
        size = h5[dataset].id.get_storage_size()
    assert offset is not None and size > 0
    with open(path, "rb+") as fh:
        fh.seek(offset + size // 2)
        byte = fh.read(1)
        fh.seek(offset + size // 2)
        fh.write(bytes([byte[0] ^ 0x10]))
    _one_error_line(_restart(tmp_path, half), "is corrupt: its checksum does not match")


def test_a_mesh_file_changed_under_its_checkpoint_is_refused(tmp_path):
    """The restart key holds a hash of the vertices, not the mesh file's path."""
    import meshio

    mesh = tmp_path / "cell.xdmf"
    x = np.linspace(0.0, 1000.0, 101)
    cells = [("line", np.stack([np.arange(100), np.arange(1, 101)], axis=1))]
    meshio.write(mesh, meshio.Mesh(np.stack([x, 0 * x], axis=1), cells))
    half = _checkpoint(tmp_path, "--set", f'mesh.file="{mesh}"')
    same = _restart(tmp_path, half, "--set", f'mesh.file="{mesh}"')
    assert same.returncode == 0, same.stderr
    y = x.copy()
    y[50] += 1.0                                    # one vertex moved, same file, same path
    meshio.write(mesh, meshio.Mesh(np.stack([y, 0 * y], axis=1), cells))
    moved = run_cli("run", OPEN_CELL, *SHORT, "--set", f'mesh.file="{mesh}"', "--out", tmp_path / "rest2",
                    "--restart", half)
    _one_error_line(moved, "different model, cell, mesh or scheme")


@pytest.mark.parametrize("ts", ["bdf"])
def test_a_method_with_a_history_is_refused_a_restart(tmp_path, ts):
    opts = ["--set", 'scheme.family="supg"', "--set", f'scheme.ts="{ts}"']
    half = _checkpoint(tmp_path, *opts)
    _one_error_line(_restart(tmp_path, half, *opts), "carries the history of earlier steps")


def test_a_complete_checkpoint_writes_its_outputs_again(tmp_path):
    """A run killed while writing its last outputs has a checkpoint with every output time:
    restarting from it finishes the run, with the same fields."""
    done = tmp_path / "done"
    assert run_cli("run", OPEN_CELL, *SHORT, "--out", done).returncode == 0
    again = run_cli("run", OPEN_CELL, *SHORT, "--out", tmp_path / "again", "--restart", done)
    assert again.returncode == 0, again.stderr
    a, b = read_fields(done), read_fields(tmp_path / "again")
    assert a["times"] == b["times"]
    for name in ("R", "h_tilde"):
        assert all(np.array_equal(u, v) for u, v in zip(a[name], b[name]))


def _descendants(pid: int) -> list[int]:
    """The processes below pid (from /proc)."""
    children: dict[int, list[int]] = {}
    for stat in os.listdir("/proc"):
        if stat.isdigit():
            try:
                ppid = int(open(f"/proc/{stat}/stat").read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(stat))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _lock_holders(path) -> list[str]:
    """The processes that hold a flock on `path` (from /proc/locks), with their state and command."""
    try:
        inode = os.stat(path).st_ino
    except FileNotFoundError:
        return []
    out = []
    for line in open("/proc/locks").read().splitlines():
        parts = line.split()
        if len(parts) > 5 and parts[1] == "FLOCK" and parts[5].rsplit(":", 1)[-1] == str(inode):
            pid = parts[4]
            try:
                cmd = open(f"/proc/{pid}/cmdline", "rb").read().replace(b"\0", b" ").decode(errors="replace")
                state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
            except OSError:
                cmd, state = "?", "gone"
            out.append(f"pid {pid} ({state}): {cmd[:200]}")
    return out


def _alive(pid: int) -> bool:
    """A process that still runs (not gone, not a zombie)."""
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.mpi
@pytest.mark.slow
def test_killing_one_rank_ends_the_other_and_marks_nothing_complete(tmp_path):
    """SIGKILL to one rank of a 2-rank run: the whole run ends within 60 s with a non-zero status and
    the launcher's message, --out is never committed, and the next run reports what was left."""
    out = tmp_path / "R"
    cmd = ["mpirun", "-n", "2", "--oversubscribe", sys.executable, "-m", "fem", "run", str(OPEN_CELL), *LONG,
           "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=REPO, env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not list(tmp_path.glob(".R.tmp-*/checkpoint.h5")):
        time.sleep(0.05)
    ranks = [p for p in _descendants(proc.pid) if b"fem" in open(f"/proc/{p}/cmdline", "rb").read()]
    assert len(ranks) == 2
    os.kill(ranks[-1], signal.SIGKILL)
    t0 = time.time()
    _, stderr = proc.communicate(timeout=60)
    assert time.time() - t0 < 60 and proc.returncode != 0
    assert "signal 9" in stderr or "Killed" in stderr or "killed" in stderr, stderr
    assert not out.exists()                          # nothing is marked complete
    gone = time.time() + 10
    while time.time() < gone and any(_alive(p) for p in ranks):
        time.sleep(0.1)
    assert not any(_alive(p) for p in ranks)         # no rank is left waiting in a collective
    lock = tmp_path / ".R.lock"                      # (the kernel may drop a dead rank's lock a moment later)
    free = time.time() + 30
    while time.time() < free and _lock_holders(lock):
        time.sleep(0.1)
    assert not _lock_holders(lock), _lock_holders(lock)
    nxt = run_cli("run", OPEN_CELL, *SHORT, "--out", out)
    assert nxt.returncode == 0 and "died" in nxt.stderr, nxt.stderr
