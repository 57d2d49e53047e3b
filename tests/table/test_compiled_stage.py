"""The fused R stage of a table (fem.table.compiled_stage) equals DOLFINx's assembler to 1e-14, on one
rank and on two (tests/helpers/table_stage_check.py holds the cases)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import table_stage_check as check

HELPERS = Path(__file__).resolve().parents[1] / "helpers"


def test_fused_table_stage_equals_dolfinx_assembler():
    """DG-P0 and DG-P1, vertex and cell direction, a disc with its open rim and a rotated rectangle
    with a wall (the interpolated flux at max(R, 0), with negative R values): dR/dt and the outflow
    of each open side agree to 1e-14 of their size, and dh/dt is the same."""
    found = check.differences()
    assert len(found) == 16
    for case, err, qerr in found:
        assert err <= check.TOLERANCE and qerr <= check.TOLERANCE, (case, err, qerr)


@pytest.mark.slow
@pytest.mark.mpi
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="no mpirun")
def test_fused_table_stage_equals_dolfinx_assembler_on_two_ranks():
    """The same on two ranks: each rank tabulates the facets it shares with a ghost triangle itself."""
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    p = subprocess.run(["mpirun", "-n", "2", "--oversubscribe", sys.executable, str(HELPERS / "table_stage_check.py")],
                       env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
