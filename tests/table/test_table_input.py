"""Bad 2-D tables and heaps get one `fem: error:` line and a non-zero exit; nothing is written."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from in_process import run_fem

GOOD = """
[model]
theta_n = 0.5
[table]
shape = "disc"
size = [20.0]
cell_size = 4.0
[heap]
h0 = "theta_max * delta"
[output]
times = [1.0]
"""


def _fem(tmp_path: Path, scene: str, *extra: str, process: bool = False):
    """`fem run` on the scene: in this process (the bad inputs), or as a new process (process=True)."""
    path = tmp_path / "scene.toml"
    path.write_text(scene)
    out = tmp_path / "out"
    argv = ["run", str(path), "--out", str(out), "--quiet", *extra]
    if process:
        return subprocess.run([sys.executable, "-m", "fem", *argv], capture_output=True, text=True,
                              timeout=300), out
    return run_fem(*argv), out


def _one_error_line(p, out, fragment: str):
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("fem: error:")]
    assert len(errors) == 1 and fragment in errors[0], p.stderr
    assert "Traceback" not in p.stderr
    assert not out.exists()


def _gmsh_file(tmp_path: Path, quads: bool) -> Path:
    from fem.table import geometry as table

    gmsh = table._gmsh()
    gmsh.model.add("q")
    geo = gmsh.model.geo
    pts = [geo.addPoint(x, y, 0, 5.0) for x, y in ((0, 0), (20, 0), (20, 20), (0, 20))]
    lines = [geo.addLine(pts[k], pts[(k + 1) % 4]) for k in range(4)]
    surf = geo.addPlaneSurface([geo.addCurveLoop(lines)])
    geo.synchronize()
    g = gmsh.model.addPhysicalGroup(1, lines)
    gmsh.model.setPhysicalName(1, g, "open")
    gmsh.model.addPhysicalGroup(2, [surf])
    if quads:
        gmsh.model.mesh.setRecombine(2, surf)
    gmsh.model.mesh.generate(2)
    path = tmp_path / ("quads.msh" if quads else "tris.msh")
    gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
    gmsh.write(str(path))
    gmsh.model.remove()
    return path


@pytest.mark.slow
def test_good_scene_runs(tmp_path):
    p, out = _fem(tmp_path, GOOD, process=True)
    assert p.returncode == 0, p.stderr
    assert (out / "fields.xdmf").is_file() and (out / "summary.json").is_file() and (out / "table.xdmf").is_file()


def test_a_msh_table_of_triangles_runs(tmp_path):
    path = _gmsh_file(tmp_path, quads=False)
    scene = GOOD.replace('shape = "disc"\nsize = [20.0]\ncell_size = 4.0', f'file = "{path}"')
    p, out = _fem(tmp_path, scene)
    assert p.returncode == 0, p.stderr


@pytest.mark.parametrize("change, fragment", [
    (('shape = "disc"\nsize = [20.0]', 'shape = "polygon"\nvertices = [[0, 0], [10, 0], [0, 10], [10, 10]]'),
     "not simple"),
    (('shape = "disc"\nsize = [20.0]', 'shape = "polygon"\nvertices = [[0, 0], [10, 0]]'), "at least three"),
    (('shape = "disc"\nsize = [20.0]', 'shape = "polygon"\nvertices = [[0, 0], [0, 10], [10, 0]]'),
     "counter-clockwise"),
    (('shape = "disc"', 'shape = "hexagon"'), "not one of"),
    (('size = [20.0]', 'size = [20.0]\nwalls = ["rim"]'), "no open edge and the heap no source"),
    (('size = [20.0]', 'size = [20.0]\nwalls = ["left"]'), "one side, 'rim'"),
    (('h0 = "theta_max * delta"', 'h0 = "theta_max * delta - 1"'), "negative"),
    (('h0 = "theta_max * delta"', 'h0 = "log(delta - 100)"'), "not finite"),
    (('h0 = "theta_max * delta"', 'h0 = "z"'), "'z' is not allowed"),
    (('cell_size = 4.0', 'cell_size = 0.0'), "cell_size"),
    (('theta_n = 0.5', 'theta_n = -0.5'), "theta_n"),
    (('[output]', '[scheme]\nhamiltonian = "weno"\n[output]'), "scheme.hamiltonian"),
    (('[output]', '[scheme]\ncfl = 0.5\n[output]'), "scheme.step_fraction"),
    (('[output]', '[scheme]\nstep_fraction = 1.5\n[output]'), "scheme.step_fraction must be in (0, 1]"),
])
def test_bad_scene_one_line(tmp_path, change, fragment):
    old, new = change
    assert old in GOOD
    p, out = _fem(tmp_path, GOOD.replace(old, new))
    _one_error_line(p, out, fragment)


def test_a_mesh_not_of_triangles(tmp_path):
    path = _gmsh_file(tmp_path, quads=True)
    scene = GOOD.replace('shape = "disc"\nsize = [20.0]\ncell_size = 4.0', f'file = "{path}"')
    p, out = _fem(tmp_path, scene)
    _one_error_line(p, out, "triangles")


def test_a_zero_area_cell(tmp_path):
    path = tmp_path / "flat.msh"
    # gmsh 2.2 ASCII: two triangles, one of them with three collinear vertices
    path.write_text("$MeshFormat\n2.2 0 8\n$EndMeshFormat\n$PhysicalNames\n2\n1 1 \"open\"\n2 2 \"table\"\n"
                    "$EndPhysicalNames\n$Nodes\n4\n1 0 0 0\n2 10 0 0\n3 0 10 0\n4 5 0 0\n$EndNodes\n"
                    "$Elements\n5\n1 1 2 1 1 1 4\n2 1 2 1 1 4 2\n3 1 2 1 2 2 3\n4 2 2 2 1 1 4 3\n"
                    "5 2 2 2 1 4 2 3\n$EndElements\n")
    bad = path.read_text().replace("1 0 0 0\n2 10 0 0\n3 0 10 0\n4 5 0 0", "1 0 0 0\n2 10 0 0\n3 20 0 0\n4 5 0 0")
    path.write_text(bad)
    scene = GOOD.replace('shape = "disc"\nsize = [20.0]\ncell_size = 4.0', f'file = "{path}"')
    p, out = _fem(tmp_path, scene)
    _one_error_line(p, out, "zero area")


def test_a_petsc_method_that_a_table_cannot_use(tmp_path):
    """The 2-D stepper is explicit SSP Runge–Kutta: an implicit -ts_type is refused, not ignored."""
    p, out = _fem(tmp_path, GOOD, "-ts_type", "cn")
    _one_error_line(p, out, "-ts_type cn")


def test_the_ssp_method_of_the_petsc_options_sets_the_step(tmp_path):
    """-ts_ssp_type reaches the 2-D stepper, and Δt follows its SSP coefficient: rks2 with 2 stages
    (coefficient 1) takes twice the steps of fem's default rks3 with 4 stages (coefficient 2), to
    within the last step cut to the output time."""
    import json

    steps = []
    for extra in ((), ("-ts_ssp_type", "rks2", "-ts_ssp_nstages", "2")):
        p, out = _fem(tmp_path, GOOD.replace("times = [1.0]", "times = [8.0]"), "--overwrite",
                      "--set", "scheme.layer='dg'", *extra)
        assert p.returncode == 0, p.stderr
        steps.append(json.loads((out / "summary.json").read_text())["steps"])
    assert steps[0] >= 10 and abs(steps[1] - 2 * steps[0]) <= 2, steps


def test_the_finite_volume_s_ten_stage_default_sets_its_step(tmp_path):
    """The finite volume's default is rks2 with 10 stages (coefficient 9): rks2 with 4 stages (coefficient 3)
    takes about three times its steps (each triangle's bound follows the state, so not exactly)."""
    import json

    steps = []
    for extra in ((), ("-ts_ssp_nstages", "4")):
        p, out = _fem(tmp_path, GOOD.replace("times = [1.0]", "times = [8.0]"), "--overwrite", *extra)
        assert p.returncode == 0, p.stderr
        steps.append(json.loads((out / "summary.json").read_text())["steps"])
    assert steps[0] >= 5 and 2.6 * steps[0] <= steps[1] <= 3.4 * steps[0], steps


@pytest.mark.parametrize("key, value, fragment", [
    ("degree", 2, "scheme.degree"), ("direction", "face", "scheme.direction"),
    ("hamiltonian", "weno", "scheme.hamiltonian"), ("assembler", "auto", "scheme.assembler"),
    ("cfl", 0.5, "scheme.step_fraction"), ("step_fraction", 0.0, "scheme.step_fraction"),
    ("epsilon", 0.5, "scheme.epsilon"),
])
def test_every_scheme_key_is_checked_before_meshing(key, value, fragment, monkeypatch):
    """The scene refuses a bad [scheme] value itself: no table is meshed (gmsh is never called)."""
    import tomllib

    from fem.core.errors import SceneError
    from fem.table import geometry, scene

    monkeypatch.setattr(geometry, "build", lambda *a, **k: pytest.fail("meshed before the check"))
    data = tomllib.loads(GOOD)
    data["scheme"] = {key: value}
    with pytest.raises(SceneError, match=fragment.replace(".", r"\.")):
        scene.from_dict(data)
