"""The tables' mesh cache (fem.table.mesh_cache): a cached table is the meshed one bit for bit; a
changed table is a miss; a cache that cannot be read or written is reported and nothing is lost."""
from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from fem.table import geometry, mesh_cache
from fem.table.geometry import TableSpec

LSHAPE = TableSpec(shape="lshape", size=(40.0,), cell_size=4.0, walls=("side2", "side5"))


def _mesh_data(spec):
    """Everything of the built mesh a run reads: coordinates, triangles, tagged edges."""
    from fem.core import compat

    mesh, tags = geometry.build(spec, MPI.COMM_WORLD)
    x = compat.cell_vertex_coordinates(mesh)
    return {"x": mesh.geometry.x.copy(), "cells": x.copy(), "tag_indices": tags.indices.copy(),
            "tag_values": tags.values.copy()}


def _same(a, b):
    for k in a:
        assert a[k].shape == b[k].shape and np.array_equal(a[k], b[k]), k


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(mesh_cache.ENV, str(tmp_path / "meshes"))
    return tmp_path / "meshes"


def test_a_cached_table_equals_a_meshed_one_bit_for_bit(cache, monkeypatch, caplog):
    caplog.set_level(logging.INFO, logger="fem.table.mesh_cache")
    monkeypatch.setenv(mesh_cache.ENV, "off")
    uncached = _mesh_data(LSHAPE)
    assert not cache.exists()
    monkeypatch.setenv(mesh_cache.ENV, str(cache))
    meshed = _mesh_data(LSHAPE)
    files = list(cache.glob("*.npz"))
    assert len(files) == 1 and "mesh cached" in caplog.text
    caplog.clear()
    cached = _mesh_data(LSHAPE)
    assert "mesh read from the cache" in caplog.text
    _same(uncached, meshed)
    _same(meshed, cached)
    assert set(np.unique(cached["tag_values"])) == {1, 2, 3, 4, 5, 6}     # every side keeps its number


def test_a_changed_table_is_a_miss_and_its_walls_are_not_in_the_key(cache):
    geometry.build(LSHAPE, MPI.COMM_WORLD)
    for other in (TableSpec(shape="lshape", size=(40.0,), cell_size=3.5, walls=("side2", "side5")),
                  TableSpec(shape="lshape", size=(44.0,), cell_size=4.0, walls=("side2", "side5")),
                  TableSpec(shape="lshape", size=(40.0,), cell_size=4.0, walls=("side2", "side5"), angle=10.0)):
        geometry.build(other, MPI.COMM_WORLD)
    assert len(list(cache.glob("*.npz"))) == 4
    geometry.build(TableSpec(shape="lshape", size=(40.0,), cell_size=4.0), MPI.COMM_WORLD)   # sides by number
    assert len(list(cache.glob("*.npz"))) == 4
    assert mesh_cache.path_of(LSHAPE, "gmsh 4.8.4, abc") != mesh_cache.path_of(LSHAPE, "gmsh 4.8.5, abc")
    assert mesh_cache.path_of(LSHAPE, "gmsh 4.8.4, abc") != mesh_cache.path_of(LSHAPE, "gmsh 4.8.4, abd")


@pytest.mark.parametrize("damage", ["truncated", "another table's"])
def test_an_unreadable_cache_is_reported_and_the_table_meshed_again(cache, damage, caplog):
    first = _mesh_data(LSHAPE)
    (path,) = cache.glob("*.npz")
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    else:
        other = TableSpec(shape="lshape", size=(40.0,), cell_size=5.0)
        geometry.build(other, MPI.COMM_WORLD)
        (other_path,) = set(cache.glob("*.npz")) - {path}
        path.write_bytes(other_path.read_bytes())
    caplog.set_level(logging.INFO, logger="fem.table.mesh_cache")
    again = _mesh_data(LSHAPE)
    assert "cannot be read" in caplog.text and "meshing the table again" in caplog.text
    _same(first, again)
    caplog.clear()
    _mesh_data(LSHAPE)                                   # the file was written again, whole
    assert "mesh read from the cache" in caplog.text


def test_a_folder_that_cannot_be_written_is_reported_and_the_run_goes_on(tmp_path, monkeypatch, caplog):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    monkeypatch.setenv(mesh_cache.ENV, str(blocker / "meshes"))
    caplog.set_level(logging.WARNING, logger="fem.table.mesh_cache")
    got = _mesh_data(LSHAPE)
    assert "could not be cached" in caplog.text
    monkeypatch.setenv(mesh_cache.ENV, "off")
    _same(_mesh_data(LSHAPE), got)


