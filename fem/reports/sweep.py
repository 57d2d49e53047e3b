"""`mpirun -n N fem sweep SWEEP.toml --out DIR`: a parameter sweep spread over the ranks.

A sweep file names a base scene, fixed overrides and lists of values; the cases are
the Cartesian product of the lists, in the order written::

    scene = "open_cell.toml"        # relative to the sweep file
    ranks_per_scene = 1             # each case runs on its own communicator of this size

    [set]                           # the same for every case
    "mesh.cells" = 400
    "output.times" = ["t1", "t_end"]

    [vary]                          # one case per combination
    "cell.L" = [500.0, 1000.0]
    "model.eta" = [0.05, 0.1]

COMM_WORLD is split into size / ranks_per_scene groups; case i runs on group
i mod groups.  Every case is validated before any runs.  The one table
(sweep.csv/.json, sweep.png) has a row per case with its parameters and measured
figures; a case that fails is a row with its reason, and the command then exits 2.
"""
from __future__ import annotations

import itertools
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem.core import analytic, output as io
from fem.open_cell import scene as scene_mod
from fem.core.errors import SceneError, SolverError

log = logging.getLogger(__name__)

SWEEP_KEYS = {"scene", "ranks_per_scene", "set", "vary"}


@dataclass(frozen=True)
class Case:
    index: int
    values: dict          # the varied "section.key" -> value
    scene: scene_mod.Scene


def _override(key: str, value) -> str:
    """A `section.key=value` override with the value written as TOML."""
    if isinstance(value, str):
        text = '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    elif isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, (list, tuple)):
        text = "[" + ", ".join(_override("v", v).partition("=")[2] for v in value) + "]"
    else:
        text = repr(value)
    return f"{key}={text}"


def load(path: str | Path) -> tuple[list[Case], int]:
    """The cases of a sweep file and its ranks per scene (validated; SceneError otherwise)."""
    p = Path(path)
    data = scene_mod.read_toml(p, "sweep")
    unknown = set(data) - SWEEP_KEYS
    if unknown:
        raise SceneError(f"{p}: unknown key(s) {', '.join(sorted(unknown))}; a sweep has {', '.join(sorted(SWEEP_KEYS))}")
    if not isinstance(data.get("scene"), str):
        raise SceneError(f"{p}: 'scene' must name the base scene file")
    base = (p.parent / data["scene"]) if not Path(data["scene"]).is_absolute() else Path(data["scene"])
    rps = data.get("ranks_per_scene", 1)
    if not isinstance(rps, int) or isinstance(rps, bool) or rps < 1:
        raise SceneError(f"{p}: ranks_per_scene must be an integer ≥ 1, got {rps!r}")
    fixed, vary = data.get("set", {}), data.get("vary", {})
    if not isinstance(fixed, dict) or not isinstance(vary, dict):
        raise SceneError(f"{p}: [set] and [vary] must be tables of \"section.key\" = value")
    if not vary:
        raise SceneError(f"{p}: [vary] is empty: a sweep needs at least one list of values")
    for key, values in vary.items():
        if not isinstance(values, list) or not values:
            raise SceneError(f"{p}: [vary] {key!r} must be a non-empty list of values")
    fixed_overrides = [_override(k, v) for k, v in fixed.items()]
    cases = []
    for i, combo in enumerate(itertools.product(*vary.values())):
        values = dict(zip(vary, combo))
        overrides = fixed_overrides + [_override(k, v) for k, v in values.items()]
        try:
            sc = scene_mod.load(base, overrides)
            sc.output_times()
        except SceneError as exc:
            raise SceneError(f"{p}: case {i} ({', '.join(f'{k} = {v}' for k, v in values.items())}): {exc}") from None
        cases.append(Case(i, values, sc))
    return cases, rps


def _row(case: Case, result=None, failure: str | None = None, ranks: int = 1, wall: float = 0.0) -> dict:
    row = {"case": case.index, **case.values, "status": "ok" if failure is None else f"failed: {failure}",
           "ranks": ranks}
    cell = case.scene.open_cell()
    events = analytic.events(cell) if cell.model.saturated else None
    row.update({"R_max_exact": events["R_max"] if events else None, "R_max": None, "R_max_rel_err": None,
                "t_exit_exact": events["t_exit"] if events else None, "t_Qmax": None,
                "max_rel_l1_R": None, "mass_balance": None, "outflow_total": None, "cells": case.scene.mesh.cells,
                "steps": None, "solve_s": None, "wall_s": wall})
    if result is not None:
        s, c = result.summary, result.summary["open_cell"]
        m = c["measured"]
        row.update({"R_max": m["R_max"], "t_Qmax": m["t_Qmax"], "mass_balance": s["mass_balance"],
                    "outflow_total": m["outflow_total"], "cells": c["cells"], "steps": s["steps"],
                    "solve_s": s["wall_s"]["solve"]})
        if events:
            row["R_max_rel_err"] = (m["R_max"] - events["R_max"]) / events["R_max"]
        if c["errors"]:
            row["max_rel_l1_R"] = max(e["rel_l1_R"] for e in c["errors"])
    return row


