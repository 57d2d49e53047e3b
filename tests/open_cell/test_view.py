"""What a user sees: the space–time record spacetime.h5 of a run, and `fem view` (matplotlib,
off-screen) checked on its pixels, its axes and its animation."""
import math
import signal

import h5py
import matplotlib.image
import numpy as np
import pytest

from fem.open_cell import spacetime, view
from fem.core.errors import RunInterrupted
from fem.core.fields import read_fields
from conftest import OPEN_CELL, run_cli, small_scene, summary

ROWS = 60
SCENE = ["--quiet", "--set", "mesh.cells=200", "--set", 'output.times=["0.5*t1", "t1"]',
         "--set", f"output.spacetime_rows={ROWS}"]
EPS32 = float(np.finfo(np.float32).eps)


def one_error_line(proc) -> bool:
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    return (proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("fem: error:")
            and "Traceback" not in proc.stderr)


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("view") / "run"
    proc = run_cli("run", OPEN_CELL, *SCENE, "--out", out)
    assert proc.returncode == 0, proc.stderr
    return out


# -- the record ------------------------------------------------------------------------------
def test_the_record_spans_the_run_at_the_requested_rows(serial_run):
    rec, s = spacetime.read(serial_run), summary(serial_run)
    T = s["open_cell"]["errors"][-1]["t"]
    t_steps = np.loadtxt(serial_run / "outflow.csv", delimiter=",", skiprows=1)[:, 0]
    assert np.all(np.diff(rec.t) > 0) and rec.t[0] == 0.0 and rec.t[-1] == pytest.approx(T, rel=1e-12)
    # the sampling times are 60 evenly spaced times, further apart than any step: one row each,
    # taken after the first step that reaches it
    schedule = np.linspace(0.0, T, ROWS)
    dt_max = np.diff(t_steps).max()
    assert T / (ROWS - 1) > dt_max and len(rec.t) == ROWS
    assert np.all(rec.t >= schedule - 1e-10 * T) and np.all(rec.t - schedule <= dt_max)
    assert set(rec.t) <= set(t_steps)                        # the actual times of steps
    assert rec.R.dtype == np.float32 and rec.R.shape == rec.h_tilde.shape == (ROWS, 200)
    assert rec.x_edges[0] == 0.0 and rec.x_edges[-1] == 1000.0 and np.all(np.diff(rec.x_edges) > 0)
    with h5py.File(serial_run / spacetime.NAME) as h5:
        units = {k: h5[k].attrs["units"] for k in ("t", "x_edges", "R", "h_tilde")}
    assert units == {"t": "1/Γ", "x_edges": "d", "R": "d", "h_tilde": "d"}
    assert rec.attrs["rows_requested"] == ROWS and bool(rec.attrs["complete"]) is True


def test_the_last_row_is_the_cell_means_of_the_last_frame(serial_run):
    rec, frames = spacetime.read(serial_run), read_fields(serial_run)
    assert np.array_equal(rec.x_edges, np.append(frames["x"][:, 0], frames["x"][-1, 1]))   # DG-P1: one sub-cell
    for name in ("R", "h_tilde"):
        means = frames[name][-1].mean(axis=1)                # exact mean of a linear function
        assert np.max(np.abs(getattr(rec, name)[-1] - means)) <= 1e-6 * np.abs(means).max(), name


def test_the_first_row_holds_the_initial_mass(serial_run):
    rec = spacetime.read(serial_run)
    eta, L, R0 = 0.1, 1000.0, 0.0                           # runs/open_cell.toml
    mass = rec.integrals()[0].sum()
    assert abs(mass - (eta * L**2 / 2 + R0 * L)) <= EPS32 * mass
    assert np.all(rec.R[0] == 0.0)


