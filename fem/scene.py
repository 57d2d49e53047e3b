"""Scene files: a validated TOML description of one run.

A scene has five sections; every key is optional and takes the default shown::

    [model]                 # the physics (fem.model)
    exchange = "saturated"  # exchange law: "saturated" | "interpolated" (needs xi_prime and a seed)
    velocity = "linear"     # "linear" v = Γ(R+d) | "constant" v = v0 | "power" v = Γd^(1−α)(R+d)^α
    d = 1.0                 # grain size (linear, power)
    gamma = 1.0             # shear rate Γ (linear, power)
    v0 = 3.0                # constant velocity (constant)
    alpha = 1.5             # exponent α ≥ 0 (power)
    xi_prime = 3.0          # saturation length ξ' (interpolated); γ = v_uh/ξ'
    v_uh = 3.0              # uphill wave speed
    eta = 0.1               # θ_max − θ_n (rad)

    [cell]
    L = 1000.0              # cell length
    R0 = 0.0                # initial rolling layer R(x, 0) ≥ 0: a number, or an expression in x
                            # (and L), e.g. "10*exp(-((x - 950)/20)**2)" or "max(0, 2 - abs(x - 900)/10)"
    R_in = 0.0              # inflow rolling layer R(L, t) ≥ 0 (the interpolated model needs R0 or R_in)

    [mesh]                  # either a uniform/graded interval ...
    cells = 1000
    grading = 1.0           # largest/smallest cell size (geometric), 1 = uniform
    refine_at = "top"       # where the small cells go: "top" (x = L), "bottom" or "both"
    # file = "meshes/graded_top.msh"   ... or a mesh file read with meshio

    [scheme]
    family = "dg"           # "dg" (upwind DG) or "supg" (continuous Galerkin + SUPG)
    degree = 1              # DG: 0, 1, 2; SUPG: 1, 2
    ts = "ssp"              # explicit "ssp" | "euler" (DG only), implicit "cn" | "beuler" | "theta" | "bdf" | ...
    cfl = 0.3               # Δt · max speed / smallest cell
    limiter = true          # mass-conserving positivity limiter for R
    dead_zone = true        # interpolated exchange, R_in = 0, DG: R ≡ 0 above the exact edge x0 − v(0)t
    assembler = "auto"      # explicit DG: "fused" (one compiled call per stage, fem.fused; the
                            # default, "auto") or "dolfinx" (DOLFINx's assembler, the reference)

    [output]
    times = ["t1", "t2"]    # numbers, or expressions of t1, t_exit, t2, t_end (of the saturated
                            # exchange with the same velocity law and v_uh)
    fields = true           # write fields.xdmf
    spacetime_rows = 400    # rows of spacetime.h5 (R and h̃ resolved in time, for `fem view`);
                            # 0: no record, else 2 ≤ rows ≤ 10000
    resolution_check = true # interpolated exchange: check the exact edge, and run once more on every
                            # other vertex to estimate the error (fem.resolution); warns if under-resolved

Unknown keys, wrong types and non-physical values raise `SceneError` with one
line saying what is wrong.
"""
from __future__ import annotations

import ast
import math
import operator
import tomllib

import numpy as np
from dataclasses import dataclass, field, replace
from pathlib import Path

from .errors import SceneError

EXPLICIT_TS = {"ssp": 2.0, "euler": 1.0}  # SSP coefficient of each explicit method


@dataclass(frozen=True)
class Scheme:
    """How the equations are discretised and stepped."""

    family: str = "dg"      # "dg" (upwind) or "supg" (continuous Galerkin)
    degree: int = 1
    ts: str = "ssp"         # PETSc TS type: explicit "ssp"/"euler", or implicit "cn", "beuler", "theta", "bdf", ...
    cfl: float = 0.5        # Δt · max speed / h_min
    limiter: bool = True    # mass-conserving positivity device for R
    dead_zone: bool = True  # R ≡ 0 above the exact edge where E(0) = 0 and R_in = 0 (fem.dead_zone)
    assembler: str = "auto"  # "fused" | "dolfinx" | "auto" (fused for explicit DG, DOLFINx otherwise)

    @property
    def explicit(self) -> bool:
        return self.ts in EXPLICIT_TS

    def cfl_limit(self) -> float | None:
        """Linear-stability CFL bound of an explicit DG-p scheme, None if implicit."""
        if not self.explicit:
            return None
        return EXPLICIT_TS[self.ts] / (2 * self.degree + 1)

    @property
    def label(self) -> str:
        return f"{self.family.upper()}-P{self.degree}"

    @property
    def fused(self) -> bool:
        """Whether the right-hand side is the fused compiled stage (fem.fused)."""
        return self.assembler == "fused" or (self.assembler == "auto" and self.explicit and self.family == "dg")


