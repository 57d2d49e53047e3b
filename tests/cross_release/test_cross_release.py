"""The two Debian releases against each other (run by `./dev test-matrix`, on the host).

`./dev test-matrix` runs the whole suite inside a root of the other release, then this
module on the host with FEM_CROSS_RELEASE=1.  Each test runs one side here and the other
inside the root (through `./dev shell-matrix`), in a folder of the checkout that both see.

* The same scene on the same mesh gives the same fields on DOLFINx 0.5.2 and 0.9.0, up to
  the round-off of FFCx's generated kernels (their operations are ordered differently).
* A checkpoint written on one release restarts on the other, and the continued run equals
  the uninterrupted runs of both releases.
"""
from __future__ import annotations

import json
import shlex
import shutil
import subprocess
import sys

import numpy as np
import pytest

from fem.core.fields import read_fields
from conftest import OPEN_CELL, REPO, cli_env, run_cli, summary

WORK = REPO / "results" / "cross_release"       # git-ignored; the root sees it at /fem/results/...
SMALL = ["--quiet", "--set", "mesh.cells=200"]
HALF, FULL = 'output.times=["0.5*t1", "t1"]', 'output.times=["0.5*t1", "t1", "t_exit", "t2"]'
SCHEMES = {"dg-p1-ssp": [], "supg-p1-cn": ["--set", 'scheme.family="supg"', "--set", 'scheme.ts="cn"']}
# relative to each field's largest value over the frames; measured: at most 1.5e-14 (see README)
CROSS_RTOL = 1e-13


def in_root(*args) -> subprocess.CompletedProcess:
    """`python -m fem ARGS` inside the other release's root, on the same checkout (at /fem)."""
    line = "/opt/fem-venv/bin/python -m fem " + " ".join(shlex.quote(_inside(a)) for a in args)
    return subprocess.run([str(REPO / "dev"), "shell-matrix", line], cwd=REPO, env=cli_env(),
                          capture_output=True, text=True, timeout=900)


def _inside(arg) -> str:
    s = str(arg)
    return "/fem" + s[len(str(REPO)):] if s.startswith(str(REPO)) else s


def root_release() -> str:
    proc = subprocess.run([str(REPO / "dev"), "shell-matrix",
                           "/opt/fem-venv/bin/python -c 'import dolfinx; print(dolfinx.__version__)'"],
                          cwd=REPO, env=cli_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def work():
    shutil.rmtree(WORK, ignore_errors=True)
    WORK.mkdir(parents=True)
    yield WORK


def field_difference(a, b) -> dict:
    """Largest |a − b| over the frames, relative to the field's largest |a|, per field."""
    fa, fb = read_fields(a), read_fields(b)
    assert fa["times"] == fb["times"] and np.array_equal(fa["x"], fb["x"])
    out = {}
    for name in ("R", "h_tilde"):
        scale = max(np.abs(u).max() for u in fa[name])
        out[name] = max(float(np.max(np.abs(u - v))) for u, v in zip(fa[name], fb[name])) / scale
    return out


def test_the_root_runs_the_other_release():
    import dolfinx

    other = root_release()
    assert other != dolfinx.__version__ and {other, dolfinx.__version__} == {"0.5.2", "0.9.0"}


@pytest.mark.parametrize("scheme", list(SCHEMES))
def test_same_fields_on_both_releases(scheme, work):
    """The delivered scene (500 cells, every output time to t_end) on both releases."""
    here, there = work / f"{scheme}-here", work / f"{scheme}-there"
    args = ["--quiet", *SCHEMES[scheme]]
    a = run_cli("run", OPEN_CELL, *args, "--out", here)
    b = in_root("run", OPEN_CELL, *args, "--out", there)
    assert a.returncode == 0 and b.returncode == 0, a.stderr + b.stderr
    diff = field_difference(here, there)
    sa, sb = summary(here), summary(there)
    (work / f"{scheme}-difference.json").write_text(json.dumps(
        {"fields": diff, "steps": [sa["steps"], sb["steps"]],
         "mass_balance": [sa["mass_balance"], sb["mass_balance"]]}, indent=1))
    sys.stderr.write(f"{scheme}: largest relative field difference between releases {diff}\n")
    assert sa["steps"] == sb["steps"]
    assert max(diff.values()) <= CROSS_RTOL, diff
    assert sb["mass_balance"] == pytest.approx(sa["mass_balance"], rel=1e-9, abs=1e-14)


@pytest.mark.parametrize("direction", ["here-to-there", "there-to-here"])
@pytest.mark.parametrize("scheme", list(SCHEMES))
def test_checkpoint_travels(scheme, direction, work):
    """Checkpoint at t1 on one release, continue to t2 on the other: equal to both releases'
    uninterrupted runs."""
    run_here = lambda *a: run_cli(*a)          # noqa: E731
    first, second = (run_here, in_root) if direction == "here-to-there" else (in_root, run_here)
    d = work / f"travel-{scheme}-{direction}"
    args = [*SMALL, *SCHEMES[scheme]]
    for proc in (first("run", OPEN_CELL, *args, "--set", HALF, "--out", d / "half"),
                 first("run", OPEN_CELL, *args, "--set", FULL, "--out", d / "full-first"),
                 second("run", OPEN_CELL, *args, "--set", FULL, "--out", d / "full-second"),
                 second("run", OPEN_CELL, *args, "--set", FULL, "--out", d / "continued",
                        "--restart", d / "half")):
        assert proc.returncode == 0, proc.stdout + proc.stderr
    for reference in ("full-second", "full-first"):
        diff = field_difference(d / reference, d / "continued")
        assert max(diff.values()) <= CROSS_RTOL, (reference, diff)
    s_cont, s_ref = summary(d / "continued"), summary(d / "full-second")
    assert s_cont["steps"] == s_ref["steps"]
    assert s_cont["mass_balance"] == pytest.approx(s_ref["mass_balance"], rel=1e-9, abs=1e-14)
