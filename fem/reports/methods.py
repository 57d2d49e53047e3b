"""The methods of the work-precision report and their default mesh ladders.

A light module (no DOLFINx, no MPI): the command line lists these names in its help.
Finite-element methods are named family-p<degree>-<ts> (with -amr on an adaptive mesh,
`fem.open_cell.refine`); the baselines (fem.baselines) by what they are.  Explicit CFL numbers are at 90% of the SSP bound for DG-P1 (2/3) and
75% for DG-P2 (2/5): at 0.36 DG-P2 loses accuracy on fine meshes (measured).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from fem.core.errors import SceneError


@dataclass(frozen=True)
class Method:
    """One curve of the report: a finite-element scheme or a baseline, with its mesh ladder."""

    name: str
    cells: tuple
    family: str | None = None      # finite elements only
    degree: int | None = None
    ts: str | None = None
    cfl: float | None = None
    adapt_level: int | None = None  # an adaptive mesh (fem.open_cell.refine) this deep over the base cells of the ladder
    hamiltonian: str | None = None  # a 2-D scheme's heap Hamiltonian (scheme.hamiltonian), if not the scene's

    @property
    def baseline(self) -> bool:
        return self.family is None


FE_METHODS = (
    Method("dg-p0-ssp", (100, 200, 400, 800, 1600, 3200), "dg", 0, "ssp", 0.9),
    # the two fastest go one mesh further, so that their largest error to t_end reaches 1e-4
    Method("dg-p1-ssp", (25, 50, 100, 200, 400, 800, 1600), "dg", 1, "ssp", 0.6),
    Method("dg-p2-ssp", (12, 25, 50, 100, 200, 400, 800), "dg", 2, "ssp", 0.3),
    # adaptive: the ladder is of base cells, refined twice (×4) where the kink indicator flags
    Method("dg-p1-ssp-amr", (25, 50, 100, 200), "dg", 1, "ssp", 0.6, adapt_level=2),
    Method("dg-p1-cn", (25, 50, 100, 200, 400, 800), "dg", 1, "cn", 0.5),
    Method("supg-p1-cn", (25, 50, 100, 200, 400, 800), "supg", 1, "cn", 0.5),
    Method("supg-p2-cn", (12, 25, 50, 100, 200, 400), "supg", 2, "cn", 0.5),
)
BASELINES = (
    Method("numpy-godunov", (50, 100, 200, 400, 800, 1600, 3200, 6400)),
    Method("numpy-muscl", (50, 100, 200, 400, 800, 1600, 3200, 6400)),
    Method("pyclaw-mc", (50, 100, 200, 400, 800, 1600, 3200, 6400)),
)
ALL_METHODS = {m.name: m for m in FE_METHODS + BASELINES}


def methods(names: list[str] | None, cells: tuple | None, baseline_cells: tuple | None) -> list[Method]:
    """The methods asked for, with their ladders (optionally replaced)."""
    chosen = list(ALL_METHODS) if not names else names
    unknown = [n for n in chosen if n not in ALL_METHODS]
    if unknown:
        raise SceneError(f"unknown scheme(s) {', '.join(unknown)}; choose from {', '.join(ALL_METHODS)}")
    out = []
    for n in chosen:
        m = ALL_METHODS[n]
        ladder = baseline_cells if m.baseline else cells
        if ladder:
            m = dataclasses.replace(m, cells=tuple(ladder))
        if len(m.cells) < 2 or any(c < 2 for c in m.cells) or list(m.cells) != sorted(set(m.cells)):
            raise SceneError(f"{n}: a ladder needs at least 2 increasing mesh sizes ≥ 2, got {list(m.cells)}")
        out.append(m)
    return out
