"""The compiled R stages of a table equal DOLFINx's assembly of their forms (the fused DG stage to 1e-14, the finite
volume to 1e-12), on one rank and on two (tests/helpers/table_stage_check.py holds the cases)."""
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


def test_finite_volume_stage_equals_dolfinx_assembly_of_its_form():
    """The finite volume (fem.table.finite_volume): its compiled stage against DOLFINx's assembly of
    `layer_form` (the reconstruction as a DG-P1 field, the one-point rule on the facets), both directions,
    a disc and a rotated rectangle with a wall, R with negative values: to 1e-12, the outflow too."""
    found = check.fv_differences()
    assert len(found) == 4
    for case, err, qerr in found:
        assert err <= check.FV_TOLERANCE and qerr <= check.FV_TOLERANCE, (case, err, qerr)


@pytest.mark.slow
@pytest.mark.mpi
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="no mpirun")
def test_fused_table_stage_equals_dolfinx_assembler_on_two_ranks():
    """The same on two ranks, for both stages: each rank tabulates the facets it shares with a ghost triangle
    itself; the finite volume sends its owned triangles' gradients to the ghosts."""
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    p = subprocess.run(["mpirun", "-n", "2", "--oversubscribe", sys.executable, str(HELPERS / "table_stage_check.py")],
                       env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