def run_cases(cases: list[Case], ranks_per_scene: int, comm=MPI.COMM_WORLD) -> list[dict] | None:
    """Run every case on its group's communicator; all rows on rank 0 of comm (None elsewhere)."""
    from fem import run

    if comm.size % ranks_per_scene:
        raise SceneError(f"{comm.size} ranks cannot be split into groups of ranks_per_scene = {ranks_per_scene}")
    groups = comm.size // ranks_per_scene
    color = comm.rank // ranks_per_scene
    sub = comm.Split(color, comm.rank)
    mine = [c for c in cases if c.index % groups == color]
    log.info("sweep: %d cases on %d group(s) of %d rank(s)", len(cases), groups, ranks_per_scene)
    rows = []
    run_log = logging.getLogger("fem.open_cell.cell_run")
    level = run_log.level
    run_log.setLevel(max(level, logging.WARNING))
    try:
        for k, case in enumerate(mine):
            t0 = time.perf_counter()
            try:
                result, failure = run(case.scene, out=None, progress=False, comm=sub), None
            except (SolverError, SceneError) as exc:
                result, failure = None, str(exc)
            except Exception as exc:             # recorded, so that every group reaches the gather
                result, failure = None, f"{type(exc).__name__}: {exc}"
            rows.append(_row(case, result, failure, sub.size, time.perf_counter() - t0))
            log.info("sweep: group 0 finished %d/%d (case %d: %s, %.1f s)", k + 1, len(mine), case.index,
                     rows[-1]["status"], rows[-1]["wall_s"])
    finally:
        run_log.setLevel(level)
    # the sub-communicator is not freed: PETSc objects of the last run may still hold it
    gathered = comm.gather(rows if sub.rank == 0 else [], root=0)
    if comm.rank != 0:
        return None
    return sorted((r for part in gathered for r in part), key=lambda r: r["case"])


def plot(rows: list[dict], keys: list[str], path: Path) -> None:
    plt = io.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    idx = [r["case"] for r in rows]
    labels = [", ".join(f"{k.split('.')[-1]}={r[k]}" for k in keys) for r in rows]
    fe = [r["R_max"] if r["R_max"] is not None else np.nan for r in rows]
    ex = [r["R_max_exact"] if r["R_max_exact"] is not None else np.nan for r in rows]
    axes[0].plot(idx, fe, "o", label="FE R_max")
    axes[0].plot(idx, ex, "x", ms=9, label="exact R_max (saturated)")
    axes[0].set_ylabel("R_max [d]")
    axes[0].legend(fontsize=8)
    axes[1].plot(idx, [r["solve_s"] if r["solve_s"] is not None else np.nan for r in rows], "s")
    axes[1].set_ylabel("solve time [s]")
    for ax in axes:
        ax.set_xticks(idx)
        ax.set_xticklabels(labels, rotation=60, ha="right", fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_sweep(path: str | Path, out: Path, overwrite: bool, comm=MPI.COMM_WORLD) -> list[dict] | None:
    cases, rps = load(path)
    folder = io.OutputFolder(out, comm, overwrite)
    try:
        rows = run_cases(cases, rps, comm)

        def write():
            io.write_table(folder.path, "sweep", rows)
            plot(rows, list(cases[0].values), folder.path / "sweep.png")

        io.on_rank0(comm, f"the sweep table in {folder.path}", write)
        folder.commit(folder.target)
    except BaseException:
        if not folder.committed:
            folder.discard()
        raise
    failed = comm.bcast([r["case"] for r in rows if r["status"] != "ok"] if comm.rank == 0 else None, root=0)
    if failed:
        raise SolverError(f"{len(failed)} of {len(cases)} sweep case(s) failed ({', '.join(map(str, failed))}); "
                          f"their reasons are in {out}/sweep.csv")
    return rows
