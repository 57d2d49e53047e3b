"""The cost of one explicit DG-P1 stage per cell, on a large mesh, against a hand-written floor.

    .venv/bin/python benchmarks/stage_cost.py --out results/stage_cost [--cells 100000]
        [--rounds 7] [--calls 20]

On the paper's open cell with N cells (DG-P1, one rank), at the exact state of t₁, three
implementations of u̇ = M⁻¹ b(u) are timed in turn, round after round, in one process:

* `fused`: fem's default stage (`fem.open_cell.fused_stage`: FFCx's kernels called from one numba loop);
* `dolfinx`: the reference path (`scheme.assembler = "dolfinx"`: DOLFINx's assembler into b,
  then PETSc's MatMult with the inverse block mass matrix);
* `hand-written`: `benchmarks/dg_p1_reference.py`, the same operator written out by hand in
  numba, the floor that a compiled loop of this scheme can reach here.

Each round times `--calls` calls of each; the table gives ns per cell and stage (median and
range over the rounds) and the ratios, which are the result (absolute times on a shared VM
are not).  Writes stage_cost.csv/.json and stage_cost.png.
"""
from __future__ import annotations

import dataclasses
import importlib.util
import logging
import sys
import time
from pathlib import Path

import numpy as np

from prologue import ROOT, parser  # noqa: E402  (first: the checkout's fem)

from mpi4py import MPI  # noqa: E402

from fem.core import analytic, compat
from fem.open_cell import meshing  # noqa: E402
from fem.open_cell.discretisation import H_TILDE, R_FIELD, Discretisation  # noqa: E402
from fem.core.output import pyplot, write_table  # noqa: E402
from fem.open_cell.scene import load  # noqa: E402
from fem.open_cell.cell_stepper import OpenCellStepper  # noqa: E402

log = logging.getLogger("stage_cost")


