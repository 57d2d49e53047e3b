"""Property-based fuzzing of fem's input: generated scenes and command lines (hypothesis).

Each example is a scene file (valid and invalid values, types, keys, output-time expressions,
TOML syntax), sometimes a mesh file (bad vertices or cells), and a `fem run` command line
(`--set` overrides, stray flags).  `run_example` runs it in-process, in its own folder, and
judges the outcome.  Allowed:

* exit 0: the run completed (summary.json complete, every number and field value finite),
  and nothing was written outside --out;
* exit 2 with exactly one `fem: error:` line on stderr.

Anything else is a finding: a traceback, another exit status, a hang (60 s), a NaN in a
finished run, or a file written outside --out.  Valid examples are kept cheap (≤ 12 cells,
a few output times), so that a run that does not end quickly is a finding too.

Used by tests/test_fuzz.py (about 200 examples, fixed seed) and demos/fuzz_report.py (5000).
"""
from __future__ import annotations

import contextlib
import json
import math
import signal
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from hypothesis import strategies as st

from in_process import run_fem

VALID = {
    "model.exchange": st.sampled_from(["saturated", "interpolated"]),
    "model.velocity": st.sampled_from(["linear", "constant", "power"]),
    "model.d": st.floats(0.5, 2.0),
    "model.gamma": st.floats(0.5, 2.0),
    "model.v_uh": st.floats(1.0, 5.0),
    "model.eta": st.floats(0.05, 0.3),
    "model.xi_prime": st.floats(1.0, 10.0),
    "model.alpha": st.floats(0.5, 2.0),
    "model.v0": st.floats(1.0, 5.0),
    "cell.L": st.floats(200.0, 2000.0),
    "cell.R0": st.sampled_from([0.0, 0.5, 1.0]),
    "cell.R_in": st.sampled_from([0.0, 0.0, 0.05]),
    "mesh.cells": st.integers(4, 12),
    "mesh.grading": st.floats(1.0, 3.0),
    "mesh.refine_at": st.sampled_from(["top", "bottom", "both"]),
    "scheme.family": st.sampled_from(["dg", "supg"]),
    "scheme.degree": st.sampled_from([0, 1, 2]),
    "scheme.ts": st.sampled_from(["ssp", "cn", "beuler"]),
    "scheme.cfl": st.floats(0.1, 0.3),
    "scheme.limiter": st.booleans(),
    "scheme.dead_zone": st.booleans(),
    "scheme.assembler": st.sampled_from(["auto", "dolfinx", "fused"]),
    "output.fields": st.booleans(),
    "output.spacetime_rows": st.integers(0, 5),
    "output.resolution_check": st.booleans(),
}
KEYS = list(VALID)
BAD_VALUES = st.one_of(
    st.sampled_from(["", "abc", "dg ", "1", "nan", "t1", "../../etc/passwd", "\u00e9\u00e8", "x" * 300]),
    st.sampled_from([0, -1, -0.0, 1e308, -1e308, 1e-308, 10**20, -(10**20), 3, 7, 2**31, 1e9, 0.5]),
    st.sampled_from([math.nan, math.inf, -math.inf]),
    st.booleans(),
    st.lists(st.integers(-2, 2), max_size=3),
    st.sampled_from([{"a": 1}, {}, [[]], ["t1"], [1.5]]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(),
)
TIME_ATOMS = st.sampled_from(["t1", "t_exit", "t2", "t_end", "t3", "x", "0", "-1", "0.01", "1e300", "1e-300",
                              "0.05*t1", "0.1*t1", "0.5*t1", "t1 + 1", "t1 - t1", "2*t_end", "t1/0", "t1**1000",
                              "__import__('os')", "t1 +", "(t1", "t1)", "abs(t1)", "t1; t2", "nan", "inf",
                              "0.3*t1", "t_exit - t1", "1e-3*t_end", "t1*1e300", "-t1", "+t1", "t1 * 0.2"])
CHEAP_TIMES = st.lists(st.sampled_from(["0.02*t1", "0.05*t1", "0.1*t1", "0.2*t1", "0.4*t1", "t1"]),
                       min_size=1, max_size=3, unique=True).map(
    lambda ts: sorted(ts, key=lambda t: float(t.split("*")[0]) if "*" in t else 1.0))
SET_STRINGS = st.sampled_from(["abc", "model.eta", "model.eta=", "model.eta=[", "a.b.c=1", "model=1",
                               "model.nope=1", "nope.eta=1", ".eta=1", "model.=1", "model.eta=0.1",
                               "mesh.cells=8", "scheme.cfl=0.2", "output.times=[\"0.1*t1\"]",
                               "output.times=\"t1\"", "mesh.cells=1e9", "scheme.ts=\"bdf\"", "cell.L=-5",
                               "model.eta=nan", "mesh.cells=-3", "scheme.degree=7", "output.times=[]"])
STRAY_FLAGS = st.sampled_from([["--restart", "nowhere"], ["--bogus"], ["--set"], ["--out"], ["--quiet"],
                               ["--overwrite"], ["extra_positional"]])
MESH_KINDS = st.sampled_from(["good", "nan", "unsorted", "duplicate", "outside", "two", "bad-cell", "garbage",
                              "missing", "empty-cells"])


@dataclass
class Example:
    values: dict                                  # "section.key" → value
    times: list | object
    sets: list = field(default_factory=list)
    flags: list = field(default_factory=list)
    mesh: str | None = None
    corrupt: tuple | None = None                  # (position fraction, character) for a TOML syntax error
    surface: bool = False                         # a 2-D scene ([table], [heap])


# 2-D scenes: a small table (a few dozen triangles), the cheap output times of the 1-D scenes
VALID_2D = {
    "model.exchange": st.sampled_from(["saturated", "interpolated"]),
    "model.velocity": st.sampled_from(["linear", "constant", "power"]),
    "model.theta_n": st.floats(0.3, 0.8),
    "model.eta": st.floats(0.05, 0.3),
    "model.v_uh": st.floats(1.0, 5.0),
    "model.xi_prime": st.floats(1.0, 10.0),
    "table.shape": st.sampled_from(["rectangle", "disc", "lshape", "polygon"]),
    "table.cell_size": st.floats(2.5, 4.0),
    "table.angle": st.floats(-90.0, 90.0),
    "table.walls": st.sampled_from([[], ["left"], ["rim"], ["side1", "side2"], ["top", "bottom"]]),
    "heap.h0": st.sampled_from(["theta_max * delta", "0.5 * delta", "theta_max * min(delta, abs(x))", 0.0]),
    "heap.R0": st.sampled_from([0.0, 0.5, "0.1 * delta"]),
    "heap.source": st.sampled_from([0.0, 0.05, "0.1 * max(0, 3 - r)"]),
    "scheme.degree": st.sampled_from([0, 1]),
    "scheme.direction": st.sampled_from(["vertex", "cell"]),
    "scheme.step_fraction": st.floats(0.3, 1.0),
    "output.fields": st.booleans(),
}
KEYS_2D = list(VALID_2D)
SIZES_2D = {"rectangle": [16.0, 12.0], "disc": [8.0], "lshape": [16.0]}
POLYGON = [[0.0, 0.0], [14.0, 0.0], [14.0, 10.0], [5.0, 12.0], [0.0, 10.0]]


@st.composite
def table_examples(draw) -> Example:
    """A small valid 2-D scene, then some of its values, keys, times and syntax replaced."""
    keys = draw(st.lists(st.sampled_from(KEYS_2D), max_size=6, unique=True))
    values = {"table.shape": "disc"}
    values.update({k: draw(VALID_2D[k]) for k in keys})
    bad_keys = st.lists(st.sampled_from(KEYS_2D + ["table.size", "table.vertices", "table.file", "heap.nope",
                                                   "table.nope"]), min_size=1, max_size=2, unique=True)
    for k in draw(st.one_of(st.just([]), st.just([]), bad_keys)):           # a third of them: bad values
        values[k] = draw(BAD_VALUES)
    times = draw(st.one_of(CHEAP_TIMES, CHEAP_TIMES, st.lists(TIME_ATOMS, min_size=1, max_size=1), BAD_VALUES))
    corrupt = draw(st.one_of(*[st.none()] * 8, st.tuples(st.floats(0, 1), st.sampled_from(list('[]="\n{,.#')))))
    return Example(values, times, corrupt=corrupt, surface=True)


@st.composite
def examples(draw) -> Example:
    """A scene that starts valid and cheap, then some of its values, keys, times, syntax, mesh and
    command line replaced."""
    keys = draw(st.lists(st.sampled_from(KEYS), max_size=6, unique=True))
    values = {k: draw(VALID[k]) for k in keys}
    bad_keys = st.lists(st.sampled_from(KEYS + ["model.nope", "nope.key", "cell", "output.extra"]),
                        min_size=1, max_size=2, unique=True)
    for k in draw(st.one_of(st.just([]), st.just([]), bad_keys)):           # a third of them: bad values
        values[k] = draw(BAD_VALUES)
    times = draw(st.one_of(CHEAP_TIMES, CHEAP_TIMES, CHEAP_TIMES, st.lists(TIME_ATOMS, min_size=1, max_size=1),
                           st.lists(TIME_ATOMS, min_size=0, max_size=3), BAD_VALUES))
    sets = draw(st.one_of(st.just([]), st.just([]), st.lists(SET_STRINGS, min_size=1, max_size=2)))
    flags = draw(st.one_of(st.just([]), st.just([]), st.just([]), STRAY_FLAGS))
    mesh = draw(st.one_of(st.none(), st.none(), st.none(), st.none(), MESH_KINDS))
    corrupt = draw(st.one_of(*[st.none()] * 8, st.tuples(st.floats(0, 1), st.sampled_from(list('[]="\n{,.#')))))
    return Example(values, times, sets, flags, mesh, corrupt)


# -- writing an example ------------------------------------------------------------------------
def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def scene_text(ex: Example, mesh_path: Path | None = None) -> str:
    """The TOML text of an example: 1-D ([cell], [mesh]) or 2-D ([table], [heap]), then corrupted."""
    names = ("model", "table", "heap", "scheme", "output") if ex.surface else ("model", "cell", "mesh", "scheme",
                                                                              "output")
    sections: dict = {name: {} for name in names}
    top = {}
    for key, v in ex.values.items():
        if "." in key:
            sec, name = key.split(".", 1)
            sections.setdefault(sec, {})[name] = v
        else:
            top[key] = v
    if ex.surface:
        _complete_table(sections["table"])
    if mesh_path is not None:
        sections["mesh"]["file"] = str(mesh_path)
    sections["output"]["times"] = ex.times
    lines = [f"{k} = {toml_value(v)}" for k, v in top.items()]
    for sec, kv in sections.items():
        lines.append(f"[{sec}]")
        lines += [f"{k} = {toml_value(v)}" for k, v in kv.items()]
    text = "\n".join(lines) + "\n"
    if ex.corrupt is not None:
        pos = int(ex.corrupt[0] * len(text))
        text = text[:pos] + ex.corrupt[1] + text[pos:]
    return text


def _complete_table(table: dict) -> None:
    """A table's size (or vertices) and cell size, unless the example set them."""
    shape = table.get("shape")
    if "size" not in table and isinstance(shape, str) and shape in SIZES_2D:
        table["size"] = SIZES_2D[shape]
    if "vertices" not in table and shape == "polygon":
        table["vertices"] = POLYGON
    table.setdefault("cell_size", 3.0)


def write_mesh(kind: str, folder: Path, L: float = 1000.0) -> Path:
    path = folder / "mesh.xdmf"
    if kind == "missing":
        return folder / "no_such_mesh.xdmf"
    if kind == "garbage":
        path.write_bytes(b"\x00\xffnot a mesh<<<")
        return path
    import meshio

    x = np.linspace(0.0, L, 9)
    cells = np.stack([np.arange(8), np.arange(1, 9)], axis=1)
    if kind == "nan":
        x[3] = np.nan
    elif kind == "unsorted":
        x[[2, 5]] = x[[5, 2]]
    elif kind == "duplicate":
        x[4] = x[3]
    elif kind == "outside":
        x = x * 1.5 - 10.0
    elif kind == "two":
        x, cells = np.array([0.0, L]), np.array([[0, 1]])
    elif kind == "bad-cell":
        cells[2] = [2, 40]
    elif kind == "empty-cells":
        cells = np.zeros((0, 2), dtype=int)
    meshio.write(path, meshio.Mesh(np.stack([x, 0 * x], axis=1), [("line", cells)]))
    return path


# -- running and judging one ----------------------------------------------------------------------
class Hang(Exception):
    pass


@contextlib.contextmanager
def _alarm(seconds: int):
    def fire(signum, frame):
        raise Hang(f"no end after {seconds} s")

    previous = signal.signal(signal.SIGALRM, fire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@dataclass
class Outcome:
    ok: bool
    code: object
    why: str
    stderr: str
    argv: list
    scene: str


def _finite(obj) -> bool:
    if isinstance(obj, float):
        return math.isfinite(obj)
    if isinstance(obj, dict):
        return all(_finite(v) for v in obj.values())
    if isinstance(obj, list):
        return all(_finite(v) for v in obj)
    return True


def run_example(ex: Example, folder: Path, timeout: int = 60) -> Outcome:
    """Run one example in `folder` (its working directory) and judge it."""
    folder.mkdir(parents=True, exist_ok=True)
    mesh_path = write_mesh(ex.mesh, folder, float(ex.values.get("cell.L", 1000.0))
                           if isinstance(ex.values.get("cell.L"), float) and math.isfinite(ex.values["cell.L"])
                           and 0 < ex.values["cell.L"] < 1e9 else 1000.0) if ex.mesh else None
    text = scene_text(ex, mesh_path)
    scene = folder / "scene.toml"
    scene.write_text(text)
    out = folder / "out"
    argv = ["run", str(scene), "--out", str(out), "--quiet"]
    for s in ex.sets:
        argv += ["--set", s]
    argv += ex.flags
    before = set(p.name for p in folder.iterdir())
    code, why, stderr = None, "", ""
    try:
        with _alarm(timeout):
            proc = run_fem(*argv, cwd=folder)
        code, stderr = proc.returncode, proc.stderr
    except Hang as exc:
        why = f"hang: {exc}"
    except Exception:                              # noqa: BLE001 (a traceback is the finding)
        why = "traceback: " + traceback.format_exc(limit=8)
    if not why:
        why = _judge(code, stderr, out, folder, before)
    return Outcome(not why, code, why, stderr, argv, text)


def _judge(code, stderr: str, out: Path, folder: Path, before: set) -> str:
    if "Traceback" in stderr:
        return "traceback on stderr"
    extra = set(p.name for p in folder.iterdir()) - before - {"out"}
    if extra:
        return f"wrote outside --out: {sorted(extra)}"
    if code == 2:
        errors = [ln for ln in stderr.splitlines() if ln.startswith("fem: error:")]
        return "" if len(errors) == 1 else f"exit 2 with {len(errors)} 'fem: error:' lines"
    if code != 0:
        return f"exit status {code!r}"
    summary = out / "summary.json"
    if not summary.is_file():
        return "exit 0 without summary.json"
    s = json.loads(summary.read_text())
    if s.get("complete") is not True:
        return "exit 0 but summary.json is not complete"
    if not _finite(s):
        return "a non-finite number in summary.json"
    if s.get("dimension") == 2:
        if (out / "fields.xdmf").is_file():
            from fem.table.view import read_frames

            f = read_frames(out)
            if not all(np.all(np.isfinite(u)) for u in f.h + f.R):
                return "a non-finite field value"
        return ""
    if (out / "fields.xdmf").is_file():
        from fem.core.fields import read_fields

        f = read_fields(out)
        if not all(np.all(np.isfinite(u)) for n in ("R", "h_tilde") for u in f[n]):
            return "a non-finite field value"
    return ""


def run_in_temporary_folder(ex: Example) -> Outcome:
    """`run_example` in a fresh temporary folder, removed once the example is judged."""
    import shutil
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="fem-fuzz-"))
    try:
        return run_example(ex, folder)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
