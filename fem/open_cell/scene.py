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
    assembler = "auto"      # explicit DG: "fused" (one compiled call per stage, fem.open_cell.fused_stage; the
                            # default, "auto") or "dolfinx" (DOLFINx's assembler, the reference)

    [output]
    times = ["t1", "t2"]    # numbers, or expressions of t1, t_exit, t2, t_end (of the saturated
                            # exchange with the same velocity law and v_uh)
    fields = true           # write fields.xdmf
    spacetime_rows = 400    # rows of spacetime.h5 (R and h̃ resolved in time, for `fem view`);
                            # 0: no record, else 2 ≤ rows ≤ 10000
    resolution_check = true # interpolated exchange: check the exact edge, and run once more on every
                            # other vertex to estimate the error (fem.open_cell.resolution); warns if under-resolved

Unknown keys, wrong types and non-physical values raise `SceneError` with one
line saying what is wrong.
"""
from __future__ import annotations

import numpy as np
from dataclasses import dataclass, field, replace
from pathlib import Path

from fem.core.errors import SceneError
from fem.core.scene_file import (  # noqa: F401  (read_toml, apply_override, evaluate_time: the scene's API)
    apply_override,
    eval_field,
    evaluate_time,
    parse_field,
    read_toml,
    typed,
)
from fem.core.scene_file import section as scene_section
from fem.model import ModelSpec, build_model, check_model_spec, refuse_unused_model_keys  # noqa: F401

EXPLICIT_TS = {"ssp": 2.0, "euler": 1.0}  # SSP coefficient of each explicit method


@dataclass(frozen=True)
class Scheme:
    """How the equations are discretised and stepped."""

    family: str = "dg"      # "dg" (upwind DG) or "supg" (continuous Galerkin with SUPG)
    degree: int = 1         # the polynomial degree of R: DG 0, 1 or 2; SUPG 1 or 2
    ts: str = "ssp"         # PETSc TS type: explicit "ssp"/"euler", or implicit "cn", "beuler", "theta", "bdf", ...
    cfl: float = 0.5        # the Courant number Δt · max speed / smallest cell
    limiter: bool = True    # the mass-conserving positivity device for R
    dead_zone: bool = True  # R ≡ 0 above the exact edge where E(0) = 0 and R_in = 0 (fem.open_cell.dead_zone)
    assembler: str = "auto"  # "fused" (FFCx's kernels in one numba loop), "dolfinx" (DOLFINx's assembler, the
                             # reference) or "auto" (fused for explicit DG, DOLFINx otherwise)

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
        """Whether the right-hand side is the fused compiled stage (fem.open_cell.fused_stage)."""
        return self.assembler == "fused" or (self.assembler == "auto" and self.explicit and self.family == "dg")


MAX_CELLS = 10_000_000
MAX_SPACETIME_ROWS = 10_000      # 10⁴ rows × 2000 columns × 2 fields in float32: 160 MB
IMPLICIT_TS = ("cn", "beuler", "theta", "bdf", "arkimex", "rosw", "alpha", "glle")


@dataclass(frozen=True)
class CellSpec:
    L: float = 1000.0       # the cell length
    R0: float | str = 0.0   # the initial rolling layer R(x, 0) ≥ 0: a number, or an expression of x and L,
                            # e.g. "10*exp(-((x - 950)/20)**2)"
    R_in: float = 0.0       # the inflow layer R(L, t) ≥ 0 (the interpolated model needs R0 or R_in)

    def R0_function(self):
        """R(x, 0) as a function of an array of x (numbers and expressions alike)."""
        if isinstance(self.R0, str):
            tree = parse_field(self.R0, "cell.R0")

            def R0_of(x):            # inf/nan are checked by the callers, not warned about
                with np.errstate(all="ignore"):
                    value = np.asarray(eval_field(tree, {"x": x, "L": self.L}), float)
                return np.broadcast_to(value, np.shape(x)).copy()
            return R0_of
        return lambda x: np.full(np.shape(x), float(self.R0))

    @property
    def uniform_zero_seed(self) -> bool:
        """R(x, 0) = 0 and R(L, t) = 0: the analytic stages apply to the saturated exchange."""
        return not isinstance(self.R0, str) and self.R0 == 0.0 and self.R_in == 0.0


@dataclass(frozen=True)
class MeshSpec:
    cells: int = 1000        # cells of the uniform or graded interval
    grading: float = 1.0     # the largest over the smallest cell size (geometric); 1 is uniform
    refine_at: str = "top"   # where the small cells go: "top" (x = L), "bottom" or "both"
    file: str | None = None  # a mesh file read with meshio (e.g. "meshes/graded_top.msh") instead of cells


@dataclass(frozen=True)
class OutputSpec:
    times: tuple = ("t1", "t2")     # numbers, or expressions of t1, t_exit, t2, t_end (of the saturated
                                    # exchange with the same velocity law and v_uh)
    fields: bool = True             # write fields.xdmf
    spacetime_rows: int = 400       # rows of spacetime.h5 (R and h̃ in time, for `fem view`); 0: none, else 2–10000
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
        from fem import model as M

        return M.OpenCell(build_model(self.model), self.cell.L)

    def events(self) -> dict:
        """The events that output times may name: those of the saturated exchange."""
        from fem.core import analytic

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
        parts[section] = scene_section(cls, section, raw)
    scene = Scene(**parts, name=name, base_dir=base_dir)
    refuse_unused_model_keys(scene.model, data.get("model", {}))
    validate(scene)
    return scene


def validate(scene: Scene) -> None:
    m, c, me, s, o = scene.model, scene.cell, scene.mesh, scene.scheme, scene.output
    check_model_spec(m)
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
        from fem.open_cell.meshing import graded_vertices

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


def load(path: str | Path, overrides: list[str] = ()) -> Scene:
    """Read a scene file and apply `section.key=value` overrides (TOML values)."""
    p = Path(path)
    data = read_toml(p)
    for item in overrides:
        apply_override(data, item)
    return from_dict(data, name=p.stem, base_dir=str(p.parent))


def with_scheme(scene: Scene, **changes) -> Scene:
    """A copy of the scene with scheme fields changed (validated)."""
    new = replace(scene, scheme=replace(scene.scheme, **changes))
    validate(new)
    return new
