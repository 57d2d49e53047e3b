"""Read back a run's fields.xdmf (+ .h5) without DOLFINx: for `fem view` and the tests."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np


def read_fields(folder: Path) -> dict:
    """{'x': (ncells, 2) vertex x of each output cell, 'times': [...], 'R': [(ncells, 2)], 'h_tilde': [...]}."""
    import h5py

    xdmf = Path(folder) / "fields.xdmf"
    if not xdmf.is_file():
        raise FileNotFoundError(f"{xdmf} does not exist")
    root = ET.parse(xdmf).getroot()
    out: dict = {}
    with h5py.File(xdmf.with_suffix(".h5"), "r") as h5:
        geom = np.asarray(h5["/Mesh/mesh/geometry"])[:, 0]
        topo = np.asarray(h5["/Mesh/mesh/topology"])
        out["x"] = geom[topo]
        for coll in root.iter("Grid"):
            if coll.get("GridType") != "Collection":
                continue
            name = coll.get("Name")
            times, values = [], []
            for g in coll.findall("Grid"):
                times.append(float(g.find("Time").get("Value")))
                path = g.find("Attribute/DataItem").text.split(":", 1)[1]
                values.append(np.asarray(h5[path])[:, 0][topo])
            out["times"] = times
            out[name] = values
    return out
