"""The fused explicit stage (fem.open_cell.fused_stage) against DOLFINx's assembler, and against the
hand-written reference loop of benchmarks/dg_p1_reference.py."""
from __future__ import annotations

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from fem.core import compat
from fem.open_cell import meshing
from fem.open_cell.discretisation import H_TILDE, R_FIELD, Discretisation
from fem.core.fields import read_fields
from fem.open_cell.scene import SceneError
from fem.open_cell.cell_stepper import OpenCellStepper
from conftest import OPEN_CELL, run_cli, small_scene, summary

REFERENCE = Path(__file__).resolve().parents[2] / "benchmarks" / "dg_p1_reference.py"


def _stepper(sc, vertices=None, assembler="dolfinx"):
    sc = dataclasses.replace(sc, scheme=dataclasses.replace(sc.scheme, assembler=assembler))
    x = meshing.scene_vertices(sc) if vertices is None else vertices
    disc = Discretisation(sc.open_cell(), compat.interval_mesh(MPI.COMM_WORLD, x), sc.scheme, {})
    disc.set_initial(0.0)
    return disc, OpenCellStepper(disc)


def _rates(stepper, values):
    """(u̇ and the outflow rate) of the stepper's right-hand side at the owned values."""
    X = stepper.X.duplicate()
    X.getArray()[: stepper.n] = values
    F = stepper.F.duplicate()
    (stepper._rhs_fused if stepper.fused else stepper._rhs)(stepper.ts, 0.0, X, F)
    return F.getArray().copy()


MODELS = {"saturated": {}, "interpolated": {"exchange": "interpolated", "xi_prime": 3.0},
          "power law": {"velocity": "power", "alpha": 1.5}, "constant": {"velocity": "constant", "v0": 3.0}}


@pytest.mark.parametrize("degree", [0, 1, 2])
@pytest.mark.parametrize("model", list(MODELS))
def test_fused_stage_equals_dolfinx_assembler(degree, model):
    """On a random non-uniform mesh and random states, with negative R values too (the
    interpolated forms clip them), u̇ and Q(R(0)) agree to 1e-14 of their size."""
    x = np.sort(np.concatenate([[0.0, 1000.0], np.random.default_rng(1).uniform(0, 1000, 37)]))
    from fem.open_cell import scene

    sc = scene.from_dict({"model": MODELS[model], "cell": {"R0": 1.0 if model == "interpolated" else 0.0},
                          "mesh": {"cells": 38}, "scheme": {"degree": degree, "cfl": 0.3 if degree == 2 else 0.5},
                          "output": {"times": ["t1"]}})
    disc, ref = _stepper(sc, x, "dolfinx")
    _, fast = _stepper(sc, x, "fused")
    assert fast.assembler == "fused" and ref.assembler == "dolfinx"
    rng = np.random.default_rng(2)
    for _ in range(3):
        values = rng.uniform(-0.5, 20.0, disc.n_owned)        # R + d > 0 for the power law
        a, b = _rates(ref, values), _rates(fast, values)
        scale = np.max(np.abs(a[: disc.n_owned]))
        assert np.max(np.abs(a[: disc.n_owned] - b[: disc.n_owned])) <= 1e-14 * scale
        if fast.owns_outflow:                     # Q(R(0)) from the functional ∫Q(R)ds at x = 0
            assert abs(a[disc.n_owned] - b[disc.n_owned]) <= 1e-14 * max(abs(a[disc.n_owned]), 1.0)


def test_fused_stage_is_the_reference_loop():
    """The hand-written DG-P1 loop of the benchmark computes the same operator (1e-13)."""
    spec = importlib.util.spec_from_file_location("dg_p1_reference", REFERENCE)
    reference = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = reference              # numba's cache finds the module by name
    spec.loader.exec_module(reference)
    x = np.sort(np.concatenate([[0.0, 1000.0], np.random.default_rng(3).uniform(0, 1000, 57)]))
    sc = small_scene(cells=58, degree=1)
    disc, fast = _stepper(sc, x, "fused")
    cells = {i: _sorted_cell_dofs(disc, i) for i in (H_TILDE, R_FIELD)}
    canonical = np.concatenate([cells[H_TILDE], cells[R_FIELD]], axis=1)        # (cells, 4)
    values = np.random.default_rng(4).uniform(0.0, 20.0, disc.n_owned)
    mine = _rates(fast, values)
    f = np.zeros(canonical.shape)
    m = disc.cell.model
    q0 = reference.stage(values[canonical], f, x, m.exchange.max_rate(), m.velocity.gamma, m.velocity.d)
    scale = np.max(np.abs(f))
    assert np.max(np.abs(mine[canonical] - f)) <= 1e-13 * scale
    assert abs(mine[disc.n_owned] - q0) <= 1e-13 * q0


def _sorted_cell_dofs(disc, field):
    V, to_W = disc.sub[field]
    cd = compat.cell_dofs(V, disc.ncells)
    order = np.argsort(compat.dof_x(V)[cd], axis=1)
    dofs = to_W[np.take_along_axis(cd, order, axis=1)]
    xc = compat.dof_x(V)[cd].min(axis=1)
    return dofs[np.argsort(xc)]


@pytest.mark.slow
def test_fused_run_equals_dolfinx_run(tmp_path):
    """The delivered scene on 300 cells: every frame to 1e-12 of the field's size, the same
    steps, and the mass balance at round-off with either assembler."""
    args = ["run", OPEN_CELL, "--quiet", "--set", "mesh.cells=300",
            "--set", 'output.times=["0.5*t1", "t1", "t2", "t_end"]']
    for a in ("fused", "dolfinx"):
        r = run_cli(*args, "--out", tmp_path / a, "--set", f'scheme.assembler="{a}"')
        assert r.returncode == 0, r.stderr
    s1, s2 = summary(tmp_path / "fused"), summary(tmp_path / "dolfinx")
    assert (s1["open_cell"]["assembler"], s2["open_cell"]["assembler"]) == ("fused", "dolfinx")
    assert s1["steps"] == s2["steps"]
    assert abs(s1["mass_balance"]) <= 1e-10
    a, b = read_fields(tmp_path / "fused"), read_fields(tmp_path / "dolfinx")
    for name in ("R", "h_tilde"):
        scale = max(np.max(np.abs(u)) for u in a[name])
        for u, v in zip(a[name], b[name]):
            assert np.max(np.abs(u - v)) <= 1e-12 * scale


def test_fused_needs_explicit_dg():
    from fem.open_cell import scene

    with pytest.raises(SceneError, match="assembler = 'fused' is the explicit DG"):
        scene.from_dict({"scheme": {"family": "supg", "ts": "cn", "assembler": "fused"}, "output": {"times": ["t1"]}})
    with pytest.raises(SceneError, match="scheme.assembler must be"):
        scene.from_dict({"scheme": {"assembler": "numba"}, "output": {"times": ["t1"]}})
    assert scene.from_dict({"scheme": {"ts": "cn"}, "output": {"times": ["t1"]}}).scheme.fused is False
    assert scene.from_dict({"output": {"times": ["t1"]}}).scheme.fused is True
