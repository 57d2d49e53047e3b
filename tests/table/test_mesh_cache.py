"""The tables' mesh cache (fem.table.mesh_cache): a cached table is the meshed one bit for bit; a
changed table is a miss; a cache that cannot be read or written is reported and nothing is lost."""
from __future__ import annotations

import logging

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


def test_a_changed_table_is_a_miss(cache):
    geometry.build(LSHAPE, MPI.COMM_WORLD)
    for other in (TableSpec(shape="lshape", size=(40.0,), cell_size=3.5, walls=("side2", "side5")),
                  TableSpec(shape="lshape", size=(40.0,), cell_size=4.0, walls=("side2",)),
                  TableSpec(shape="lshape", size=(40.0,), cell_size=4.0, walls=("side2", "side5"), angle=10.0)):
        geometry.build(other, MPI.COMM_WORLD)
    assert len(list(cache.glob("*.npz"))) == 4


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
