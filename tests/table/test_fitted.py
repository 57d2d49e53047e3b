"""The fitted Hamiltonian (fem.table.fitted, `scheme.hamiltonian = "fitted"`) on whole runs: the cone's
imprint and error against the radial reduction, side by side with the default, the strip, and the
poured disc's equilibrium.

(Its Hamilton–Jacobi properties, ridge, valley and the unbiased |∇h| of a cone, are in
tests/table/test_hamilton_jacobi.py; serial against two ranks in tests/test_mpi.py.)
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from mpi4py import MPI

from fem.table import exact as exact2d


def _cone_run(method: str) -> dict:
    """runs/cone40.toml at 38 cells per radius with the report's method (fem.reports.convergence): its
    errors, and the imprint's largest median and worst ring over the output times."""
    import fem
    from fem.reports import convergence

    ref = convergence.TableReference(fem.load_scene("runs/cone40.toml"))
    assert len(ref.times) == 4
    return convergence._table_fe_run(ref, convergence.TABLE_METHODS[method], 38, ref.times, MPI.COMM_WORLD)


@pytest.mark.slow
def test_fitted_hamiltonian_removes_the_cone_imprint():
    """runs/cone40.toml at 38 cells per radius (1.05 d), the finite volume, to its last output time
    (t₂ + (t_end − t₂)/4): with the fitted Hamiltonian the imprint (fem.table.imprint) is at most 3% in
    the median ring and 10% in the worst at every output time (measured 1.65% and 8.84%), where the
    default's is 9.97% and 22.5%; the largest rel. L1 error of R over the output times is 0.42%
    (the default's 2.10%), and R at t₁ 0.28% (0.71%)."""
    fitted, default = _cone_run("fv-fitted"), _cone_run("fv-muscl")
    assert fitted["imprint_median"] <= 0.03 and fitted["imprint_worst"] <= 0.10, fitted
    assert default["imprint_median"] > 0.05                         # the measure sees the default's spokes
    assert fitted["rel_l1_R_full"] <= 0.005 and fitted["rel_l1_R_full"] < 0.25 * default["rel_l1_R_full"]
    assert fitted["rel_l1_R"] < 0.5 * default["rel_l1_R"]
    assert abs(fitted["mass_balance"]) <= 1e-10


@pytest.mark.slow
def test_fitted_hamiltonian_on_the_strip():
    """The 30° strip with the finite volume: R within 1% of the open cell at t₁ and t₂ on cells of
    2.5 d and 1.25 d (measured 0.69/0.84% and 0.49/0.53%; the default: 0.45/0.23% and 0.21/0.14%: on the
    strip the fitted Hamiltonian is the worse one, docs/2d.md)."""
    for cell in (2.5, 1.25):
        sc = exact2d.strip_scene(30.0, cell, layer="fv")
        sc = dataclasses.replace(sc, scheme=dataclasses.replace(sc.scheme, hamiltonian="fitted"))
        result, err = exact2d.strip_errors(sc)
        assert abs(result.summary["mass_balance"]) <= 1e-10
        assert np.all(err[:, 0] <= 0.01), (cell, err)


@pytest.mark.slow
def test_fitted_hamiltonian_at_the_poured_equilibrium():
    """The poured disc of fem.table.exact.poured_scene (20 d, cell 2 d, the interpolated exchange) with
    the fitted Hamiltonian: h = θ_n (L − r) to 2% (measured 4.9e-4; the default 1.4e-3), Q(R) = F/(2πr)
    to 7.5% (measured 7.1%; the default 8.5%), the outflow equal to the input to 1e-3, and well-balanced:
    continued for t = L/(Γd), h and R move by ≤ 1e-6 (measured 3.0e-8 and 3.3e-7)."""
    from fem.table import run as table_run

    sc = exact2d.poured_scene()
    sc = dataclasses.replace(sc, scheme=dataclasses.replace(sc.scheme, hamiltonian="fitted"))
    r = table_run.run(sc)
    assert abs(r.summary["mass_balance"]) <= 1e-10 and r.summary["table"]["min_R_rel"] >= -1e-12
    eq = exact2d.poured_equilibrium(r, source_radius=4.0)
    assert eq["rel_l1_h"] <= 0.02 and eq["rel_l1_Q"] <= 0.075, eq
    assert abs(eq["outflow_over_F_minus_1"]) <= 1e-3, eq
    drift = exact2d.equilibrium_drift(r, duration=20.0)
    assert drift["drift_h"] <= 1e-6 and drift["drift_R"] <= 1e-6, drift


@pytest.mark.slow
def test_the_poured_scene_meets_its_flux_with_the_fitted_hamiltonian():
    """runs/pour_disc.toml (50 d, cell 2.5 d, to t = 1600), which chooses the fitted Hamiltonian: at its
    equilibrium Q(R) = F/(2πr) to 5% (measured 3.6%; the default Hamiltonian 6.8%), h = θ_n (L − r) to
    2% (measured 4.2e-5), the outflow equal to F to 1e-3 (1.2e-8); balance and sign."""
    from pathlib import Path

    from fem.table import run as table_run, scene as table_scene

    sc = table_scene.load(Path(__file__).resolve().parents[2] / "runs" / "pour_disc.toml")
    assert sc.scheme.hamiltonian == "fitted"
    r = table_run.run(sc)
    assert abs(r.summary["mass_balance"]) <= 1e-10 and r.summary["table"]["min_R_rel"] >= -1e-12
    eq = exact2d.poured_equilibrium(r, source_radius=6.0)
    assert eq["rel_l1_Q"] <= 0.05 and eq["rel_l1_h"] <= 0.02, eq
    assert abs(eq["outflow_over_F_minus_1"]) <= 1e-3, eq
