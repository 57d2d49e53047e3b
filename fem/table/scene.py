"""2-D scenes: a heap on a table, read from TOML, stepped with PETSc TS and written for ParaView.

A 2-D scene has a ``[table]`` section (fem.table) and a ``[heap]`` section::

    [model]                  # the keys of a 1-D scene, plus
    theta_n = 0.5            # the neutral slope θ_n (rad)
    [table]
    shape = "disc"           # "rectangle" | "disc" | "lshape" | "polygon"; or file = "table.msh"
    size = [300.0]           # rectangle [a, b]; disc [radius]; lshape [outer side]
    vertices = [[0, 0], ...] # polygon only (counter-clockwise)
    angle = 0.0              # degrees, a rotation about the origin
    cell_size = 10.0
    walls = []               # the wall sides (fem.table); every other side is open
    [heap]
    h0 = "(theta_n + eta) * delta"   # an expression of x, y, r, delta and the [model] names
    R0 = 0.0                 # a number or an expression of the same names
    source = 0.0             # f(x, y, t): grains poured per unit area and time
    [scheme]
    layer = "fv"             # R as one mean per triangle, a limited linear reconstruction and midpoint fluxes
                             # (fem.table.finite_volume), or "dg": the DG forms of `degree`
    degree = 0               # a "dg" layer: DG-P0 (monotone), or DG-P1 (vertex-based limiter; degree = 1
                             # alone means layer = "dg")
    direction = "vertex"     # s from the vertex-averaged ∇h (continuous P1), or "cell" (each triangle's ∇h)
    hamiltonian = "corrected"  # |∇h| at the vertices: Hopf–Lax on curvature-corrected values, "fitted" (cubic
                             # least-squares gradients: no mesh imprint, fem.table.fitted), or "hopf-lax"
    step_fraction = 0.9      # Δt = step_fraction × (the SSP coefficient) × the forward-Euler bound
    epsilon = 1e-3           # the direction's regularisation, ε/θ_n
    assembler = "fused"      # the R form: FFCx's kernels in one numba loop (fem.table.compiled_stage), or
                             # "dolfinx" (DOLFINx's assembler, the reference; equal to 1e-14)
    dead_zone = true         # "fv" with the interpolated exchange and no source: R ≡ 0 on the drained set,
                             # where no characteristic from the layer reaches (fem.table.drained)
    [output]
    times = ["t2", "t_end"]  # numbers or expressions of t1, t_exit, t2, t_end: the events of the
                             # 1-D open cell of length δ_max (the largest distance to an open edge)
    fields = true            # fields.xdmf: h (vertices), R, |∇h| and Q(R)s (triangles)
    records = 2000           # rows of outflow.csv (the outflow of every open side against time)
    [steady]                 # optional: the equilibrium of a pouring scene, not its transient
    tolerance = 1e-4         # |outflow − source| / source (fem.table.steady); residual = 1e-2,
                             # window = 10, max_steps = 100000.  One frame, no output.times.

``delta`` is the distance to the nearest open edge, ``r`` the distance to the origin;
the [model] names are d, gamma, v0, alpha, xi_prime, v_uh, eta, theta_n and theta_max = θ_n + η.
"""
from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fem import model as M
from fem.core import scene_file
from fem.core.errors import SceneError
from fem.table.options import check_scheme_options
from fem.table.steady import SteadySpec

MODEL_NAMES = ("d", "gamma", "v0", "alpha", "xi_prime", "v_uh", "eta", "theta_n", "theta_max")
FIELD_NAMES = ("x", "y", "r", "delta") + MODEL_NAMES


@dataclass(frozen=True)
class HeapSpec:
    h0: float | str = "(theta_n + eta) * delta"   # the heap h(x, y, 0): an expression of x, y, r, delta and
                                                  # the [model] names
    R0: float | str = 0.0                         # the rolling layer R(x, y, 0) ≥ 0: a number or an expression
    source: float | str = 0.0                     # f(x, y, t) ≥ 0: grains poured per unit area and time


@dataclass(frozen=True)
class TableSchemeSpec:
    degree: int = 0                  # the polynomial degree of R: DG-P0 (monotone) or DG-P1 (vertex-based limiter)
    direction: str = "vertex"        # s from the vertex-averaged ∇h (continuous P1), or "cell" (each triangle's)
    hamiltonian: str = "corrected"   # |∇h| at the vertices: Hopf–Lax on curvature-corrected values, "fitted"
                                     # (cubic least-squares gradients, fem.table.fitted), or "hopf-lax"
    step_fraction: float = 0.9       # Δt as a fraction of the stable step (the SSP coefficient × forward Euler's)
    epsilon: float = 1e-3            # the direction's regularisation, ε/θ_n
    assembler: str = "fused"         # the R form: FFCx's kernels in one numba loop, or "dolfinx" (the reference)
    layer: str = "fv"                # R as a finite volume with a limited linear reconstruction and midpoint
                                     # fluxes ("fv", fem.table.finite_volume), or the DG-P0/P1 forms ("dg");
                                     # degree = 1 alone means "dg"
    dead_zone: bool = True           # the finite volume under an exchange that vanishes with R, without a
                                     # source: R ≡ 0 imposed on the drained set (fem.table.drained)


