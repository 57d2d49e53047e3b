"""The fast parts of `fem stability`: the suite machinery, its verdicts, and the guards.

The long cases (the dune, v_uh = 0.01, 10⁵ cells) run in `fem stability`, not here.
"""
import csv

import pytest

from fem.reports import stability
from conftest import OPEN_CELL, run_cli

FAST = ["eta-0.5", "implicit-cfl-10", "explicit-cfl-1.5", "coarsest-10", "graded-100-both", "interp-xi-100"]


@pytest.mark.slow
def test_suite_on_fast_cases(tmp_path):
    rows = {r["case"]: r for r in stability.run_suite(tmp_path, only=FAST)}
    for f in ("stability.csv", "stability.md", "stability.png"):
        assert (tmp_path / f).is_file()
    with open(tmp_path / "stability.csv") as fh:
        assert len(list(csv.DictReader(fh))) == len(FAST)
    for name in ("eta-0.5", "implicit-cfl-10", "coarsest-10", "graded-100-both"):
        assert rows[name]["verdict"] == "stable", rows[name]
        assert rows[name]["max_rel_l1_R"] <= 0.01
    assert rows["interp-xi-100"]["verdict"] == "stable" and rows["interp-xi-100"]["max_rel_l1_R"] is None
    stopped = rows["explicit-cfl-1.5"]["verdict"]
    assert stopped.startswith("stopped:") and "1.5" in stopped and "0.6667" in stopped
    # Δt follows the CFL number even on 10 cells, where R grows fast within a step
    assert rows["coarsest-10"]["cfl_max"] <= 1.01 * 0.5
    assert "| case |" in (tmp_path / "stability.md").read_text()


def test_unknown_case_is_refused(tmp_path):
    proc = run_cli("stability", "--out", tmp_path / "s", "--only", "nope")
    assert proc.returncode == 2 and "unknown stability case" in proc.stderr


def test_positivity_redistribution_is_reported(tmp_path):
    """The open cell run to t_end meets negative cell means of R just after t2 (the h̃ kink
    leaves through x = L where R ≈ 0): the run's table says so and how much mass it moved, as
    summary.json does, and the run does not warn (the device conserves mass: it is a figure)."""
    from conftest import summary

    proc = run_cli("run", OPEN_CELL, "--out", tmp_path / "o", "--set", 'output.times=["t2 + 0.1*(t_end - t2)"]')
    assert proc.returncode == 0, proc.stderr
    m = summary(tmp_path / "o")["open_cell"]["measured"]
    assert m["negative_mean_cells"] > 0 and m["redistributed_mass"] > 0
    row = next(ln for ln in proc.stdout.splitlines() if ln.startswith("positivity device"))
    assert f"{m['negative_mean_cells']} cell(s) with a negative mean" in row
    assert f"{m['redistributed_mass']:.3e} of mass moved" in row
    assert "WARNING" not in proc.stderr


def test_a_failure_keeps_the_output_written_so_far(tmp_path):
    """-snes_max_it 1 fails after the first output time: one line, exit 2, and a valid partial folder."""
    from fem.core.fields import read_fields
    from conftest import summary

    out = tmp_path / "o"
    # the first output time is reached at t = 0 (no step), the second needs Newton steps
    proc = run_cli("run", OPEN_CELL, "--quiet", "--out", out, "--set", "mesh.cells=50", "--set", 'scheme.family="supg"',
                   "--set", 'scheme.ts="cn"', "--set", "output.times=[0.0, 10.0]", "-snes_max_it", "1")
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "SNES reason" in lines[0] and "complete = false" in lines[0]
    s = summary(out)
    assert s["complete"] is False and "SNES reason" in s["failure"]
    assert read_fields(out)["times"] == [0.0]


def _rows(folder):
    with open(folder / "stability.csv") as fh:
        return {r["case"]: r for r in csv.DictReader(fh)}


@pytest.mark.mpi
@pytest.mark.slow
def test_suite_on_two_ranks_gives_the_serial_verdicts(tmp_path):
    """`mpirun -n 2 fem stability`: every verdict equals the serial one; for explicit DG the figures
    from the gathered fields (largest error, min R, largest CFL) are bitwise the serial ones."""
    serial = run_cli("stability", "--out", tmp_path / "one", "--only", *FAST)
    assert serial.returncode == 0, serial.stderr
    two = run_cli("stability", "--out", tmp_path / "two", "--only", *FAST, ranks=2)
    assert two.returncode == 0, two.stderr
    a, b = _rows(tmp_path / "one"), _rows(tmp_path / "two")
    assert list(a) == list(b) and set(a) == set(FAST)
    for name in FAST:
        assert a[name]["verdict"] == b[name]["verdict"], name
        assert (a[name]["ranks"], b[name]["ranks"]) == ("1", "2")
        explicit = name not in ("implicit-cfl-10",) and not a[name]["verdict"].startswith("stopped")
        for key in ("max_rel_l1_R", "min_R", "cfl_max"):
            if not a[name][key]:
                assert not b[name][key]
            elif explicit:
                assert a[name][key] == b[name][key], (name, key)
            else:
                assert abs(float(a[name][key]) - float(b[name][key])) <= 1e-9 * max(abs(float(a[name][key])), 1e-300)
        if a[name]["mass_balance"]:
            assert abs(float(a[name]["mass_balance"]) - float(b[name]["mass_balance"])) <= 1e-12


def test_2d_cases_are_stable(tmp_path):
    """The quick 2-D cases (the L-shape's re-entrant corner, a valley, a wall, a steep heap): finished,
    finite, h and R ≥ 0, mass balance ≤ 1e-10."""
    names = [c.name for c in stability.TABLE_CASES if not c.long]
    assert len(names) == 4
    rows = stability.run_suite(tmp_path, only=names)
    for r in rows:
        assert r["verdict"] == "stable", r
        assert abs(r["mass_balance"]) <= 1e-10
    assert (tmp_path / "stability.md").is_file()