MAX_CELLS = 10_000_000
MAX_SPACETIME_ROWS = 10_000      # 10⁴ rows × 2000 columns × 2 fields in float32: 160 MB
IMPLICIT_TS = ("cn", "beuler", "theta", "bdf", "arkimex", "rosw", "alpha", "glle")


@dataclass(frozen=True)
class ModelSpec:
    exchange: str = "saturated"
    velocity: str = "linear"
    d: float = 1.0
    gamma: float = 1.0
    v0: float = 3.0
    alpha: float = 1.5
    xi_prime: float = 3.0
    v_uh: float = 3.0
    eta: float = 0.1


MODEL_KEYS = {"linear": {"d", "gamma"}, "constant": {"v0"}, "power": {"d", "gamma", "alpha"},
              "saturated": set(), "interpolated": {"xi_prime"}}


@dataclass(frozen=True)
class CellSpec:
    L: float = 1000.0
    R0: float | str = 0.0
    R_in: float = 0.0

    def R0_function(self):
        """R(x, 0) as a function of an array of x (numbers and expressions alike)."""
        if isinstance(self.R0, str):
            tree = _parse_field(self.R0, "cell.R0")

            def R0_of(x):            # inf/nan are checked by the callers, not warned about
                with np.errstate(all="ignore"):
                    value = np.asarray(_eval_field(tree, {"x": x, "L": self.L}), float)
                return np.broadcast_to(value, np.shape(x)).copy()
            return R0_of
        return lambda x: np.full(np.shape(x), float(self.R0))

    @property
    def uniform_zero_seed(self) -> bool:
        """R(x, 0) = 0 and R(L, t) = 0: the analytic stages apply to the saturated exchange."""
        return not isinstance(self.R0, str) and self.R0 == 0.0 and self.R_in == 0.0


@dataclass(frozen=True)
class MeshSpec:
    cells: int = 1000
    grading: float = 1.0
    refine_at: str = "top"
    file: str | None = None


@dataclass(frozen=True)
class OutputSpec:
    times: tuple = ("t1", "t2")
    fields: bool = True
    spacetime_rows: int = 400
    resolution_check: bool = True   # interpolated exchange: check the exact edge and a coarser companion


@dataclass(frozen=True)
class Scene:
    model: ModelSpec = field(default_factory=ModelSpec)
    cell: CellSpec = field(default_factory=CellSpec)
    mesh: MeshSpec = field(default_factory=MeshSpec)
    scheme: Scheme = field(default_factory=Scheme)
    output: OutputSpec = field(default_factory=OutputSpec)
    name: str = "scene"
    base_dir: str = "."

    def open_cell(self):
        from . import model as M

        m = self.model
        velocity = {"linear": lambda: M.LinearVelocity(m.gamma, m.d),
                    "constant": lambda: M.ConstantVelocity(m.v0),
                    "power": lambda: M.PowerLawVelocity(m.gamma, m.d, m.alpha)}[m.velocity]()
        exchange = (M.SaturatedExchange(m.v_uh) if m.exchange == "saturated"
                    else M.InterpolatedExchange(m.v_uh, m.xi_prime))
        return M.OpenCell(M.Model(velocity, exchange, m.eta), self.cell.L)

    def events(self) -> dict:
        """The events that output times may name: those of the saturated exchange."""
        from . import analytic

        return analytic.events(self.open_cell().saturated_equivalent())

    def output_times(self) -> list[float]:
        ev = self.events()
        times = [evaluate_time(t, ev) for t in self.output.times]
        if any(t < 0 for t in times):
            raise SceneError(f"output.times must be ≥ 0, got {times}")
        if any(b <= a for a, b in zip(times, times[1:])):
            raise SceneError(f"output.times must be strictly increasing, got {[round(t, 6) for t in times]}")
        return times

    def mesh_path(self) -> Path | None:
        if self.mesh.file is None:
            return None
        p = Path(self.mesh.file)
        return p if p.is_absolute() else Path(self.base_dir) / p


SECTIONS = {"model": ModelSpec, "cell": CellSpec, "mesh": MeshSpec, "scheme": Scheme, "output": OutputSpec}
_TYPES = {"float": (int, float), "int": (int,), "str": (str,), "bool": (bool,), "tuple": (list, tuple),
          "str | None": (str,), "float | str": (int, float, str)}