def _built(tmp_path: Path, way: str, ranks: int | None) -> dict:
    """Each rank's mesh data from tests/helpers/table_mesh_check.py, built `way` in a process of its own."""
    helper = Path(__file__).resolve().parents[1] / "helpers" / "table_mesh_check.py"
    cmd = [sys.executable, str(helper), way, str(tmp_path / way)]
    if ranks:
        cmd = ["mpirun", "-n", str(ranks), "--oversubscribe", *cmd]
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    return dict(np.load(tmp_path / f"{way}.npz"))


def _same_as_model_to_mesh(tmp_path, ranks):
    ours, theirs = _built(tmp_path, "fem", ranks), _built(tmp_path, "gmshio", ranks)
    assert ours.keys() == theirs.keys() == {f"{n}_{k}" for n in ("lshape", "disc") for k in ("cells", "facets")}
    for k in ours:
        assert len(ours[k]) and np.array_equal(ours[k], theirs[k]), k


@pytest.mark.slow
def test_the_mesh_is_model_to_mesh_s_on_one_rank(tmp_path):
    """fem builds the mesh from gmsh's arrays (compat.triangle_mesh); dolfinx.io.gmshio.model_to_mesh of the
    same gmsh model gives the same triangles (their vertices' coordinates, in their order) and tagged facets,
    bit for bit (an L-shape, a disc)."""
    _same_as_model_to_mesh(tmp_path, None)


@pytest.mark.slow
@pytest.mark.mpi
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="no mpirun")
def test_the_mesh_is_model_to_mesh_s_on_two_ranks(tmp_path):
    """The same global mesh on two ranks (gathered in a canonical order: DOLFINx's partition itself varies
    from run to run there)."""
    _same_as_model_to_mesh(tmp_path, 2)


def test_small_tables_are_meshed_directly():
    """Below 4·10⁵ estimated triangles gmsh meshes the table at its cell (no refinement): every delivered
    scene, and the large cone of 164 160 triangles."""
    from fem.table import scene as table_scene

    root = Path(__file__).resolve().parents[2]
    for path in sorted((root / "runs").glob("*.toml")):
        sc = table_scene.load(path) if "[table]" in path.read_text() else None
        if sc is not None:
            assert geometry.refinements(sc.table) == 0, path
    assert geometry.refinements(TableSpec(shape="disc", size=(300.0,), cell_size=2.0)) == 0
    assert geometry.refinements(TableSpec(shape="disc", size=(300.0,), cell_size=0.8087)) == 2


@pytest.mark.slow
def test_a_large_table_is_meshed_coarser_and_refined(monkeypatch):
    """A disc of radius 50 at cell 0.17 (6.3·10⁵ triangles estimated): meshed at 0.68 and refined twice, so
    the count is the estimate's (within 5%), the rim's nodes lie on the circle, every boundary edge is
    tagged, and the triangles are as well shaped as gmsh's own: the smallest radius ratio ≥ 0.7 and the
    smallest inscribed radius ≥ 0.2 cell (measured 0.838 and 0.208; equilateral: 1 and 0.29; the same
    disc meshed directly at 0.34: 0.833 and 0.189; the disc of 10⁶ triangles meshed directly: 0.754 and
    0.202)."""
    monkeypatch.setenv(mesh_cache.ENV, "off")
    spec = TableSpec(shape="disc", size=(50.0,), cell_size=0.17)
    assert geometry.refinements(spec) == 2
    a = geometry._mesh_arrays(spec)
    estimate = 2.31 * np.pi * 50.0 ** 2 / 0.17 ** 2
    assert abs(len(a.cells) / estimate - 1) < 0.05, len(a.cells)
    rim = np.unique(a.facets)
    assert np.allclose(np.hypot(a.x[rim, 0], a.x[rim, 1]), 50.0, rtol=0, atol=1e-11)
    assert len(a.facets) == len(rim) and set(a.facet_values.tolist()) == {1}      # one closed, tagged rim
    x = a.x[a.cells]
    e = [np.linalg.norm(x[:, (k + 1) % 3] - x[:, (k + 2) % 3], axis=1) for k in range(3)]
    area = 0.5 * np.abs((x[:, 1, 0] - x[:, 0, 0]) * (x[:, 2, 1] - x[:, 0, 1]) - (x[:, 2, 0] - x[:, 0, 0]) * (x[:, 1, 1] - x[:, 0, 1]))
    r_in = 2 * area / (e[0] + e[1] + e[2])
    ratio = 2 * r_in / (e[0] * e[1] * e[2] / (4 * area))
    assert ratio.min() >= 0.7 and r_in.min() >= 0.2 * 0.17, (ratio.min(), r_in.min() / 0.17)
