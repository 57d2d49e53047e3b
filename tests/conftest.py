"""Shared helpers: run the CLI as a user would, build small scenes in-process."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# the helper modules of the tests (tests/helpers: in-process runs, the fuzzer, the pvbatch scripts), and
# benchmarks/ for the benchmark scripts the tests load (their shared prologue, the reference stages)
sys.path.insert(0, str(REPO / "tests" / "helpers"))
sys.path.insert(0, str(REPO / "benchmarks"))
OPEN_CELL = REPO / "runs" / "open_cell.toml"
STRIP = REPO / "runs" / "strip30.toml"       # the 2-D scenes with an exact solution (the 30° strip, the cone)
CONE = REPO / "runs" / "cone40.toml"

# tests/cross_release compares this release with the other one, so it needs the other
# release's root: `./dev test-matrix` builds that root and runs it (FEM_CROSS_RELEASE=1)
collect_ignore = [] if os.environ.get("FEM_CROSS_RELEASE") == "1" else ["cross_release"]

# the tables' mesh cache (fem.table.mesh_cache) of this test session: one folder, made by the first
# process that loads this file and inherited by the xdist workers and the runs they start (its
# writes are atomic), never the user's ~/.cache
if "FEM_MESH_CACHE" not in os.environ:
    import atexit
    import shutil
    import tempfile

    os.environ["FEM_MESH_CACHE"] = tempfile.mkdtemp(prefix="fem-test-mesh-cache-")
    atexit.register(shutil.rmtree, os.environ["FEM_MESH_CACHE"], True)



def cli_env() -> dict:
    env = dict(os.environ)
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1", PYTHONPATH=str(REPO))
    return env


def run_cli(*args, ranks: int | None = None, timeout: float = 900, fresh: bool = False) -> subprocess.CompletedProcess:
    """`fem ARGS` as a user runs it, capturing its output.

    Serial calls run in this process (tests/helpers/in_process.py): a new interpreter costs 1.5-2 s of
    MPI_Init and DOLFINx import, and the suite makes about 150 of them.  `ranks` runs
    `mpirun -n ranks python -m fem ARGS`; two ranks run in the session's 2-rank server (`TwoRanks`,
    the same saving), unless `fresh`.  Tests of the process itself (its exit under a signal,
    kill -9, its environment) start their own subprocesses.
    """
    if not ranks:
        from in_process import run_fem

        return run_fem(*args, cwd=REPO)
    if ranks == 2 and not fresh:
        return _two_ranks().run([str(a) for a in args], cwd=REPO, env=cli_env(), timeout=timeout)
    cmd = ["mpirun", "-n", str(ranks), "--oversubscribe", sys.executable, "-m", "fem", *map(str, args)]
    return subprocess.run(cmd, cwd=REPO, env=cli_env(), capture_output=True, text=True, timeout=timeout)


class TwoRanks:
    """`mpirun -n 2 fem ARGS` through one long-lived 2-rank server (tests/helpers/mpi_server.py).

    Started on the first call, stopped when the session ends; a job that kills it or outlives its
    timeout ends it (the next call starts a new one).  The exit status is the first non-zero one of
    the ranks' (as mpirun's), stdout and stderr are rank 0's followed by rank 1's.
    """

    def __init__(self):
        self.proc = None
        self.folder = None
        self.n = 0

    def start(self, env: dict) -> None:
        import tempfile

        self.folder = Path(tempfile.mkdtemp(prefix="fem-test-mpi-server-"))
        self.n = 0
        self.log = open(self.folder / "mpirun.log", "w+")
        cmd = ["mpirun", "-n", "2", "--oversubscribe", sys.executable, str(REPO / "tests" / "helpers" / "mpi_server.py"),
               str(self.folder), str(os.getpid())]
        self.proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=self.log, stderr=subprocess.STDOUT)

    def stop(self) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self._write(self.folder / f"job-{self.n}.json", {"stop": True})
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()
        import shutil

        shutil.rmtree(self.folder, ignore_errors=True)
        self.proc = None

    @staticmethod
    def _write(path: Path, payload: dict) -> None:
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(payload))
        os.replace(tmp, path)

    def run(self, argv: list[str], cwd: Path, env: dict, timeout: float) -> subprocess.CompletedProcess:
        import time

        if self.proc is None or self.proc.poll() is not None:
            self.stop()
            self.start(env)
        n, self.n = self.n, self.n + 1
        self._write(self.folder / f"job-{n}.json", {"argv": argv, "cwd": str(cwd), "env": env})
        results = [self.folder / f"job-{n}.rank-{r}.json" for r in (0, 1)]
        deadline = time.monotonic() + timeout
        while not all(p.exists() for p in results):
            if self.proc.poll() is not None:           # the job ended the server: mpirun's own verdict
                self.log.seek(0)
                code, text = self.proc.returncode or 1, self.log.read()
                self.stop()
                return subprocess.CompletedProcess(["mpirun", "-n", "2", "fem", *argv], code, "", text)
            if time.monotonic() > deadline:
                self.proc.kill()
                self.stop()
                raise subprocess.TimeoutExpired(["mpirun", "-n", "2", "fem", *argv], timeout)
            time.sleep(0.002)
        out = [json.loads(p.read_text()) for p in results]
        code = next((o["code"] for o in out if o["code"]), 0)
        return subprocess.CompletedProcess(["mpirun", "-n", "2", "fem", *argv], code,
                                           "".join(o["stdout"] for o in out), "".join(o["stderr"] for o in out))


_TWO_RANKS = TwoRanks()


def _two_ranks() -> TwoRanks:
    return _TWO_RANKS


def pytest_sessionfinish(session, exitstatus):
    _TWO_RANKS.stop()


def summary(folder: Path) -> dict:
    return json.loads((Path(folder) / "summary.json").read_text())


def small_scene(cells=100, family="dg", degree=1, ts="ssp", cfl=0.5, times=("0.5*t1", "t1"), L=1000.0, **model):
    from fem.open_cell import scene

    return scene.from_dict({"model": dict(model), "cell": {"L": L}, "mesh": {"cells": cells},
                            "scheme": {"family": family, "degree": degree, "ts": ts, "cfl": cfl},
                            "output": {"times": list(times)}})


@pytest.fixture(scope="module")
def strip_ref():
    """The exact reference of the 30° strip (the open cell along it), as the work-precision report has it."""
    from fem.reports import convergence
    from fem.table import scene as table_scene

    return convergence.TableReference(table_scene.load(STRIP))


@pytest.fixture
def tmp_out(tmp_path):
    return tmp_path / "out"


# -- the tiers: `./dev test --quick` deselects the tests marked slow (each ≥ 1 s on a 2-core VM) ----
# module fixtures that are runs of a second or more: a test that needs one is slow too
SLOW_FIXTURES = {"delivered", "reference_4000", "strips", "poured", "rain", "strip_ref", "strip_fv", "serial_run",
                 "long_run", "open_cell_run"}


def pytest_collection_modifyitems(config, items):
    """Mark the tests that need a slow module fixture slow; then put the modules with the most slow tests
    first, each kept whole: `./dev test` hands whole modules to its workers (pytest-xdist, --dist
    loadscope, so that a module's fixtures are built once), and the longest modules first balance the
    workers best."""
    for item in items:
        if SLOW_FIXTURES & set(getattr(item, "fixturenames", ())) and not item.get_closest_marker("slow"):
            item.add_marker(pytest.mark.slow)
    slow = {}
    for item in items:
        if item.get_closest_marker("slow"):
            slow[item.module.__name__] = slow.get(item.module.__name__, 0) + 1
    first = {}
    for item in items:
        first.setdefault(item.module.__name__, len(first))
    items.sort(key=lambda item: (-slow.get(item.module.__name__, 0), first[item.module.__name__]))
