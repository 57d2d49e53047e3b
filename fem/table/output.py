"""The table's outputs: the canonical gathered order of vertices and triangles (any number of ranks
writes the same file), fields.xdmf for ParaView, summary.json and outflow.csv."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _write_outputs(path: Path, result, surf) -> None:
    """summary.json and outflow.csv (rank 0)."""
    from fem.core import output as io

    io.write_json(path / "summary.json", result.summary)
    t = np.asarray(result.outflow_t)
    q = np.asarray(result.outflow_q)
    keep = np.unique(np.linspace(0, len(t) - 1, min(len(t), result.scene.output.records)).astype(int))
    names = [surf.sides.names[k] for k in surf.sides.open_tags]
    with open(path / "outflow.csv", "w") as fh:
        fh.write(",".join(["t"] + [f"outflow_{n}" for n in names]) + "\n")
        for i in keep:
            fh.write(",".join([repr(float(t[i]))] + [repr(float(v)) for v in q[i]]) + "\n")


class CanonicalTable:
    """The owned vertices and triangles of every rank, gathered on rank 0 in an order that does not
    depend on the partition: vertices sorted by (x, y), each triangle counter-clockwise from its
    smallest vertex, triangles sorted by their vertices.  So one rank and two write the same file."""

    def __init__(self, surf):
        comm = surf.comm
        im = surf.Vh.dofmap.index_map
        owned_n = im.size_local
        glob = np.concatenate([np.arange(owned_n, dtype=np.int64) + im.local_range[0],
                               np.asarray(im.ghosts, dtype=np.int64)])
        parts = comm.gather((surf.X[:owned_n], glob[:owned_n], glob[surf.cells_h]), root=0)
        self.comm, self.surf = comm, surf
        if comm.rank != 0:
            return
        self.vertex_counts = [len(p_[0]) for p_ in parts]
        self.cell_counts = [len(p_[2]) for p_ in parts]
        X = np.concatenate([p[0] for p in parts])
        G = np.concatenate([p[1] for p in parts])
        cells = np.concatenate([p[2] for p in parts])
        self.vertex_order = np.lexsort((X[:, 1], X[:, 0]))        # gathered position → canonical
        rank_of = np.empty(len(G), dtype=np.int64)
        rank_of[self.vertex_order] = np.arange(len(G))
        position = np.empty(int(G.max()) + 1, dtype=np.int64)
        position[G] = np.arange(len(G))
        tri = rank_of[position[cells]]                            # canonical vertex numbers
        local = tri.copy()                                        # ... in each rank's vertex order
        Xc = X[self.vertex_order]
        p0, p1, p2 = Xc[tri[:, 0]], Xc[tri[:, 1]], Xc[tri[:, 2]]
        cw = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p2[:, 0] - p0[:, 0]) * (p1[:, 1] - p0[:, 1]) < 0
        tri[cw] = tri[cw][:, ::-1]
        first = np.argmin(tri, axis=1)
        tri = np.stack([tri[np.arange(len(tri)), (first + k) % 3] for k in range(3)], axis=1)
        self.cell_order = np.lexsort((tri[:, 2], tri[:, 1], tri[:, 0]))
        self.geometry = Xc
        self.topology = tri[self.cell_order]
        # the canonical k-th vertex of each gathered triangle is its row_perm[k]-th local one
        self.row_perm = (local[:, None, :] == tri[:, :, None]).argmax(axis=2)

    def vertices(self, values: np.ndarray):
        """Owned vertex values → all of them on rank 0, canonical order (None elsewhere)."""
        parts = self.comm.gather(np.asarray(values)[: self.surf.nh], root=0)
        return np.concatenate(parts)[self.vertex_order] if self.comm.rank == 0 else None

    def cells(self, values: np.ndarray):
        """Owned triangle values (rows) → all of them on rank 0, canonical order (None elsewhere)."""
        parts = self.comm.gather(np.asarray(values)[: self.surf.ncells], root=0)
        return np.concatenate(parts)[self.cell_order] if self.comm.rank == 0 else None

    def cell_rows(self, rows: np.ndarray):
        """Per-vertex values of the owned triangles, (ncells, 1) or (ncells, 3) in each triangle's local
        vertex order → canonical triangles, each row in its canonical vertex order (rank 0)."""
        parts = self.comm.gather(np.asarray(rows)[: self.surf.ncells], root=0)
        if self.comm.rank != 0:
            return None
        g = np.concatenate(parts)
        if g.shape[1] == 3:
            g = np.take_along_axis(g, self.row_perm, axis=1)
        return g[self.cell_order]

    def scatter_vertices(self, canonical):
        """The inverse of `vertices`: canonical values on rank 0 → each rank's owned vertices."""
        parts = None
        if self.comm.rank == 0:
            g = np.empty_like(np.asarray(canonical, dtype=float))
            g[self.vertex_order] = canonical
            parts = np.split(g, np.cumsum(self.vertex_counts)[:-1])
        return self.comm.scatter(parts, root=0)

    def scatter_cell_rows(self, canonical):
        """The inverse of `cell_rows`: canonical rows on rank 0 → each rank's owned triangles' rows."""
        parts = None
        if self.comm.rank == 0:
            c = np.asarray(canonical, dtype=float)
            g = np.empty_like(c)
            g[self.cell_order] = c
            if g.shape[1] == 3:
                local = np.empty_like(g)
                np.put_along_axis(local, self.row_perm, g, axis=1)
                g = local
            parts = np.split(g, np.cumsum(self.cell_counts)[:-1])
        return self.comm.scatter(parts, root=0)


