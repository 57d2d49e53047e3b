"""The steady solve of pouring scenes (fem.table.steady): the time-stepped run's equilibrium, found in
pseudo-time with each unknown at its own bound, in a fraction of the stage evaluations."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fem.core.errors import SceneError, SolverError
from fem.table import exact as exact2d, run as table_run, scene as table_scene

ROOT = Path(__file__).resolve().parents[2]
RAIN = {"model": {"exchange": "interpolated", "velocity": "linear", "xi_prime": 3.0, "v_uh": 3.0, "theta_n": 0.5},
        "table": {"shape": "rectangle", "size": [40.0, 40.0], "cell_size": 2.0},
        "heap": {"h0": 0.0, "source": 0.2}}


def _steady(extra=None, **sections):
    d = {**RAIN, **sections, "steady": {**(extra or {})}}
    return table_scene.from_dict(d, name="rain_steady")


def _differences(surf, a, b) -> tuple[float, float]:
    """rel. L1 differences of h and of the triangle means of R between the last frames of two runs."""
    h1, h2 = a.frames["h"][-1], b.frames["h"][-1]
    R1, R2 = surf.cell_means(a.frames["R"][-1]), surf.cell_means(b.frames["R"][-1])
    return (float(surf.lumped @ np.abs(h1 - h2) / (surf.lumped @ np.abs(h1))),
            float(surf.areas_cell @ np.abs(R1 - R2) / (surf.areas_cell @ np.abs(R1))))


def _settled(result, source_total: float):
    """Settled, R ≥ 0, one frame at the time it settled, and Σ of the outflow rates = the source's total
    (given by the caller: f₀ × the table's area) to the tolerance."""
    s = result.summary
    assert s["complete"] and s["table"]["steady"]["settled"], s["table"]["steady"]
    assert s["table"]["min_R_rel"] >= -1e-12
    q = sum(s["table"]["outflow"].values())
    assert abs(q / source_total - 1.0) <= s["table"]["steady"]["tolerance"], (q, source_total)
    assert len(result.frames["h"]) == 1 and s["table"]["times"] == [s["t_reached"]]


def test_steady_solve_is_the_time_stepped_equilibrium_of_the_square_under_rain():
    """The open square [−20, 20]² under rain (2 d cells): the steady solve gives the time-stepped run's
    equilibrium at t = 200 (h to 7e-10, R to 7e-7 rel. L1, measured; 1e-6 and 1e-5 asserted), so the
    same exact figures (pyramid h = θ_n δ to 3.3e-4, the ridges, Q to 3.2%), with 7.2× fewer
    triangle-stage evaluations (43 pseudo-time steps against 311)."""
    timed = table_run.run(exact2d.rain_scene())
    steady = table_run.run(_steady())
    _settled(steady, 0.2 * 40.0 * 40.0)
    dh, dR = _differences(timed.surface, timed, steady)
    assert dh <= 1e-6 and dR <= 1e-5, (dh, dR)
    eq = exact2d.rain_equilibrium(steady)
    assert eq["max_h_error_on_ridges"] <= 0.2 * 0.5 * 2.0 and eq["rel_l1_h"] <= 0.02 and eq["rel_l1_Q"] <= 0.05, eq
    assert abs(eq["outflow_over_input_minus_1"]) <= 1e-4, eq
    ratio = timed.summary["table"]["stage_evaluations"] / steady.summary["table"]["stage_evaluations"]
    assert ratio >= 5.0, ratio


@pytest.mark.slow
def test_steady_solve_of_the_lshape_needs_a_tenth_of_the_evaluations():
    """runs/rain_lshape_steady.toml on 20 d cells against runs/rain_lshape.toml to t = 8000: each side's
    outflow rate to 1e-4 (measured 2e-5), h to 6e-7 and R to 1.6e-5 rel. L1 (1e-5, 1e-3 asserted),
    with ≥ 10× fewer triangle-stage evaluations (measured 10.8×: 133 steps against 1 439)."""
    timed = table_run.run(table_scene.load(ROOT / "runs" / "rain_lshape.toml",
                                           ["table.cell_size=20", "output.times=[8000.0]"]))
    steady = table_run.run(table_scene.load(ROOT / "runs" / "rain_lshape_steady.toml", ["table.cell_size=20"]))
    _settled(steady, 0.01 * (300.0 ** 2 - 150.0 ** 2))
    dh, dR = _differences(timed.surface, timed, steady)
    assert dh <= 1e-5 and dR <= 1e-3, (dh, dR)
    t, q = np.asarray(timed.outflow_t), np.asarray(timed.outflow_q)
    lo = int(np.searchsorted(t, 6000.0))                   # the mean rate over t = 6000 to 8000
    rate = (q[-1] - q[lo]) / (t[-1] - t[lo])
    steady_rate = np.array(list(steady.summary["table"]["outflow"].values()))
    assert np.allclose(steady_rate, rate, rtol=1e-4, atol=0), (steady_rate, rate)
    ratio = timed.summary["table"]["stage_evaluations"] / steady.summary["table"]["stage_evaluations"]
    assert ratio >= 10.0, ratio


def test_steady_solve_that_does_not_settle_is_an_error():
    """A solve stopped by steady.max_steps before it settles fails and says why."""
    with pytest.raises(SolverError, match="has not settled after steady.max_steps = 5 steps"):
        table_run.run(_steady({"max_steps": 5}))


@pytest.mark.parametrize("change, message", [
    ({"scheme": {"layer": "dg"}}, "needs the finite volume"),
    ({"output": {"times": [10.0]}}, "remove output.times"),
    ({"heap": {"h0": 0.0, "R0": 1.0, "source": 0.0}}, "for pouring scenes"),
    ({"heap": {"h0": 0.0, "source": "0.2 * t"}}, "constant in time"),
    ({"steady": {"tolerance": 0.0}}, "steady.tolerance out of range"),
])
def test_steady_scene_errors(change, message):
    d = {**RAIN, "steady": {}, **change}
    with pytest.raises(SceneError, match=message):
        table_scene.from_dict(d, name="bad")


def test_steady_solve_needs_the_source_everywhere():
    """Where no grain falls the equilibrium heap depends on the path to it: a steady solve refuses."""
    with pytest.raises(SceneError, match="heap.source > 0 on every triangle"):
        table_run.run(_steady(heap={"h0": 0.0, "source": "max(0.2 * x, 0)"}))


def test_steady_solve_needs_an_open_side():
    sc = _steady(table={**RAIN["table"], "walls": ["bottom", "right", "top", "left"]})
    with pytest.raises(SceneError, match="needs an open side"):
        table_run.run(sc)


@pytest.mark.mpi
def test_steady_solve_on_two_ranks_equals_one(tmp_path):
    """The L-shape under rain (30 d cells) on 2 ranks settles on the same step, to the same outflow rates
    (1e-12)."""
    import shutil

    from conftest import run_cli, summary

    if shutil.which("mpirun") is None:
        pytest.skip("no mpirun")
    scene = tmp_path / "rain_steady.toml"
    scene.write_text((ROOT / "runs" / "rain_lshape_steady.toml").read_text())
    args = ["--set", "table.cell_size=30"]
    one = run_cli("run", scene, *args, "--out", tmp_path / "one")
    two = run_cli("run", scene, *args, "--out", tmp_path / "two", ranks=2)
    assert one.returncode == 0 and two.returncode == 0, (one.stderr[-2000:], two.stderr[-2000:])
    s1, s2 = summary(tmp_path / "one"), summary(tmp_path / "two")
    assert s2["ranks"] == 2 and s1["steps"] == s2["steps"]
    q1, q2 = (np.array(list(s["table"]["outflow"].values())) for s in (s1, s2))
    assert np.allclose(q1, q2, rtol=1e-12, atol=0), (q1, q2)
    assert s1["table"]["stage_evaluations"] == s2["table"]["stage_evaluations"]


@pytest.mark.parametrize("stop_after", [20, 40])
def test_a_steady_solve_stopped_by_a_signal_continues_bitwise(stop_after, tmp_path, monkeypatch):
    """SIGTERM during the square's steady solve (43 steps; at step 20, and at step 40, inside the last
    window of 10 settled steps): a checkpoint at that step, and continued from it the solve settles on
    the same step with the same fields, bit for bit (the checkpoint keeps the settling streak).  A
    settled solve continued again stays settled, with its one frame at the time it settled."""
    import signal

    import h5py

    from fem.core.errors import RunInterrupted
    from fem.table import steady as steady_mod

    full = table_run.run(_steady(), out=tmp_path / "full")
    update = steady_mod.LocalSteps.update

    def interrupted(self, *args):
        if len(self.history) == stop_after + 1:            # the state after step `stop_after`
            signal.raise_signal(signal.SIGTERM)
        return update(self, *args)

    monkeypatch.setattr(steady_mod.LocalSteps, "update", interrupted)
    with pytest.raises(RunInterrupted):
        table_run.run(_steady(), out=tmp_path / "stopped")
    monkeypatch.setattr(steady_mod.LocalSteps, "update", update)
    rest = table_run.run(_steady(), out=tmp_path / "rest", restart=tmp_path / "stopped")
    assert rest.summary["steps"] == full.summary["steps"] > stop_after
    assert rest.summary["table"]["stage_evaluations"] == full.summary["table"]["stage_evaluations"]
    assert rest.summary["table"]["outflow"] == full.summary["table"]["outflow"]
    with h5py.File(tmp_path / "full" / "fields.h5", "r") as fa, h5py.File(tmp_path / "rest" / "fields.h5", "r") as fb:
        assert sorted(fa) == sorted(fb)
        for name in ("h", "R"):
            assert np.array_equal(fa["frame0"][name][()], fb["frame0"][name][()]), name
    again = table_run.run(_steady(), out=tmp_path / "again", restart=tmp_path / "rest")
    assert again.summary["table"]["steady"]["settled"] and again.summary["steps"] == full.summary["steps"]
    assert again.summary["table"]["times"] == full.summary["table"]["times"] == [full.summary["t_reached"]]


def test_a_steady_checkpoint_is_not_continued_by_a_time_stepped_scene(tmp_path):
    """The checkpoint's key holds [steady]: a time-stepped scene of the same table refuses it, and a
    steady scene refuses a time-stepped run's checkpoint."""
    table_run.run(_steady(), out=tmp_path / "steady")
    timed = table_scene.from_dict({**RAIN, "output": {"times": [50.0]}}, name="rain_steady")
    with pytest.raises(SceneError, match="different model, table, mesh, heap"):
        table_run.run(timed, out=tmp_path / "timed", restart=tmp_path / "steady")
    table_run.run(table_scene.from_dict({**RAIN, "output": {"times": [5.0]}}, name="rain_steady"),
                  out=tmp_path / "timed5")
    with pytest.raises(SceneError, match="different model, table, mesh, heap"):
        table_run.run(_steady(), out=tmp_path / "steady2", restart=tmp_path / "timed5")


def test_fem_view_of_a_steady_solve_says_pseudo_time(tmp_path):
    """`fem view` of a steady solve: its one frame, and the outflow against pseudo-time, labelled so."""
    from fem.core.output import pyplot
    from fem.table import view

    table_run.run(_steady(), out=tmp_path / "run")
    fig, frames, _ = view.figure(tmp_path / "run")
    labels = [ax.get_xlabel() for ax in fig.axes]
    assert len(frames.times) == 1 and any(lab.startswith("pseudo-time") for lab in labels), labels
    assert "outflow / source − 1 at the equilibrium" in fig._suptitle.get_text()
    pyplot().close(fig)
