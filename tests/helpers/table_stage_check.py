"""The compiled R stages of a table against DOLFINx's assembly of their UFL forms, on the ranks this is run
on: the fused DG stage (fem.table.compiled_stage, to 1e-14 of its size) and the finite volume
(fem.table.finite_volume against its `layer_form`, to 1e-12).  `python table_stage_check.py` (or under
mpirun) exits non-zero if a case differs by more; tests/table/test_compiled_stage.py runs it in-process
and on two ranks."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from fem.table import run as table_run  # noqa: E402
from fem.table import scene as table_scene  # noqa: E402
from fem.table.scheme import TableScheme  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
TOLERANCE = 1e-14
FV_TOLERANCE = 1e-12
# a disc with its open rim (saturated), and a rotated rectangle with a wall and three open sides
# (interpolated: the flux is taken at max(R, 0), so the negative values below matter)
TABLES = {
    "disc": (ROOT / "runs" / "cone.toml", ["table.size=[40]", "table.cell_size=5", "scheme.hamiltonian='corrected'"]),
    "rectangle with a wall": (ROOT / "runs" / "pour_disc.toml",
                              ["table.shape='rectangle'", "table.size=[30, 20]", "table.angle=30",
                               "table.cell_size=3", "table.walls=['left']"]),
}


def cases():
    for table, (path, overrides) in TABLES.items():
        for degree in (0, 1):
            for direction in ("vertex", "cell"):
                yield table, path, overrides + ["scheme.layer='dg'", f"scheme.degree={degree}",
                                                f"scheme.direction='{direction}'"]


def surfaces(path, overrides, comm):
    """The same table discretised twice: with the fused stage and with DOLFINx's assembler."""
    sc = table_scene.load(path, overrides)
    mesh, tags, sides, delta_of = table_run.build_table(sc.table, comm)
    out = []
    for assembler in ("fused", "dolfinx"):
        out.append(TableScheme(mesh, tags, sides, sc.table_model(), degree=sc.scheme.degree,
                           direction=sc.scheme.direction, hamiltonian=sc.scheme.hamiltonian, assembler=assembler,
                           layer=sc.scheme.layer))
    return out, delta_of


def differences(comm=MPI.COMM_WORLD) -> list[tuple[str, float, float]]:
    """(case, max |ΔdR| / max |dR|, |Δoutflow| / outflow) of every case, over every rank."""
    out = []
    rng = np.random.default_rng(7 + comm.rank)
    for table, path, overrides in cases():
        (fused, ref), delta_of = surfaces(path, overrides, comm)
        assert fused.fused is not None and ref.fused is None
        for trial in range(2):
            h = 0.6 * delta_of(ref.X) * (1.0 + 0.2 * rng.uniform(size=len(ref.X)))
            h[ref.fixed] = 0.0
            R = 2.0 * rng.uniform(-0.1, 1.0, size=ref.nR)       # some negative values, as a stage can make
            if ref.source is None:
                ref.f.x.array[:] = fused.f.x.array[:] = 0.01 * rng.uniform(size=len(ref.f.x.array))
            q = np.zeros(len(ref.sides.open_tags))
            rates = []
            for surf in (fused, ref):
                dh, dR, qq = np.zeros(surf.nh), np.zeros(surf.nR), q.copy()
                surf.rates(0.0, h, R, dh, dR, qq)
                rates.append((dh, dR, qq))
            (dh1, dR1, q1), (dh2, dR2, q2) = rates
            scale = comm.allreduce(float(np.max(np.abs(dR2), initial=0.0)), op=MPI.MAX)
            err = comm.allreduce(float(np.max(np.abs(dR1 - dR2), initial=0.0)), op=MPI.MAX) / scale
            qerr = float(np.max(np.abs(q1 - q2) / np.abs(q2))) if len(q2) else 0.0
            assert np.array_equal(dh1, dh2), "the heap's rate does not go through the R form"
            assert scale > 0 and np.all(q2 != 0)
            out.append((f"{table} {' '.join(overrides[-2:])} #{trial}", err, qerr))
    return out


def fv_differences(comm=MPI.COMM_WORLD) -> list[tuple[str, float, float]]:
    """(case, max |ΔdR| / max |dR|, max |Δoutflow| / outflow) of the finite volume's compiled stage against
    DOLFINx's assembly of `layer_form`, both directions, both tables, over every rank."""
    out = []
    rng = np.random.default_rng(11 + comm.rank)
    for table, (path, overrides) in TABLES.items():
        for direction in ("vertex", "cell"):
            sc = table_scene.load(path, overrides + [f"scheme.direction='{direction}'"])
            mesh, tags, sides, delta_of = table_run.build_table(sc.table, comm)
            pair = [TableScheme(mesh, tags, sides, sc.table_model(), direction=direction, assembler=a, layer="fv")
                    for a in ("fused", "dolfinx")]
            ref = pair[1]
            assert pair[0].rhs_R is None and ref.rhs_R is not None
            h = 0.6 * delta_of(ref.X) * (1.0 + 0.2 * rng.uniform(size=len(ref.X)))
            h[ref.fixed] = 0.0
            R = 2.0 * rng.uniform(-0.1, 1.0, size=ref.nR)
            f = 0.01 * rng.uniform(size=len(ref.f.x.array))
            rates = []
            for surf in pair:
                surf.f.x.array[:] = f
                dh, dR, q = np.zeros(surf.nh), np.zeros(surf.nR), np.zeros(len(sides.open_tags))
                surf.rates(0.0, h, R, dh, dR, q)
                rates.append((dh, dR, q))
            (dh1, dR1, q1), (dh2, dR2, q2) = rates
            assert np.array_equal(dh1, dh2), "the heap's rate does not go through the layer"
            scale = comm.allreduce(float(np.max(np.abs(dR2), initial=0.0)), op=MPI.MAX)
            err = comm.allreduce(float(np.max(np.abs(dR1 - dR2), initial=0.0)), op=MPI.MAX) / scale
            qerr = float(np.max(np.abs(q1 - q2) / np.abs(q2)))
            assert scale > 0 and np.all(q2 != 0)
            out.append((f"fv {table} {direction}", err, qerr))
    return out


def main() -> int:
    comm = MPI.COMM_WORLD
    bad = [(c, e, q) for c, e, q in differences(comm) if not (e <= TOLERANCE and q <= TOLERANCE)]
    bad += [(c, e, q) for c, e, q in fv_differences(comm) if not (e <= FV_TOLERANCE and q <= FV_TOLERANCE)]
    if comm.rank == 0:
        for c, e, q in bad:
            print(f"fused ≠ dolfinx: {c}: dR {e:.2e}, outflow {q:.2e}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
