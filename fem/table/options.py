"""The values a table scheme's keys may take, checked in one place: by the scene before any meshing,
and by fem.table.scheme.TableScheme for a scheme built directly (light: no DOLFINx)."""
from __future__ import annotations

from fem.core.errors import SceneError

DEGREES = (0, 1)
DIRECTIONS = ("vertex", "cell")
HAMILTONIANS = ("corrected", "hopf-lax", "fitted")
ASSEMBLERS = ("fused", "dolfinx")
LAYERS = ("dg", "fv")


def check_scheme_options(degree: int, direction: str, hamiltonian: str, assembler: str, layer: str = "dg") -> None:
    """A SceneError naming the first key whose value a table scheme does not have."""
    if layer not in LAYERS:
        raise SceneError(f"scheme.layer of a 2-D scene is 'fv' (finite volume, MUSCL) or 'dg', got {layer!r}")
    if layer == "fv" and degree != 0:
        raise SceneError(f"scheme.layer = 'fv' holds one mean per triangle: scheme.degree must be 0, got {degree} "
                         "(DG-P1 is scheme.layer = 'dg', scheme.degree = 1)")
    if degree not in DEGREES:
        raise SceneError(f"scheme.degree of a 2-D scene is 0 or 1, got {degree}")
    if direction not in DIRECTIONS:
        raise SceneError(f"scheme.direction is 'vertex' or 'cell', got {direction!r}")
    if hamiltonian not in HAMILTONIANS:
        raise SceneError(f"scheme.hamiltonian is 'corrected', 'fitted' or 'hopf-lax', got {hamiltonian!r}")
    if assembler not in ASSEMBLERS:
        raise SceneError(f"scheme.assembler of a 2-D scene is 'fused' or 'dolfinx', got {assembler!r}")