@dataclass(frozen=True)
class TableOutputSpec:
    times: tuple = ("t2", "t_end")   # numbers or expressions of t1, t_exit, t2, t_end: the events of the 1-D
                                     # open cell of length δ_max (the largest distance to an open edge)
    fields: bool = True              # write fields.xdmf: h (vertices), R, |∇h| and Q(R)s (triangles)
    records: int = 2000              # rows of outflow.csv (the outflow of every open side against time)


@dataclass(frozen=True)
class TableScene:
    model: M.ModelSpec
    theta_n: float
    table: object
    heap: HeapSpec
    scheme: TableSchemeSpec
    output: TableOutputSpec
    name: str = "scene"
    base_dir: str = "."
    steady: SteadySpec | None = None  # [steady]: solve for the equilibrium (fem.table.steady)

    def names(self) -> dict:
        m = self.model
        out = {k: getattr(m, k) for k in MODEL_NAMES if hasattr(m, k)}
        out.update(theta_n=self.theta_n, theta_max=self.theta_n + m.eta)
        return out

    def table_model(self):
        from fem.table.scheme import TableModel

        return TableModel(M.build_model(self.model), self.theta_n, self.scheme.epsilon)

    def events(self, delta_max: float) -> dict:
        from fem.core import analytic

        return analytic.events(M.OpenCell(M.build_model(self.model), float(delta_max)).saturated_equivalent())


def from_dict(data: dict, name: str = "scene", base_dir: str = ".") -> TableScene:
    from fem.table.geometry import TableSpec

    allowed = {"model", "table", "heap", "scheme", "output", "steady"}
    unknown = set(data) - allowed
    if unknown:
        raise SceneError(f"unknown section(s) {sorted(unknown)} in a 2-D scene; allowed: {sorted(allowed)}")
    for sec in sorted(allowed):
        if not isinstance(data.get(sec, {}), dict):
            raise SceneError(f"[{sec}] must be a table")
    model_raw = dict(data.get("model", {}))
    theta_n = model_raw.pop("theta_n", 0.5)
    if isinstance(theta_n, bool) or not isinstance(theta_n, (int, float)) or not (0 < theta_n < 10):
        raise SceneError(f"model.theta_n must be a positive number (rad), got {theta_n!r}")
    model = M.model_spec_from_dict(model_raw)
    _check_events(model)
    parts = {}
    for sec, cls in (("table", TableSpec), ("heap", HeapSpec), ("scheme", TableSchemeSpec), ("output", TableOutputSpec)):
        raw = data.get(sec, {})
        if sec == "scheme" and "cfl" in raw:
            raise SceneError("scheme.cfl is the 1-D Courant number; a 2-D scene sets scheme.step_fraction "
                             "(Δt as a fraction of the stable step, default 0.9)")
        if sec == "scheme" and "layer" not in raw and raw.get("degree") == 1:
            raw = {**raw, "layer": "dg"}           # DG-P1 is a DG layer: degree = 1 alone names it
        parts[sec] = scene_file.section(cls, sec, raw, _typed)
    table = parts["table"]
    if table.file is not None:
        p = Path(table.file)
        table = type(table)(**{**table.__dict__, "file": str(p if p.is_absolute() else Path(base_dir) / p)})
    steady = None
    if "steady" in data:
        if "times" in data.get("output", {}):
            raise SceneError("a steady solve ([steady]) writes one frame, the equilibrium: remove output.times "
                             "(pseudo-time is not time)")
        steady = scene_file.section(SteadySpec, "steady", data["steady"], _typed)
        parts["output"] = TableOutputSpec(**{**parts["output"].__dict__, "times": ("t_end",)})
    sc = TableScene(model, float(theta_n), table, parts["heap"], parts["scheme"], parts["output"],
                      name, base_dir, steady)
    _validate(sc)
    return sc


def _check_events(model) -> None:
    """The model's events exist (as a 1-D scene checks on a cell of the default length 1000)."""
    from fem.core import analytic

    try:
        analytic.events(M.OpenCell(M.build_model(model), 1000.0).saturated_equivalent())
    except (ArithmeticError, ValueError) as exc:       # e.g. an overflowing power law
        raise SceneError(f"the model's events cannot be computed with these values ({exc})") from None