def _reference_module():
    spec = importlib.util.spec_from_file_location("dg_p1_reference", ROOT / "benchmarks" / "dg_p1_reference.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module                 # numba's cache finds the module by name
    spec.loader.exec_module(module)
    return module


def _stepper(scene, assembler: str):
    sc = dataclasses.replace(scene, scheme=dataclasses.replace(scene.scheme, assembler=assembler))
    mesh = compat.interval_mesh(MPI.COMM_WORLD, meshing.scene_vertices(sc))
    disc = Discretisation(sc.open_cell(), mesh, sc.scheme, {})
    R_exact, h_exact = analytic.reference(disc.cell)
    t1 = analytic.events(disc.cell)["t1"]
    for field, exact in ((H_TILDE, h_exact), (R_FIELD, R_exact)):
        V, to_W = disc.sub[field]
        disc.u.x.array[to_W] = exact(compat.dof_x(V), t1)
    return disc, OpenCellStepper(disc)


def _canonical(disc) -> np.ndarray:
    """(cells, 4) W dofs (h̃_l, h̃_r, R_l, R_r), cells sorted by x: the hand-written loop's layout."""
    parts = []
    for field in (H_TILDE, R_FIELD):
        V, to_W = disc.sub[field]
        cd = compat.cell_dofs(V, disc.ncells)
        x = compat.dof_x(V)[cd]
        parts.append(to_W[np.take_along_axis(cd, np.argsort(x, axis=1), axis=1)][np.argsort(x.min(axis=1))])
    return np.concatenate(parts, axis=1)


def measure(cells: int, rounds: int, calls: int) -> dict:
    scene = load(str(ROOT / "runs" / "open_cell.toml"))
    scene = dataclasses.replace(scene, mesh=dataclasses.replace(scene.mesh, cells=cells, grading=1.0, file=None),
                                scheme=dataclasses.replace(scene.scheme, degree=1, ts="ssp"))
    disc, fused = _stepper(scene, "fused")
    _, dolfinx = _stepper(scene, "dolfinx")
    reference = _reference_module()
    canonical = _canonical(disc)
    x = meshing.scene_vertices(scene)
    model = disc.cell.model
    u = disc.u.x.array[: disc.n_owned].copy()
    u_canonical = np.ascontiguousarray(u[canonical])
    f_canonical = np.zeros_like(u_canonical)
    X, F = fused.X.duplicate(), fused.F.duplicate()
    X.getArray()[: disc.n_owned] = u
    impl = {
        "fused": lambda: fused._rhs_fused(fused.ts, 0.0, X, F),
        "dolfinx": lambda: dolfinx._rhs(dolfinx.ts, 0.0, X, F),
        "hand-written": lambda: reference.stage(u_canonical, f_canonical, x, model.exchange.max_rate(),
                                                model.velocity.gamma, model.velocity.d),
    }
    results = {}
    for name, call in impl.items():                  # warm: JIT, caches
        call()
        results[name] = F.getArray().copy() if name != "hand-written" else f_canonical.copy()
    scale = np.max(np.abs(results["dolfinx"][: disc.n_owned]))
    agreement = {"fused_vs_dolfinx": float(np.max(np.abs(results["fused"] - results["dolfinx"])[: disc.n_owned]) / scale),
                 "hand_written_vs_fused": float(np.max(np.abs(results["fused"][canonical] - results["hand-written"])) / scale)}
    times = {name: [] for name in impl}
    for r in range(rounds):
        for name, call in impl.items():
            t0 = time.perf_counter()
            for _ in range(calls):
                call()
            times[name].append((time.perf_counter() - t0) / calls / cells * 1e9)
        log.info("round %d/%d: %s", r + 1, rounds, ", ".join(f"{n} {v[-1]:.1f} ns" for n, v in times.items()))
    return {"cells": cells, "rounds": rounds, "calls": calls, "ns_per_cell_stage": times, "agreement": agreement}


def table(result: dict) -> list[dict]:
    t = {n: np.asarray(v) for n, v in result["ns_per_cell_stage"].items()}
    floor = t["hand-written"]
    rows = []
    for name, v in t.items():
        ratio = v / floor                             # round by round: the same moment of the machine
        rows.append({"stage": name, "ns_median": float(np.median(v)), "ns_min": float(v.min()),
                     "ns_max": float(v.max()), "over_hand_written_median": float(np.median(ratio)),
                     "over_hand_written_min": float(ratio.min()), "over_hand_written_max": float(ratio.max())})
    return rows


def plot(result: dict, path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    names = list(result["ns_per_cell_stage"])
    for i, name in enumerate(names):
        v = result["ns_per_cell_stage"][name]
        ax.plot([i] * len(v), v, "o", alpha=0.6)
        ax.hlines(np.median(v), i - 0.25, i + 0.25, color="k")
    ax.axhline(40.0, ls="--", color="gray", label="target 40 ns")
    ax.set_xticks(range(len(names)), names)
    ax.set_ylabel("ns per cell and stage")
    ax.set_yscale("log")
    ax.set_title(f"DG-P1 stage, {result['cells']} cells, one rank ({result['rounds']} rounds)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = parser(__doc__, "stage_cost")
    ap.add_argument("--cells", type=int, default=100_000)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--calls", type=int, default=20)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if MPI.COMM_WORLD.size > 1:
        print("stage_cost: error: runs on one process", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    result = measure(args.cells, args.rounds, args.calls)
    rows = table(result)
    write_table(args.out, "stage_cost", rows, {**result, "table": rows})
    plot(result, args.out / "stage_cost.png")
    for r in rows:
        print(f"{r['stage']:>13}: {r['ns_median']:6.1f} ns per cell and stage ({r['ns_min']:.1f}–{r['ns_max']:.1f}), "
              f"{r['over_hand_written_median']:.2f}× the hand-written loop ({r['over_hand_written_min']:.2f}–"
              f"{r['over_hand_written_max']:.2f})")
    print("agreement:", ", ".join(f"{k} {v:.1e}" for k, v in result["agreement"].items()))
    print(f"wrote {args.out}/stage_cost.csv, stage_cost.json, stage_cost.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
