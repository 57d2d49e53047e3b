"""Whole runs with the table's native stage against the Python callback, in turn in one process.

    .venv/bin/python benchmarks/table_native_rhs.py --out results/table_native_rhs [--repeats 5]

The default scheme (the finite volume, the corrected Hamiltonian) on one rank: `fem run` of the 30° strip
(`runs/strip30.toml`) at the cell sizes of its work-precision ladder, and of the cone of radius 40
(`runs/cone40.toml`) at two, to t₁, with TS calling the compiled stage itself (fem.table.native_rhs)
and with petsc4py's Python callback (the same kernels; the fields are bitwise the same, which this
checks too).  The solve time of summary.json, repeat after repeat in turn; native / Python per
repeat, median and range.  Writes table_native_rhs.csv/.json and .png.
"""
from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from prologue import ROOT, parser  # noqa: E402  (first: the checkout's fem)

CASES = (("strip30", 4.76), ("strip30", 3.57), ("strip30", 2.5), ("strip30", 1.75), ("strip30", 1.25),
         ("cone40", 2.11), ("cone40", 1.05))


def _run(scene: str, cell: float, out: Path, native: bool) -> dict:
    import h5py

    from fem import cli
    from fem.table import native_rhs

    eligible = native_rhs.eligible
    if not native:
        native_rhs.eligible = lambda surf: False
    try:
        code = cli.main(["run", str(ROOT / "runs" / f"{scene}.toml"), "--set", f"table.cell_size={cell}",
                         "--set", 'output.times=["t1"]', "--out", str(out), "--overwrite", "--quiet"])
    finally:
        native_rhs.eligible = eligible
    if code:
        raise SystemExit(f"fem run {scene} at {cell} d failed ({code})")
    summary = json.loads((out / "summary.json").read_text())
    with h5py.File(out / "fields.h5") as f:
        R = f["frame0"]["R"][()]
    return {"solve": summary["wall_s"]["solve"], "steps": summary["steps"], "rhs": summary["table"]["rhs"],
            "triangles": summary["table"]["triangles"], "R": R}


def measure(scene: str, cell: float, repeats: int, folder: Path) -> dict:
    _run(scene, cell, folder / "warm", True)                  # JIT and the mesh cache
    _run(scene, cell, folder / "warm", False)
    times = {True: [], False: []}
    for _ in range(repeats):
        runs = {native: _run(scene, cell, folder / f"n{native}", native) for native in (True, False)}
        if runs[True]["rhs"] != "native" or not np.array_equal(runs[True]["R"], runs[False]["R"]):
            raise SystemExit(f"{scene} at {cell} d: the native run is not the Python one bit for bit")
        for native, r in runs.items():
            times[native].append(r["solve"])
    ratio = np.array(times[True]) / np.array(times[False])
    return {"scene": scene, "cell": cell, "triangles": runs[True]["triangles"], "steps": runs[True]["steps"],
            "native_s": float(np.median(times[True])), "python_s": float(np.median(times[False])),
            "native_over_python": float(np.median(ratio)), "min": float(ratio.min()), "max": float(ratio.max()),
            "us_per_stage_native": float(np.median(times[True])) / (10 * runs[True]["steps"]) * 1e6,
            "us_per_stage_python": float(np.median(times[False])) / (10 * runs[True]["steps"]) * 1e6}


def main(argv=None) -> list[dict]:
    ap = parser(__doc__, "table_native_rhs")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    from fem.core.output import pyplot, write_table

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for scene, cell in CASES:
            rows.append(measure(scene, cell, args.repeats, Path(tmp)))
            r = rows[-1]
            print(f"{scene} {cell} d ({r['triangles']} triangles, {r['steps']} steps): native {r['native_s']*1e3:.2f} ms, "
                  f"Python {r['python_s']*1e3:.2f} ms, native / Python {r['native_over_python']:.2f} "
                  f"({r['min']:.2f}-{r['max']:.2f})", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    write_table(args.out, "table_native_rhs", rows)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5), layout="constrained")
    for scene, marker in (("strip30", "o"), ("cone40", "s")):
        mine = [r for r in rows if r["scene"] == scene]
        tri = [r["triangles"] for r in mine]
        ax.loglog(tri, [r["us_per_stage_python"] for r in mine], marker + "--", label=f"{scene}, Python callback")
        ax.loglog(tri, [r["us_per_stage_native"] for r in mine], marker + "-", label=f"{scene}, native stage")
    ax.set_xlabel("triangles")
    ax.set_ylabel("solve time per stage [µs]")
    ax.set_title("the default scheme on one rank: TS's callback")
    ax.legend(fontsize=8)
    fig.savefig(args.out / "table_native_rhs.png", dpi=110)
    plt.close(fig)
    return rows


if __name__ == "__main__":
    main()
