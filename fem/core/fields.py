"""Read back a run's fields.xdmf (+ .h5) without DOLFINx: for `fem view`, the reports and the tests.

One reader for both dimensions.  `read_xdmf` parses the XDMF file (its temporal collections, each
grid's time, mesh and attributes) and reads the HDF5 datasets it names; `read_fields` arranges an
open-cell run as cells of the interval, and `fem.table.view.read_frames` a table run as vertices and
triangles.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class XdmfFields:
    """What fields.xdmf holds: the mesh (vertex coordinates and cells) and each attribute at each time."""

    geometry: np.ndarray                       # (vertices, 3)
    topology: np.ndarray                       # (cells, vertices per cell)
    times: list = field(default_factory=list)
    values: dict = field(default_factory=dict)    # attribute name -> one array per time


def _h5_path(item) -> str:
    return item.text.strip().split(":", 1)[1]


def read_xdmf(path: Path, names=None) -> XdmfFields:
    """Every temporal grid of an XDMF file and the HDF5 data it names, of the attributes `names` (default
    all): FileNotFoundError if absent, ValueError or KeyError if the XML or the HDF5 file does not hold
    what it says."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ValueError(f"{path}: not valid XML ({exc})") from None
    grids = [g for coll in root.iter("Grid") if coll.get("GridType") == "Collection" for g in coll.findall("Grid")]
    # the mesh: the first grid that names its own (DOLFINx's files name it once, in a grid of its
    # own, and include it in each time's grid; fem's table files name it in each)
    meshed = next((g for g in root.iter("Grid") if g.find("Geometry/DataItem") is not None
                   and g.find("Topology/DataItem") is not None), None)
    times: list[float] = []
    with h5py.File(path.with_suffix(".h5"), "r") as h5:
        if meshed is None:
            out = XdmfFields(np.zeros((0, 3)), np.zeros((0, 2), dtype=np.int64))
        else:
            out = XdmfFields(np.asarray(h5[_h5_path(meshed.find("Geometry/DataItem"))]),
                             np.asarray(h5[_h5_path(meshed.find("Topology/DataItem"))]))
        for g in grids:
            t = float(g.find("Time").get("Value"))
            for attr in g.findall("Attribute"):
                name = attr.get("Name")
                if names is None or name in names:
                    out.values.setdefault(name, []).append(np.asarray(h5[_h5_path(attr.find("DataItem"))]))
            if t not in times:
                times.append(t)
    out.times = times
    return out


def read_fields(folder: Path) -> dict:
    """An open-cell run: {'x': (ncells, 2) vertex x of each output cell, 'times': [...],
    'R': [(ncells, 2)], 'h_tilde': [...]} (each field at the two ends of each cell)."""
    data = read_xdmf(Path(folder) / "fields.xdmf")
    topo = data.topology
    out: dict = {"x": data.geometry[:, 0][topo]}
    if data.times:
        out["times"] = data.times
    for name, frames in data.values.items():
        out[name] = [np.asarray(v)[:, 0][topo] for v in frames]
    return out