def _typed(section: str, key: str, value, annotation: str):
    expected = _TYPES[annotation]
    if isinstance(value, bool) and annotation in ("float", "int", "float | str"):
        raise SceneError(f"{section}.{key} must be a number, got {value!r}")
    if not isinstance(value, expected):
        raise SceneError(f"{section}.{key} must be of type {annotation}, got {type(value).__name__} {value!r}")
    if annotation in ("float", "float | str") and not isinstance(value, str):
        value = float(value)
        if not math.isfinite(value):
            raise SceneError(f"{section}.{key} must be finite, got {value}")
    if annotation == "tuple":
        value = tuple(value)
    return value


def from_dict(data: dict, name: str = "scene", base_dir: str = ".") -> Scene:
    """Build and validate a Scene from parsed TOML."""
    unknown = set(data) - set(SECTIONS)
    if unknown:
        raise SceneError(f"unknown section(s) {sorted(unknown)}; allowed: {sorted(SECTIONS)}")
    parts = {}
    for section, cls in SECTIONS.items():
        raw = data.get(section, {})
        if not isinstance(raw, dict):
            raise SceneError(f"[{section}] must be a table")
        fields_ = {f.name: f for f in cls.__dataclass_fields__.values()}
        bad = set(raw) - set(fields_)
        if bad:
            raise SceneError(f"unknown key(s) {sorted(bad)} in [{section}]; allowed: {sorted(fields_)}")
        kwargs = {k: _typed(section, k, v, fields_[k].type) for k, v in raw.items()}
        parts[section] = cls(**kwargs)
    scene = Scene(**parts, name=name, base_dir=base_dir)
    given = set(data.get("model", {})) - {"exchange", "velocity", "v_uh", "eta"}
    needed = MODEL_KEYS.get(scene.model.velocity, set()) | MODEL_KEYS.get(scene.model.exchange, set())
    unused = sorted(given - needed)
    if unused and scene.model.velocity in MODEL_KEYS and scene.model.exchange in MODEL_KEYS:
        raise SceneError(f"model key(s) {unused} are not used by velocity = {scene.model.velocity!r} "
                         f"with exchange = {scene.model.exchange!r}")
    validate(scene)
    return scene