class TableXDMF:
    """fields.xdmf + fields.h5 for ParaView: h on the vertices, R, |∇h| and Q(R)s on the triangles.

    P1 h is written as node data and the P0 fields as cell data, so nothing is averaged; a DG-P1
    layer is written as its triangle means (the conserved quantity).  Rank 0 writes, in the order
    of CanonicalTable."""

    def __init__(self, path: Path, surf, table: CanonicalTable | None = None):
        from fem.core.errors import on_rank0

        self.path, self.surf = Path(path), surf
        self.h5name = self.path.with_suffix(".h5").name
        self.table = table or CanonicalTable(surf)
        self.h5 = None
        self.frames: list[tuple[float, int]] = []
        # rank 0 writes; an OSError there (a full disk) is one SceneError on every rank
        self._on_rank0 = lambda what, fn, *args: on_rank0(surf.comm, what, fn, *args)
        self._on_rank0(str(self.path.with_suffix(".h5")), self._open)

    def _open(self) -> None:
        import h5py

        self.h5 = h5py.File(self.path.with_suffix(".h5"), "w")
        X = np.zeros((len(self.table.geometry), 3))
        X[:, :2] = self.table.geometry
        self.h5["mesh/geometry"] = X
        self.h5["mesh/topology"] = self.table.topology.astype(np.int64)
        self.h5.flush()
        self._write_xml()                            # valid, with no frame yet

    def write(self, t: float, h, R) -> None:
        surf = self.surf
        k = len(self.frames)
        surf.load(h, R)
        if surf.continuous_direction:
            surf.update_direction()
        cf = surf.cell_fields()
        flux = cf["flux"].x.array.reshape(-1, 2)[surf.cells_0]
        data = {"h": self.table.vertices(np.asarray(h, float)),
                "R": self.table.cells(surf.cell_means(np.asarray(R, float))),      # the triangle means
                "slope": self.table.cells(cf["slope"].x.array[surf.cells_0]),
                "flux": self.table.cells(np.hstack([flux, np.zeros((len(flux), 1))]))}
        self.frames.append((float(t), k))
        self._on_rank0(str(self.path), self._write_frame, k, data)

    def _write_frame(self, k: int, data: dict) -> None:
        g = self.h5.create_group(f"frame{k}")
        for name, values in data.items():
            g[name] = values
        self.h5.flush()
        self._write_xml()

    def _write_xml(self) -> None:
        n, c = len(self.table.geometry), len(self.table.topology)
        grids = []
        for t, k in self.frames:
            attrs = "".join(
                f'<Attribute Name="{name}" AttributeType="{kind}" Center="{center}">'
                f'<DataItem Dimensions="{dims}" NumberType="Float" Precision="8" Format="HDF">'
                f"{self.h5name}:/frame{k}/{name}</DataItem></Attribute>"
                for name, kind, center, dims in (("h", "Scalar", "Node", n), ("R", "Scalar", "Cell", c),
                                                 ("slope", "Scalar", "Cell", c),
                                                 ("flux", "Vector", "Cell", f"{c} 3")))
            grids.append(
                f'<Grid Name="heap" GridType="Uniform"><Time Value="{t!r}"/>'
                f'<Topology TopologyType="Triangle" NumberOfElements="{c}">'
                f'<DataItem Dimensions="{c} 3" NumberType="Int" Precision="8" Format="HDF">'
                f"{self.h5name}:/mesh/topology</DataItem></Topology>"
                f'<Geometry GeometryType="XYZ"><DataItem Dimensions="{n} 3" NumberType="Float" Precision="8" '
                f'Format="HDF">{self.h5name}:/mesh/geometry</DataItem></Geometry>{attrs}</Grid>')
        xml = ('<?xml version="1.0"?>\n<Xdmf Version="3.0"><Domain>'
               '<Grid Name="fields" GridType="Collection" CollectionType="Temporal">'
               + "\n".join(grids) + "</Grid></Domain></Xdmf>\n")
        self.path.write_text(xml)

    def close(self) -> None:
        def shut():
            if self.h5 is not None:
                self.h5.close()
        self._on_rank0(str(self.path.with_suffix(".h5")), shut)