def _typed(sec, key, value, annotation):
    if annotation in ("tuple[float, ...]", "tuple[tuple[float, float], ...]", "tuple[str, ...]", "tuple"):
        if not isinstance(value, (list, tuple)):
            raise SceneError(f"{sec}.{key} must be a list, got {value!r}")
        if annotation == "tuple[float, ...]":
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                raise SceneError(f"{sec}.{key} must be a list of numbers, got {value!r}")
            return tuple(float(v) for v in value)
        if annotation == "tuple[tuple[float, float], ...]":
            ok = all(isinstance(p, (list, tuple)) and len(p) == 2 and all(
                isinstance(c, (int, float)) and not isinstance(c, bool) for c in p) for p in value)
            if not ok:
                raise SceneError(f"{sec}.{key} must be a list of [x, y] pairs, got {value!r}")
            return tuple((float(a), float(b)) for a, b in value)
        if annotation == "tuple[str, ...]":
            if not all(isinstance(v, str) for v in value):
                raise SceneError(f"{sec}.{key} must be a list of side names, got {value!r}")
        return tuple(value)
    return scene_file.typed(sec, key, value, annotation)


def _validate(sc: TableScene) -> None:
    s = sc.scheme
    check_scheme_options(s.degree, s.direction, s.hamiltonian, s.assembler, s.layer)
    if not (0 < s.step_fraction <= 1):
        raise SceneError(f"scheme.step_fraction must be in (0, 1] (1 is the monotone bound), got {s.step_fraction}")
    if not (0 < s.epsilon < 0.1):
        raise SceneError(f"scheme.epsilon must be in (0, 0.1), got {s.epsilon}")
    if sc.output.records < 2:
        raise SceneError(f"output.records must be ≥ 2, got {sc.output.records}")
    for key in ("h0", "R0", "source"):
        v = getattr(sc.heap, key)
        if isinstance(v, str):
            scene_file.parse_field(v, f"heap.{key}", FIELD_NAMES + (("t",) if key == "source" else ()))
    if sc.model.exchange == "interpolated" and sc.heap.R0 in (0, 0.0) and sc.heap.source in (0, 0.0):
        raise SceneError("the interpolated exchange vanishes with R: give a seed heap.R0 > 0 or a source "
                         "heap.source > 0, else nothing moves")
    if not sc.output.times:
        raise SceneError("output.times must name at least one time")
    if sc.steady is not None:
        _validate_steady(sc)


def _validate_steady(sc: TableScene) -> None:
    st, src = sc.steady, sc.heap.source
    if s_bad := [k for k, ok in (("tolerance", 0 < st.tolerance < 1), ("residual", 0 < st.residual <= 1),
                                 ("window", st.window >= 1), ("max_steps", st.max_steps >= 1)) if not ok]:
        raise SceneError(f"steady.{s_bad[0]} out of range: tolerance in (0, 1), residual in (0, 1], window and "
                         f"max_steps ≥ 1; got {st}")
    if sc.scheme.layer != "fv":
        raise SceneError("a steady solve steps each triangle at its own bound: it needs the finite volume "
                         f"(scheme.layer = \"fv\"), got scheme.layer = {sc.scheme.layer!r}")
    if depends_on_t(src):
        raise SceneError("a steady solve needs a source constant in time; heap.source depends on t")
    if not isinstance(src, str) and not src > 0:
        raise SceneError("a steady solve is for pouring scenes: the equilibrium is unique only under a source "
                         f"> 0 on every triangle (heap.source = {src!r})")


def depends_on_t(expr) -> bool:
    """Whether a field expression of the scene (a number or a string) uses the time t."""
    if not isinstance(expr, str):
        return False
    return any(isinstance(node, ast.Name) and node.id == "t" for node in ast.walk(ast.parse(expr, mode="eval")))


def load(path, overrides=()) -> TableScene:
    p = Path(path)
    data = scene_file.read_toml(p)
    for item in overrides:
        scene_file.apply_override(data, item)
    return from_dict(data, name=p.stem, base_dir=str(p.parent))


def field_function(value, key: str, names: dict, with_t: bool = False):
    """A number or an expression as a function of the point names (and t)."""
    if not isinstance(value, str):
        return lambda pts, t=0.0: np.full(len(pts["x"]), float(value))
    allowed = FIELD_NAMES + (("t",) if with_t else ())
    tree = scene_file.parse_field(value, key, allowed)

    def f(pts, t=0.0):
        with np.errstate(all="ignore"):
            v = scene_file.eval_field(tree, {**names, **pts, "t": t})
        return np.broadcast_to(np.asarray(v, float), np.shape(pts["x"])).copy()
    return f