def validate(scene: Scene) -> None:
    m, c, me, s, o = scene.model, scene.cell, scene.mesh, scene.scheme, scene.output
    if m.exchange not in ("saturated", "interpolated"):
        raise SceneError(f"model.exchange {m.exchange!r} is unknown; use 'saturated' or 'interpolated'")
    if m.velocity not in ("linear", "constant", "power"):
        raise SceneError(f"model.velocity {m.velocity!r} is unknown; use 'linear', 'constant' or 'power'")
    for key in ("d", "gamma", "v0", "xi_prime", "v_uh"):
        if getattr(m, key) <= 0:
            raise SceneError(f"model.{key} must be > 0, got {getattr(m, key)}")
    if m.alpha < 0:
        raise SceneError(f"model.alpha must be ≥ 0, got {m.alpha}")
    if not 0 < m.eta < math.pi / 2:
        raise SceneError(f"model.eta must lie in (0, π/2), got {m.eta}")
    if c.L <= 0:
        raise SceneError(f"cell.L must be > 0, got {c.L}")
    if c.R_in < 0:
        raise SceneError(f"cell.R_in must be ≥ 0, got {c.R_in}")
    seed = _check_seed(c)
    if m.exchange == "interpolated" and seed == 0.0 and c.R_in == 0.0:
        raise SceneError("the interpolated model needs a seed: cell.R0 > 0 somewhere (the paper suggests ~10 d) "
                         "or an inflow cell.R_in > 0; with neither, nothing moves")
    if me.file is None:
        if not 1 <= me.cells <= MAX_CELLS:
            raise SceneError(f"mesh.cells must lie in [1, {MAX_CELLS}], got {me.cells}")
        if me.grading < 1:
            raise SceneError(f"mesh.grading must be ≥ 1, got {me.grading}")
        if me.refine_at not in ("top", "bottom", "both"):
            raise SceneError(f"mesh.refine_at must be 'top', 'bottom' or 'both', got {me.refine_at!r}")
    if s.family not in ("dg", "supg"):
        raise SceneError(f"scheme.family must be 'dg' or 'supg', got {s.family!r}")
    allowed = (0, 1, 2) if s.family == "dg" else (1, 2)
    if s.degree not in allowed:
        raise SceneError(f"scheme.degree {s.degree} is not available for {s.family}; use one of {allowed}")
    if s.ts not in EXPLICIT_TS and s.ts not in IMPLICIT_TS:
        raise SceneError(f"scheme.ts {s.ts!r} is unknown; use one of {sorted(EXPLICIT_TS) + list(IMPLICIT_TS)}")
    if s.family == "supg" and s.explicit:
        raise SceneError(f"SUPG needs an implicit TS (its mass matrix is not block-diagonal); got ts = {s.ts!r}")
    if (s.dead_zone and s.family == "supg" and m.exchange == "interpolated" and c.R_in == 0.0):
        raise SceneError("scheme.dead_zone (R ≡ 0 above the exact edge of the interpolated model) needs DG; "
                         "use family = 'dg', or set scheme.dead_zone = false and accept the lagging edge")
    if s.assembler not in ("auto", "fused", "dolfinx"):
        raise SceneError(f"scheme.assembler must be 'auto', 'fused' or 'dolfinx', got {s.assembler!r}")
    if s.assembler == "fused" and not (s.explicit and s.family == "dg"):
        raise SceneError(f"scheme.assembler = 'fused' is the explicit DG right-hand side; {s.label} with ts = "
                         f"{s.ts!r} assembles with DOLFINx (set assembler = 'auto' or 'dolfinx')")
    if s.cfl <= 0:
        raise SceneError(f"scheme.cfl must be > 0, got {s.cfl}")
    limit = s.cfl_limit()
    if limit is not None and s.cfl > limit:
        raise SceneError(f"scheme.cfl = {s.cfl} exceeds the stability limit {limit:.4g} of explicit "
                         f"{s.ts} with DG-P{s.degree}; lower it or use an implicit ts")
    if not o.times:
        raise SceneError("output.times is empty")
    if o.spacetime_rows != 0 and not 2 <= o.spacetime_rows <= MAX_SPACETIME_ROWS:
        raise SceneError(f"output.spacetime_rows must be 0 (no spacetime.h5) or lie in [2, {MAX_SPACETIME_ROWS}], "
                         f"got {o.spacetime_rows}")
    try:
        scene.output_times()
    except SceneError:
        raise
    except (ArithmeticError, ValueError) as exc:       # e.g. an overflowing power law
        raise SceneError(f"the model's events cannot be computed with these values ({exc})") from None
    if me.file is None:
        from .meshing import graded_vertices

        x = graded_vertices(c.L, min(me.cells, 10**6), me.grading, me.refine_at)
        if not np.all(np.diff(x) > 1e-12 * c.L):
            raise SceneError(f"mesh.grading = {me.grading} with {me.cells} cells makes cells of zero length")


SEED_SAMPLES = 4001      # points of [0, L] where an R0 expression is checked


def _check_seed(c: CellSpec) -> float:
    """max R(x, 0) over [0, L]; an expression must be finite and ≥ 0 there."""
    if not isinstance(c.R0, str):
        if c.R0 < 0:
            raise SceneError(f"cell.R0 must be ≥ 0, got {c.R0}")
        return c.R0
    x = np.linspace(0.0, c.L, SEED_SAMPLES)
    try:
        with np.errstate(all="ignore"):
            r = c.R0_function()(x)
    except (ArithmeticError, ValueError, TypeError) as exc:
        raise SceneError(f"cell.R0 = {c.R0!r} cannot be evaluated on [0, L] ({exc.__class__.__name__})") from None
    if not np.all(np.isfinite(r)):
        raise SceneError(f"cell.R0 = {c.R0!r} is not finite at x = {x[~np.isfinite(r)][0]:.6g}")
    if np.any(r < 0):
        raise SceneError(f"cell.R0 = {c.R0!r} is negative at x = {x[r < 0][0]:.6g} (R0 must be ≥ 0)")
    return float(r.max())


_FIELD_FUNCTIONS = {"exp": np.exp, "log": np.log, "sqrt": np.sqrt, "abs": np.abs, "tanh": np.tanh,
                    "sin": np.sin, "cos": np.cos, "min": np.minimum, "max": np.maximum}
_FIELD_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
              ast.Pow: operator.pow}
_FIELD_HELP = ("numbers, x, L, + - * / **, parentheses and the functions " + ", ".join(_FIELD_FUNCTIONS))


def _field_help(names) -> str:
    return _FIELD_HELP.replace("x, L", ", ".join(names))


