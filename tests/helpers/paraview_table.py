"""Run by pvbatch (tests/test_paraview.py): open a 2-D run's fields.xdmf, check its arrays
against fields.h5, and render h warped by scalar and coloured by R into a PNG.

Usage: pvbatch paraview_table.py FOLDER IMAGE.png
"""
import sys

import h5py
import numpy as np
from paraview import servermanager
from paraview.simple import (ColorBy, CellDatatoPointData, GetActiveViewOrCreate, OpenDataFile, Render,
                             SaveScreenshot, Show, UpdatePipeline, WarpByScalar)
from vtk.numpy_interface import dataset_adapter as dsa

folder, image = sys.argv[1], sys.argv[2]
reader = OpenDataFile(folder + "/fields.xdmf")
times = list(reader.TimestepValues)
t = times[-1]
UpdatePipeline(time=t, proxy=reader)
data = servermanager.Fetch(reader)
if data.IsA("vtkCompositeDataSet"):
    it = data.NewIterator()
    it.InitTraversal()
    data = it.GetCurrentDataObject()
w = dsa.WrapDataObject(data)
assert {"h"} <= set(w.PointData.keys()), w.PointData.keys()
assert {"R", "slope", "flux"} <= set(w.CellData.keys()), w.CellData.keys()
assert np.asarray(w.CellData["flux"]).shape[1] == 3
with h5py.File(folder + "/fields.h5", "r") as f:
    k = len(times) - 1
    h, R = f[f"frame{k}/h"][:], f[f"frame{k}/R"][:]
assert np.array_equal(np.asarray(w.PointData["h"]), h)
assert np.array_equal(np.asarray(w.CellData["R"]), R)
view = GetActiveViewOrCreate("RenderView")
view.ViewSize = [400, 300]
view.Background = [1.0, 1.0, 1.0]
try:
    view.UseColorPaletteForBackground = 0
except AttributeError:
    pass
warp = WarpByScalar(Input=reader)
warp.Scalars = ["POINTS", "h"]
warp.ScaleFactor = 1.0
shown = Show(warp, view)
ColorBy(shown, ("CELLS", "R"))
shown.RescaleTransferFunctionToDataRange(True, False)
view.CameraPosition = [0, -3.0 * float(np.max(np.abs(w.Points[:, :2]))), 2.0 * float(np.max(h)) + 40.0]
view.CameraFocalPoint = [0, 0, 0]
view.CameraViewUp = [0, 0, 1]
view.ViewTime = t
Render(view)
SaveScreenshot(image, view, ImageResolution=[400, 300])
print("paraview surface ok: times", len(times), "h max", float(np.max(h)), "R max", float(np.max(R)))
