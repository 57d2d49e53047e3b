"""Run by pvbatch (tests/test_paraview.py): open fields.xdmf as ParaView does and check it.

Usage: pvbatch paraview_check.py FOLDER EXPECTED.json
EXPECTED.json holds {"times": [...], "frame": k, "x": [...], "h_tilde": [...]} for one frame.
"""
import json
import sys

import numpy as np
from paraview import servermanager
from paraview.simple import OpenDataFile, UpdatePipeline
from vtk.numpy_interface import dataset_adapter as dsa

folder, expected_path = sys.argv[1], sys.argv[2]
expected = json.load(open(expected_path))
reader = OpenDataFile(folder + "/fields.xdmf")
names = set(reader.PointData.keys())
assert {"R", "h_tilde"} <= names, names
times = list(reader.TimestepValues)
assert np.allclose(times, expected["times"], rtol=1e-12), (times, expected["times"])
t = expected["times"][expected["frame"]]
UpdatePipeline(time=t, proxy=reader)
data = servermanager.Fetch(reader)
if data.IsA("vtkCompositeDataSet"):          # the Xdmf3 reader yields a multiblock
    it = data.NewIterator()
    it.InitTraversal()
    data = it.GetCurrentDataObject()
wrapped = dsa.WrapDataObject(data)
x = np.asarray(wrapped.Points)[:, 0]
h = np.asarray(wrapped.PointData["h_tilde"])
order = np.lexsort((h, x))
ref_order = np.lexsort((np.asarray(expected["h_tilde"]), np.asarray(expected["x"])))
assert np.allclose(x[order], np.asarray(expected["x"])[ref_order], rtol=0, atol=1e-9)
err = np.max(np.abs(h[order] - np.asarray(expected["h_tilde"])[ref_order]))
scale = np.max(np.abs(expected["h_tilde"]))
assert err <= 0.01 * scale, (err, scale)
print("paraview ok: arrays", sorted(names), "times", len(times), "max |h_tilde - exact|", err)