@pytest.mark.slow
@pytest.mark.mpi
def test_two_ranks_record_the_same_rows(serial_run, tmp_path):
    proc = run_cli("run", OPEN_CELL, *SCENE, "--out", tmp_path / "p", ranks=2)
    assert proc.returncode == 0, proc.stderr
    a, b = spacetime.read(serial_run), spacetime.read(tmp_path / "p")
    for name in ("t", "x_edges", "R", "h_tilde"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize("family, degree, ts, cells", [("dg", 0, "ssp", 120), ("dg", 1, "ssp", 120),
                                                       ("dg", 2, "ssp", 120), ("supg", 1, "cn", 120),
                                                       ("dg", 1, "ssp", 4001)])
def test_rows_are_exact_cell_means_and_columns_conserve(family, degree, ts, cells, tmp_out):
    """Σ mean·Δx of every row equals ∫R dx of the stepper's own record (exact weights), to
    float32 rounding; more than 2000 cells are averaged to at most 2000 columns."""
    from fem import run

    sc = small_scene(cells=cells, family=family, degree=degree, ts=ts, cfl=0.3 if degree == 2 else 0.5,
                     times=("0.05*t1",) if cells > 2000 else ("0.5*t1",))
    r = run(sc, out=tmp_out)
    rec = spacetime.read(tmp_out)
    per_column = math.ceil(cells / spacetime.MAX_COLUMNS)
    assert len(rec.x_edges) - 1 == math.ceil(cells / per_column) <= spacetime.MAX_COLUMNS
    assert np.array_equal(rec.x_edges[:-1], r.vertex_x[::per_column, 0]) and rec.x_edges[-1] == sc.cell.L
    step_t, step_R = np.asarray(r.outflow_t), np.asarray(r.R_integral)
    rows = np.searchsorted(step_t, rec.t)
    assert np.array_equal(step_t[rows], rec.t)
    got, scale = rec.integrals()[:, 0], np.abs(rec.R.astype(float)) @ np.diff(rec.x_edges)
    assert np.all(np.abs(got - step_R[rows]) <= EPS32 * np.maximum(scale, 1e-300)), np.abs(got - step_R[rows]).max()
    assert got[-1] > 0


# -- restart, interrupt, failure -------------------------------------------------------------
def assert_same_record(a, b):
    ra, rb = spacetime.read(a), spacetime.read(b)
    assert len(ra.t) == len(rb.t) and np.allclose(ra.t, rb.t, rtol=1e-13, atol=0)
    assert np.array_equal(ra.x_edges, rb.x_edges)
    for name in ("R", "h_tilde"):
        u, v = getattr(ra, name), getattr(rb, name)
        # the runs agree to round-off; stored as float32, a value may round to the neighbouring float
        assert np.max(np.abs(u.astype(float) - v)) <= EPS32 * np.abs(u).max(), name


def test_a_restart_continues_the_record(tmp_path):
    """The run to 2 t1 with 21 rows samples t1 k/10 up to t1, as the run to t1 with 11 rows does:
    restarted from the latter's checkpoint it gives the uninterrupted record.  With another
    spacing, the checkpoint's rows are kept and the new spacing follows."""
    half = ["--quiet", "--set", "mesh.cells=200", "--set", 'output.times=["0.5*t1", "t1"]',
            "--set", "output.spacetime_rows=11"]
    full = ["--quiet", "--set", "mesh.cells=200", "--set", 'output.times=["0.5*t1", "t1", "2*t1"]']
    procs = [run_cli("run", OPEN_CELL, *half, "--out", tmp_path / "half"),
             run_cli("run", OPEN_CELL, *full, "--set", "output.spacetime_rows=21", "--out", tmp_path / "full"),
             run_cli("run", OPEN_CELL, *full, "--set", "output.spacetime_rows=21", "--out", tmp_path / "rest",
                     "--restart", tmp_path / "half"),
             run_cli("run", OPEN_CELL, *full, "--out", tmp_path / "other", "--restart", tmp_path / "half")]
    assert all(p.returncode == 0 for p in procs), [p.stderr for p in procs]
    assert_same_record(tmp_path / "full", tmp_path / "rest")
    h, o = spacetime.read(tmp_path / "half"), spacetime.read(tmp_path / "other")
    T = summary(tmp_path / "other")["open_cell"]["errors"][-1]["t"]
    assert np.array_equal(o.t[:11], h.t) and np.array_equal(o.R[:11], h.R)
    assert np.all(np.diff(o.t) > 0) and o.t[-1] == pytest.approx(T, rel=1e-12)
    assert 11 < len(o.t) <= 11 + 400


def test_an_interrupted_run_keeps_its_rows_and_continues_them(tmp_path, monkeypatch):
    """A stop requested from the start ends the run after its first step (as SIGTERM would):
    its spacetime.h5 holds the rows so far, and the restart gives the uninterrupted record."""
    import fem.open_cell.cell_run as run_mod
    from fem.core.run_template import StopFlag

    sc = small_scene(cells=100, times=("0.5*t1", "t1"))
    run_mod.run(sc, out=tmp_path / "full")
    monkeypatch.setattr(StopFlag, "signum", signal.SIGTERM)
    with pytest.raises(RunInterrupted) as info:
        run_mod.run(sc, out=tmp_path / "stopped")
    monkeypatch.undo()
    stopped = spacetime.read(tmp_path / "stopped")
    # 400 rows to t1 are closer than a step: the first step gave a row too
    assert list(stopped.t) == [0.0, info.value.t] and bool(stopped.attrs["complete"]) is False
    run_mod.run(sc, out=tmp_path / "rest", restart=tmp_path / "stopped")
    assert_same_record(tmp_path / "full", tmp_path / "rest")


def test_a_failed_run_keeps_its_rows(tmp_path):
    proc = run_cli("run", OPEN_CELL, "--quiet", "--set", "mesh.cells=50", "--set", 'output.times=["0.25*t1"]',
                   "--set", 'scheme.family="supg"', "--set", 'scheme.ts="cn"', "--out", tmp_path / "o",
                   "-snes_max_it", "1")
    assert proc.returncode == 2 and "SNES reason" in proc.stderr
    rec = spacetime.read(tmp_path / "o")
    assert rec.t[0] == 0.0 and bool(rec.attrs["complete"]) is False


@pytest.mark.parametrize("value", ["1", "-1", "10001", "2.5", "true", '"many"'])
def test_bad_spacetime_rows(value, tmp_path):
    proc = run_cli("run", OPEN_CELL, "--quiet", "--set", f"output.spacetime_rows={value}", "--out", tmp_path / "o")
    assert one_error_line(proc) and "output.spacetime_rows" in proc.stderr, proc.stderr
    assert not (tmp_path / "o").exists()


def test_no_record_when_disabled(tmp_path):
    proc = run_cli("run", OPEN_CELL, *SCENE, "--set", "output.spacetime_rows=0", "--out", tmp_path / "o")
    assert proc.returncode == 0, proc.stderr
    assert not (tmp_path / "o" / spacetime.NAME).exists() and (tmp_path / "o" / "fields.xdmf").is_file()


# -- the picture -----------------------------------------------------------------------------
L, T = 1000.0, 100.0


def write_synthetic(folder, t, x_edges, R, h):
    """A spacetime.h5 written by hand, in the documented layout."""
    folder.mkdir(parents=True, exist_ok=True)
    with h5py.File(folder / spacetime.NAME, "w") as h5:
        for name, value in (("t", t), ("x_edges", x_edges), ("R", R), ("h_tilde", h)):
            h5[name] = value


def viridis_values(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The colormap value in [0, 1] of each pixel colour (the nearest of viridis's 256 colours),
    and the distance to that colour."""
    lut = matplotlib.colormaps["viridis"](np.linspace(0, 1, 256))[:, :3]
    colours, index = np.unique(rgb.reshape(-1, 3), axis=0, return_inverse=True)
    d = ((colours[:, None, :] - lut[None]) ** 2).sum(axis=-1)
    index = index.reshape(rgb.shape[:-1])
    return (d.argmin(axis=1) / 255.0)[index], np.sqrt(d.min(axis=1))[index]


def test_the_space_time_picture_shows_a_known_record(tmp_path, caplog):
    """R = t/T where x < L/2 and 0 elsewhere: the right half of the picture is the colormap's zero
    colour, the left half brightens from bottom to top as t does, on labelled axes."""
    t, x_edges = np.linspace(0.0, T, 51), np.linspace(0.0, L, 101)
    xc = 0.5 * (x_edges[1:] + x_edges[:-1])
    R = np.where(xc[None, :] < L / 2, t[:, None] / T, 0.0).astype(np.float32)
    h = np.broadcast_to(0.1 * xc, R.shape).astype(np.float32)
    write_synthetic(tmp_path / "run", t, x_edges, R, h)
    with caplog.at_level("WARNING", logger="fem.open_cell.view"):
        v = view.render(tmp_path / "run")
    assert v.source == spacetime.NAME and any("no output frames" in r.getMessage() for r in caplog.records)
    img = matplotlib.image.imread(v.png)
    assert img.shape[:2] == (650, 1400)
    ax = v.spacetime_axes
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [d]", "t [1/Γ]")
    assert ax.get_xlim() == (0.0, L) and ax.get_ylim() == (0.0, T)
    assert len(ax.get_xticks()) >= 3 and len(ax.get_yticks()) >= 3
    assert "R [d]" in [a.get_ylabel() for a in v.figure.axes]            # the colour bar
    assert [a.get_ylabel() for a in v.profile_axes] == ["R [d]", "h̃ [d]"]
    assert v.profile_axes[1].get_xlabel() == "x [d]"
    top, bottom, left, right = view.pixel_box(v.figure, ax)
    assert 300 < bottom - top < 650 and 400 < right - left < 800
    inner = img[top + 3:bottom - 3, left + 3:right - 3, :3]
    values, distance = viridis_values(inner)
    assert distance.max() < 0.02                             # every pixel is a colormap colour
    half = inner.shape[1] // 2
    assert np.all(values[:, half + 3:] == 0.0)               # R = 0: the zero colour
    # left half: the value at each pixel row is t/T of the row drawn there
    rows = np.arange(inner.shape[0])
    t_pixel = T * (1 - (rows + 3.5) / (bottom - top))
    expected = np.clip(t_pixel / T, 0, 1)[:, None]
    band, pixel = 0.5 / 50, 1.5 / (bottom - top)         # half a row's band, the box's rounding
    assert np.all(np.abs(values[:, :half - 3] - expected) <= band + pixel + 1 / 255)
    assert values[-1, 0] < 0.03 and values[0, 0] > 0.97


@pytest.mark.slow
def test_fem_view_of_a_run_and_its_animation(serial_run, tmp_path):
    png, gif = tmp_path / "v.png", tmp_path / "a.gif"
    proc = run_cli("view", serial_run, "--png", png, "--animate", gif, "--fps", "10")
    assert proc.returncode == 0, proc.stderr
    assert "WARNING" not in proc.stderr
    img = matplotlib.image.imread(png)
    assert img.shape[:2] == (650, 1400)
    v = view.render(serial_run, tmp_path / "again.png")      # the same picture, to find the axes
    assert np.array_equal(matplotlib.image.imread(tmp_path / "again.png"), img)
    top, bottom, left, right = view.pixel_box(v.figure, v.spacetime_axes)
    panel = img[top + 2:bottom - 2, left + 2:right - 2, :3]
    colours = np.unique((panel * 255).round().reshape(-1, 3), axis=0)
    assert len(colours) > 100                                # a resolved picture, not a few bands
    legend = v.profile_axes[0].get_legend()
    assert [tx.get_text() for tx in legend.get_texts()] == [f"{t:.4g}" for t in read_fields(serial_run)["times"]]
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == ROWS and im.info["duration"] == 100
        frames = []
        for k in (0, ROWS // 2, ROWS - 1):
            im.seek(k)
            frames.append(np.asarray(im.convert("RGB")))
    assert not np.array_equal(frames[0], frames[1]) and not np.array_equal(frames[1], frames[2])


def test_an_animation_has_at_most_200_frames():
    rows = view.frame_rows(401)
    assert len(rows) == 200 and rows[0] == 0 and rows[-1] == 400 and np.all(np.diff(rows) > 0)
    assert np.array_equal(view.frame_rows(37), np.arange(37))


def test_without_a_record_the_picture_says_it_uses_the_frames(tmp_path, caplog):
    out = tmp_path / "o"
    assert run_cli("run", OPEN_CELL, *SCENE, "--set", "output.spacetime_rows=0", "--out", out).returncode == 0
    with caplog.at_level("WARNING", logger="fem.open_cell.view"):
        v = view.render(out)
    assert v.source == "fields.xdmf"
    assert "output frames only" in v.spacetime_axes.get_title()
    assert any("no spacetime.h5" in r.getMessage() for r in caplog.records)
    proc = run_cli("view", out)
    assert proc.returncode == 0 and "WARNING" in proc.stderr and "no spacetime.h5" in proc.stderr


def test_bad_folders_and_options(serial_run, tmp_path):
    assert one_error_line(run_cli("view", tmp_path / "missing"))
    (tmp_path / "empty").mkdir()
    assert one_error_line(run_cli("view", tmp_path / "empty"))
    (tmp_path / "corrupt").mkdir()
    (tmp_path / "corrupt" / spacetime.NAME).write_bytes(b"not an HDF5 file")
    proc = run_cli("view", tmp_path / "corrupt")
    assert one_error_line(proc) and "spacetime.h5" in proc.stderr
    proc = run_cli("view", serial_run, "--png", tmp_path / "v.png", "--animate", tmp_path / "a.avi")
    assert one_error_line(proc) and ".gif" in proc.stderr and not (tmp_path / "v.png").exists()
    proc = run_cli("view", serial_run, "--png", tmp_path / "v.png", "--animate", tmp_path / "a.gif", "--fps", "0")
    assert one_error_line(proc) and "--fps" in proc.stderr
    proc = run_cli("view", serial_run, "--png", tmp_path / "nowhere" / "v.png")
    assert one_error_line(proc) and "cannot write" in proc.stderr
    proc = run_cli("view", serial_run, "--png", tmp_path / "v.xyz")        # a type matplotlib cannot write
    assert one_error_line(proc) and "cannot write" in proc.stderr


def test_malformed_spacetime_file_is_one_error_line(tmp_path):
    import h5py

    (tmp_path / "bad").mkdir()
    with h5py.File(tmp_path / "bad" / spacetime.NAME, "w") as h5:     # 0-d arrays where 1-d belong
        for k in ("t", "x_edges", "R", "h_tilde"):
            h5[k] = 1.0
    proc = run_cli("view", tmp_path / "bad")
    assert one_error_line(proc) and "spacetime.h5" in proc.stderr, proc.stderr


@pytest.mark.slow
@pytest.mark.parametrize("ranks", [None, pytest.param(2, marks=pytest.mark.mpi)])   # mpi: the 2-rank case
def test_a_checkpoint_with_broken_spacetime_rows_is_refused(ranks, tmp_path):
    """Rows missing or of the wrong shape: one error line on every rank count, no hang."""
    import h5py

    half = [*SCENE, "--set", 'output.times=["0.5*t1", "t1"]']
    assert run_cli("run", OPEN_CELL, *half, "--out", tmp_path / "half").returncode == 0
    from fem.open_cell import checkpoint

    with h5py.File(tmp_path / "half" / "checkpoint.h5", "a") as h5:
        del h5["spacetime/x_edges"]
        h5.attrs["checksum"] = checkpoint.checksum(h5)    # a consistent file of the wrong structure
    proc = run_cli("run", OPEN_CELL, *SCENE, "--set", 'output.times=["0.5*t1", "t1", "t2"]',
                   "--out", tmp_path / "rest", "--restart", tmp_path / "half", ranks=ranks, timeout=300)
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("fem: error:")]
    assert proc.returncode != 0 and "Traceback" not in proc.stderr, proc.stderr   # mpirun adds its own lines
    assert len(errors) == 1 and "checkpoint" in errors[0] and "spacetime/x_edges" in errors[0], proc.stderr
    assert not (tmp_path / "rest").exists()


def test_mp4_needs_ffmpeg(serial_run, tmp_path):
    from matplotlib import animation

    proc = run_cli("view", serial_run, "--png", tmp_path / "v.png", "--animate", tmp_path / "a.mp4")
    if animation.writers.is_available("ffmpeg"):
        assert proc.returncode == 0 and (tmp_path / "a.mp4").stat().st_size > 0
    else:
        assert one_error_line(proc) and "ffmpeg" in proc.stderr


def test_recording_does_not_change_the_run(tmp_path):
    """Sampling the state for spacetime.h5 leaves the fields, the steps and the outflow bitwise as they are."""
    from fem.core.fields import read_fields

    base = ["--quiet", "--set", "mesh.cells=200", "--set", 'output.times=["0.5*t1", "t1", "t_exit"]']
    for rows in (0, 400):
        assert run_cli("run", OPEN_CELL, *base, "--set", f"output.spacetime_rows={rows}",
                       "--out", tmp_path / str(rows)).returncode == 0
    a, b = read_fields(tmp_path / "0"), read_fields(tmp_path / "400")
    for name in ("R", "h_tilde"):
        assert all(np.array_equal(u, v) for u, v in zip(a[name], b[name]))
    assert summary(tmp_path / "0")["steps"] == summary(tmp_path / "400")["steps"]
    assert (tmp_path / "0" / "outflow.csv").read_bytes() == (tmp_path / "400" / "outflow.csv").read_bytes()
    assert not (tmp_path / "0" / spacetime.NAME).exists() and (tmp_path / "400" / spacetime.NAME).exists()
