"""The delivered 2-D scenes as they are: triangles, steps, stage evaluations and the solve time, native and Python.

    .venv/bin/python benchmarks/table_scenes.py --out results/table_scenes [--repeats 2] [--scenes cone,...]

Each delivered 2-D scene of `runs/` (the cone, the poured disc, the seeded cone, rain on the L-shape and its
steady solve; not the report's and the large cone's) runs as `fem run` makes it (fem.table.run.run in this process, no files), `--repeats` times with
TS calling the compiled stage (fem.table.native_rhs) and as often with petsc4py's Python callback, in turn;
the two give the same steps and evaluations and bitwise the same last frame of h and R (checked).  The time is the summary's solve time.  Writes
table_scenes.csv/.json (one row per scene: the summary's figures and the times of each repeat).
"""
from __future__ import annotations

import logging

import numpy as np

from prologue import ROOT, parser  # noqa: E402  (first: the checkout's fem)

SCENES = ("cone", "pour_disc", "seeded_cone", "rain_lshape", "rain_lshape_steady")


def _run(scene: str, native: bool) -> tuple[dict, tuple[np.ndarray, np.ndarray]]:
    from table_native_rhs import python_callback

    from fem.table import run as table_run, scene as table_scene

    sc = table_scene.load(ROOT / "runs" / f"{scene}.toml", ["output.fields=false"])
    with python_callback(not native):
        result = table_run.run(sc)
    return result.summary, (result.frames["h"][-1], result.frames["R"][-1])


def measure(scene: str, repeats: int) -> dict:
    """The row of one scene: `repeats` runs with each callback, in turn (module doc)."""
    times = {"native": [], "python": []}
    for _ in range(repeats):
        for kind in ("native", "python"):
            summary, fields = _run(scene, kind == "native")
            times[kind].append(summary["wall_s"]["solve"])
            if kind == "native":
                native, fields_native = summary, fields
            elif (summary["steps"] != native["steps"]
                  or summary["table"]["stage_evaluations"] != native["table"]["stage_evaluations"]
                  or not all(np.array_equal(a, b) for a, b in zip(fields, fields_native))):
                raise SystemExit(f"table_scenes: {scene}: the native and the Python callback's runs differ")
    t = native["table"]
    row = {"scene": scene, "triangles": t["triangles"], "steps": native["steps"],
           "stage_evaluations": t["stage_evaluations"], "rhs": t["rhs"],
           "native_s": " ".join(f"{v:.3g}" for v in times["native"]),
           "python_s": " ".join(f"{v:.3g}" for v in times["python"]),
           "native_median_s": float(np.median(times["native"])), "python_median_s": float(np.median(times["python"])),
           "mass_balance": native["mass_balance"], "min_R": t["min_R"],
           "outflow": float(sum(t["outflow"].values()))}
    return row


def main(argv=None) -> list[dict]:
    ap = parser(__doc__, "table_scenes")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--scenes", default=",".join(SCENES))
    args = ap.parse_args(argv)
    from fem.core.output import write_table

    rows = []
    for scene in args.scenes.split(","):
        row = measure(scene, args.repeats)
        rows.append(row)
        print(f"{scene:20s} {row['triangles']:6d} triangles, {row['steps']:5d} steps, {row['stage_evaluations']:.3g} "
              f"evaluations ({row['rhs']}): native {row['native_s']} s, Python {row['python_s']} s; mass balance "
              f"{row['mass_balance']:.2g}, min R {row['min_R']:.2g}, outflow {row['outflow']:.6g}", flush=True)
    write_table(args.out, "table_scenes", rows)
    return rows


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    main()
