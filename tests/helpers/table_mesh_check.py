"""One way of building a table's mesh, written out for tests/table/test_mesh_cache.py to compare (run it
under mpirun): `table_mesh_check.py fem|gmshio OUT` builds the L-shape and the disc with fem's path
(fem.table.geometry.build: gmsh's arrays, compat.triangle_mesh) or with dolfinx.io.gmshio.model_to_mesh
on the same gmsh model, and saves the whole mesh in a canonical order (`canonical`) to OUT.npz.""" 
from __future__ import annotations

import os
import sys

import numpy as np
from mpi4py import MPI

os.environ["FEM_MESH_CACHE"] = "off"

from fem.core import compat  # noqa: E402
from fem.table import geometry  # noqa: E402
from fem.table.geometry import TableSpec  # noqa: E402

SPECS = {"lshape": TableSpec(shape="lshape", size=(40.0,), cell_size=3.0, walls=("side2",)),
         "disc": TableSpec(shape="disc", size=(20.0,), cell_size=2.0)}


def build(way: str, spec: TableSpec, comm):
    if way == "fem":
        return geometry.build(spec, comm)
    from dolfinx.io import gmshio

    gmsh = geometry._gmsh()
    gmsh.model.add("reference")
    if comm.rank == 0:
        geometry._gmsh_model(spec, gmsh)
    if compat.BASIX_UFL:
        partitioner = compat._mesh.create_cell_partitioner(compat._mesh.GhostMode.shared_facet) if comm.size > 1 else None
        mesh, _, tags = gmshio.model_to_mesh(gmsh.model, comm, 0, gdim=2, partitioner=partitioner)
    else:
        mesh, _, tags = gmshio.model_to_mesh(gmsh.model, comm, 0, gdim=2)
    gmsh.model.remove()
    return mesh, tags


def canonical(mesh, tags, comm) -> dict:
    """The whole mesh, whatever its partition (DOLFINx's varies from run to run on several ranks): every
    owned triangle's vertex coordinates in its own vertex order, and every tagged facet's end points
    (ordered) with its tag, gathered on rank 0 and sorted."""
    owned = compat.owned_cells(mesh)
    cells = compat.cell_vertex_coordinates(mesh)[:owned].reshape(owned, -1)
    ends = np.sort(compat.facet_vertices(mesh, tags.indices).reshape(len(tags.indices), 2, -1), axis=1)
    facets = np.column_stack([ends.reshape(len(tags.indices), -1), tags.values])
    parts = [comm.gather(a, root=0) for a in (cells, facets)]          # every rank sends
    if comm.rank != 0:
        return {}
    cells, facets = (np.concatenate(p) for p in parts)
    return {"cells": cells[np.lexsort(cells.T[::-1])], "facets": np.unique(facets, axis=0)}


if __name__ == "__main__":
    way, out = sys.argv[1], sys.argv[2]
    comm = MPI.COMM_WORLD
    data = {}
    for name in sys.argv[3:] or SPECS:
        mesh, tags = build(way, SPECS[name], comm)
        data.update({f"{name}_{k}": v for k, v in canonical(mesh, tags, comm).items()})
    if comm.rank == 0:
        np.savez(f"{out}.npz", **data)