def _parse_field(expr: str, key: str, names=("x", "L")):
    try:
        tree = ast.parse(expr, mode="eval").body
    except SyntaxError:
        raise SceneError(f"{key} = {expr!r} is not a valid expression; it may use {_field_help(names)}") from None
    _check_field(tree, key, expr, tuple(names))
    return tree


def _check_field(node, key, expr, names=("x", "L")) -> None:
    """The expression uses only what _eval_field knows (checked once, before any run)."""
    ok = (isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool)) \
        or (isinstance(node, ast.Name) and node.id in names)
    if isinstance(node, ast.BinOp) and type(node.op) in _FIELD_OPS:
        _check_field(node.left, key, expr, names), _check_field(node.right, key, expr, names)
        ok = True
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        _check_field(node.operand, key, expr, names)
        ok = True
    elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _FIELD_FUNCTIONS \
            and not node.keywords and len(node.args) == (2 if node.func.id in ("min", "max") else 1):
        for arg in node.args:
            _check_field(arg, key, expr, names)
        ok = True
    if not ok:
        raise SceneError(f"{key} = {expr!r}: {ast.unparse(node)!r} is not allowed; it may use {_field_help(names)}")


def _eval_field(node, names):
    if isinstance(node, ast.Constant):
        return float(node.value)
    if isinstance(node, ast.Name):
        return names[node.id]
    if isinstance(node, ast.BinOp):
        return _FIELD_OPS[type(node.op)](_eval_field(node.left, names), _eval_field(node.right, names))
    if isinstance(node, ast.UnaryOp):
        v = _eval_field(node.operand, names)
        return -v if isinstance(node.op, ast.USub) else v
    return _FIELD_FUNCTIONS[node.func.id](*(_eval_field(a, names) for a in node.args))


def evaluate_time(expr, events: dict) -> float:
    """A number, or an arithmetic expression of the event names (t1, t_exit, t2, t_end)."""
    if isinstance(expr, bool):
        raise SceneError(f"output time {expr!r} is not a number")
    if isinstance(expr, (int, float)):
        value = float(expr)
    elif isinstance(expr, str):
        try:
            value = float(_eval(ast.parse(expr, mode="eval").body, events))
        except SceneError:
            raise
        except (SyntaxError, TypeError, ArithmeticError, RecursionError, ValueError) as exc:
            raise SceneError(f"output time {expr!r} is not a valid expression ({exc.__class__.__name__})") from None
    else:
        raise SceneError(f"output time {expr!r} must be a number or a string")
    if not math.isfinite(value):
        raise SceneError(f"output time {expr!r} is not finite")
    return value


_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv}


def _eval(node, names):
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        return node.value
    if isinstance(node, ast.Name):
        if node.id not in names:
            raise SceneError(f"unknown name {node.id!r} in an output time; known: {sorted(names)}")
        return names[node.id]
    if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
        return _OPS[type(node.op)](_eval(node.left, names), _eval(node.right, names))
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return -_eval(node.operand, names)
    raise SceneError("output times allow numbers, event names, + - * / and parentheses only")


def read_toml(path: str | Path, what: str = "scene") -> dict:
    """The table of a TOML file; a missing, unreadable, malformed or empty file is a SceneError."""
    p = Path(path)
    if not p.is_file():
        raise SceneError(f"{what} file {str(p)!r} does not exist")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{p}: malformed TOML ({exc})") from None
    except UnicodeDecodeError:
        raise SceneError(f"{p}: not a text file") from None
    if not data:
        raise SceneError(f"{p}: the {what} file is empty")
    return data


def load(path: str | Path, overrides: list[str] = ()) -> Scene:
    """Read a scene file and apply `section.key=value` overrides (TOML values)."""
    p = Path(path)
    data = read_toml(p)
    for item in overrides:
        apply_override(data, item)
    return from_dict(data, name=p.stem, base_dir=str(p.parent))


def apply_override(data: dict, item: str) -> None:
    key, sep, raw = item.partition("=")
    section, dot, name = key.strip().partition(".")
    if not sep or not dot or not name:
        raise SceneError(f"--set expects section.key=value, got {item!r}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    data.setdefault(section, {})
    if not isinstance(data[section], dict):
        raise SceneError(f"[{section}] must be a table")
    data[section][name] = value


def with_scheme(scene: Scene, **changes) -> Scene:
    """A copy of the scene with scheme fields changed (validated)."""
    new = replace(scene, scheme=replace(scene.scheme, **changes))
    validate(new)
    return new
