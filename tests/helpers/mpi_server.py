"""Two MPI ranks that run `fem ARGS` in-process, one job after another: the tests' `mpirun -n 2 fem`.

A new `mpirun -n 2 python -m fem` costs about 2.5 s before its first step (two interpreters, MPI_Init,
the DOLFINx import, the JIT modules loaded), and the suite's 2-rank tier makes about thirty of
them.  `run_cli(..., ranks=2)` (tests/conftest.py) hands its job to this server instead: it is
started once per test session as

    mpirun -n 2 python mpi_server.py FOLDER PARENT_PID

Each rank polls FOLDER for `job-N.json` (N = 0, 1, ...; written atomically by the client), runs
`cli.main(argv)` in that job's working directory and environment (with the variables mpirun
set for the rank) exactly as a serial in-process call
does (tests/helpers/in_process.py: stdout and stderr captured, loggers and PETSc options put back), and
writes `job-N.rank-K.json` with its exit status, stdout and stderr.  An exception that escapes
cli.main is reported as a subprocess would report it: its traceback on stderr and exit status 1.
The ranks wait by sleeping, not in an MPI call, so an idle server takes no core from the test
process.  It stops on a job {"stop": true}, or when PARENT_PID is gone.
"""
from __future__ import annotations

import json
import os
import sys
import time
import traceback
from pathlib import Path

MPIRUN_PREFIXES = ("OMPI_", "PMIX_", "OPAL_", "PRTE_", "ORTE_", "HYDRA_", "PMI_", "MPI_")

def _parent_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _write_atomically(path: Path, payload: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(payload))
    os.replace(tmp, path)


def serve(folder: Path, parent: int) -> None:
    from mpi4py import MPI

    import in_process

    rank = MPI.COMM_WORLD.rank
    _write_atomically(folder / f"ready.rank-{rank}.json", {"pid": os.getpid()})
    n = 0
    while True:
        job_file = folder / f"job-{n}.json"
        while not job_file.exists():
            if not _parent_alive(parent):
                return
            time.sleep(0.002)
        job = json.loads(job_file.read_text())
        if job.get("stop"):
            return
        saved_env = dict(os.environ)
        os.environ.clear()
        os.environ.update(job["env"])
        for key, value in saved_env.items():           # what mpirun gave this rank (its rank among them)
            if key.startswith(MPIRUN_PREFIXES) and key not in job["env"]:
                os.environ[key] = value
        try:
            proc = in_process.run_fem(*job["argv"], cwd=job["cwd"])
            result = {"code": proc.returncode, "stdout": proc.stdout, "stderr": proc.stderr}
        except BaseException:                          # a traceback, as the process would print it
            result = {"code": 1, "stdout": "", "stderr": traceback.format_exc()}
        finally:
            os.environ.clear()
            os.environ.update(saved_env)
        _write_atomically(folder / f"job-{n}.rank-{rank}.json", result)
        n += 1


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    serve(Path(sys.argv[1]), int(sys.argv[2]))
