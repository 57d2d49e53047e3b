"""The table's native stage (fem.table.native_rhs): TS calling the compiled stage itself gives the Python
callback's rates and runs bitwise, and is used exactly where it computes the scheme."""
from __future__ import annotations

import h5py
import numpy as np
import pytest

from conftest import CONE, STRIP, run_cli, summary

SEEDED = "runs/seeded_cone.toml"


def _python_rhs(monkeypatch):
    from fem.table import native_rhs

    monkeypatch.setattr(native_rhs, "eligible", lambda surf: False)


def _fields(out):
    with h5py.File(out / "fields.h5") as f:
        return {(k, n): f[k][n][()] for k in f if k.startswith("frame") for n in f[k]}


@pytest.mark.slow
@pytest.mark.parametrize("scene, extra", [
    (STRIP, ["--set", "table.cell_size=2.5"]),                                      # saturated, walls, one open side
    (CONE, ["--set", "table.cell_size=2.0"]),                                       # the open rim
    (SEEDED, ["--set", "table.cell_size=10", "--set", "output.times=[10.0, 40.0]"]),  # interpolated, the drained set
    (STRIP, ["--set", "table.cell_size=2.5", "--set", 'scheme.hamiltonian="hopf-lax"']),
    ("runs/rain_lshape.toml", ["--set", "table.cell_size=20", "--set", "output.times=[50.0, 200.0]"]),
    (CONE, ["--set", "table.cell_size=2.0", "--set", 'scheme.hamiltonian="fitted"']),
    (STRIP, ["--set", "table.cell_size=2.5", "--set", 'scheme.hamiltonian="fitted"']),
], ids=["strip", "cone", "seeded cone, drained set", "the monotone Hopf-Lax Hamiltonian", "rain on the L-shape",
        "cone, the fitted Hamiltonian", "strip, the fitted Hamiltonian"])
def test_native_run_equals_the_python_callback_bitwise(scene, extra, tmp_path, monkeypatch):
    """The same steps, triangle-stage evaluations (the step bound's rates reused by the next stage in
    both), outflow and fields, bit for bit."""
    native = run_cli("run", scene, *extra, "--quiet", "--out", tmp_path / "native")
    assert native.returncode == 0, native.stderr
    with monkeypatch.context() as m:
        _python_rhs(m)
        python = run_cli("run", scene, *extra, "--quiet", "--out", tmp_path / "python")
    assert python.returncode == 0, python.stderr
    a, b = summary(tmp_path / "native"), summary(tmp_path / "python")
    assert (a["table"]["rhs"], b["table"]["rhs"]) == ("native", "python")
    for key in ("steps",):
        assert a[key] == b[key]
    for key in ("stage_evaluations", "outflow", "min_R", "mass_final", "drained_mass_moved"):
        assert a["table"][key] == b["table"][key], key
    if scene == SEEDED:                            # the drained set moved layer, froze the heap
        assert a["table"]["drained_set"] and a["table"]["drained_mass_moved"] > 0
    fa, fb = _fields(tmp_path / "native"), _fields(tmp_path / "python")
    assert fa.keys() == fb.keys() and fa
    for key in fa:
        assert np.array_equal(fa[key], fb[key]), key


@pytest.mark.parametrize("hamiltonian", ["corrected", "fitted"])
def test_native_stage_equals_the_python_rates_at_any_state(hamiltonian):
    """One evaluation at a perturbed state (R with zeros and a thin layer, h off the cone) against
    TableScheme.rates: dh/dt, dR/dt and the outflow bitwise, and the step bound's rate too; the next
    stage at the same time and state takes the kept rates, another one evaluates."""
    from fem.table import run as table_run, scene as table_scene, stepper as table_stepper

    sc = table_scene.load(CONE, ["table.cell_size=3.0", 'output.times=["t1"]', f'scheme.hamiltonian="{hamiltonian}"'])
    res = table_run.run(sc)
    surf = res.surface
    rng = np.random.default_rng(3)
    h = res.frames["h"][-1][: surf.nh] * (1 + 0.05 * rng.standard_normal(surf.nh))
    R = np.where(rng.random(surf.nR) < 0.3, 0.0, 2.0 * rng.random(surf.nR))
    st = table_stepper.TableStepper(surf, h, R, sc.scheme.step_fraction)
    assert st.native is not None
    x = st.X.getArray()
    x[: surf.nh], x[surf.nh: surf.nh + surf.nR] = h, R
    F = st.X.duplicate()
    before = st.native.evaluations
    st.native.evaluate(0.5, st.X, F)
    top = surf.fv.top_rate
    native = F.getArray(readonly=True).copy()
    python = np.zeros_like(native)
    nh, nR = surf.nh, surf.nR
    surf.rates(0.5, h, R, python[:nh], python[nh:nh + nR], python[nh + nR:])
    assert np.array_equal(native, python) and top == surf.fv.top_rate
    G = st.X.duplicate()
    st.native.callback.ctypes(0, 0.5, st.X.handle, G.handle, st.native.ctx.ctypes.data)    # the kept rates
    assert np.array_equal(G.getArray(readonly=True), native) and st.native.evaluations == before + 1
    st.native.callback.ctypes(0, 0.5, st.X.handle, G.handle, st.native.ctx.ctypes.data)    # evaluated again
    assert np.array_equal(G.getArray(readonly=True), native) and st.native.evaluations == before + 2


@pytest.mark.parametrize("extra, why", [
    (["--set", 'scheme.direction="cell"'], "cell direction"),
    (["--set", 'scheme.layer="dg"'], "DG layer"),
    (["--set", 'scheme.assembler="dolfinx"'], "DOLFINx's assembly"),
    (["--set", 'heap.source="0.01 * min(1, t)"'], "a source that varies in time"),
])
def test_other_schemes_keep_the_python_callback(extra, why, tmp_path):
    proc = run_cli("run", STRIP, "--set", "table.cell_size=5", "--set", 'output.times=["t1"]', *extra, "--quiet",
                   "--out", tmp_path / "o")
    assert proc.returncode == 0, proc.stderr
    assert summary(tmp_path / "o")["table"]["rhs"] == "python", why
