"""Shared helpers: run the CLI as a user would, build small scenes in-process."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
OPEN_CELL = REPO / "runs" / "open_cell.toml"

# tests/cross_release compares this release with the other one, so it needs the other
# release's root: `./dev test-matrix` builds that root and runs it (FEM_CROSS_RELEASE=1)
collect_ignore = [] if os.environ.get("FEM_CROSS_RELEASE") == "1" else ["cross_release"]


def cli_env() -> dict:
    env = dict(os.environ)
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1", PYTHONPATH=str(REPO))
    return env


def run_cli(*args, ranks: int | None = None, timeout: float = 900) -> subprocess.CompletedProcess:
    """`fem ARGS` as a user runs it, capturing its output.

    Serial calls run in this process (tests/in_process.py): a new interpreter costs 1.5-2 s of
    MPI_Init and DOLFINx import, and the suite makes about 150 of them.  `ranks` runs
    `mpirun -n ranks python -m fem ARGS`.  Tests of the process itself (its exit under a signal,
    kill -9, its environment) start their own subprocesses.
    """
    if not ranks:
        from in_process import run_fem

        return run_fem(*args, cwd=REPO)
    cmd = ["mpirun", "-n", str(ranks), "--oversubscribe", sys.executable, "-m", "fem", *map(str, args)]
    return subprocess.run(cmd, cwd=REPO, env=cli_env(), capture_output=True, text=True, timeout=timeout)


def summary(folder: Path) -> dict:
    return json.loads((Path(folder) / "summary.json").read_text())


def small_scene(cells=100, family="dg", degree=1, ts="ssp", cfl=0.5, times=("0.5*t1", "t1"), L=1000.0, **model):
    from fem import scene

    return scene.from_dict({"model": dict(model), "cell": {"L": L}, "mesh": {"cells": cells},
                            "scheme": {"family": family, "degree": degree, "ts": ts, "cfl": cfl},
                            "output": {"times": list(times)}})


@pytest.fixture
def tmp_out(tmp_path):
    return tmp_path / "out"
