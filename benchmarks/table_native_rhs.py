"""Whole runs with the table's native stage against the Python callback, in turn in one process.

    .venv/bin/python benchmarks/table_native_rhs.py --out results/table_native_rhs [--repeats 5]

The finite volume on one rank, runs as `fem run` makes them (fem.table.run.run, in this process, no files):
the 30° strip (`runs/strip30.toml`) at the cell sizes of its work-precision ladder, and the cone of
radius 40 (`runs/cone40.toml`) at two, with the corrected Hamiltonian (the default) and with the fitted
one, to t₁, with TS calling the compiled stage itself (fem.table.native_rhs)
and with petsc4py's Python callback (the same kernels; the fields are bitwise the same, which this
checks too).  The solve time of summary.json, repeat after repeat in turn; native / Python per
repeat, median and range.  Writes table_native_rhs.csv/.json and .png.
"""
from __future__ import annotations

import contextlib

import numpy as np

from prologue import ROOT, parser  # noqa: E402  (first: the checkout's fem)

CASES = (("strip30", 4.76, "corrected"), ("strip30", 3.57, "corrected"), ("strip30", 2.5, "corrected"),
         ("strip30", 1.75, "corrected"), ("strip30", 1.25, "corrected"), ("cone40", 2.11, "corrected"),
         ("cone40", 1.05, "corrected"), ("cone40", 3.08, "fitted"), ("cone40", 2.11, "fitted"),
         ("cone40", 1.05, "fitted"))


@contextlib.contextmanager
def python_callback(on: bool = True):
    """Within it (if `on`), every table run uses petsc4py's Python callback, not the native stage."""
    from fem.table import native_rhs

    eligible = native_rhs.eligible
    if on:
        native_rhs.eligible = lambda surf: False
    try:
        yield
    finally:
        native_rhs.eligible = eligible


def _run(scene: str, cell: float, hamiltonian: str, native: bool) -> dict:
    """`fem run` of the scene at the cell size to t₁, in this process (fem.table.run.run: no files)."""
    from fem.table import run as table_run, scene as table_scene

    sc = table_scene.load(ROOT / "runs" / f"{scene}.toml", [f"table.cell_size={cell}", 'output.times=["t1"]',
                                                                   f'scheme.hamiltonian="{hamiltonian}"'])
    with python_callback(not native):
        result = table_run.run(sc)
    summary = result.summary
    return {"solve": summary["wall_s"]["solve"], "steps": summary["steps"], "rhs": summary["table"]["rhs"],
            "triangles": summary["table"]["triangles"], "R": result.frames["R"][-1]}


def measure(scene: str, cell: float, hamiltonian: str, repeats: int) -> dict:
    _run(scene, cell, hamiltonian, True)                      # JIT and the mesh cache
    _run(scene, cell, hamiltonian, False)
    times = {True: [], False: []}
    for _ in range(repeats):
        runs = {native: _run(scene, cell, hamiltonian, native) for native in (True, False)}
        if runs[True]["rhs"] != "native" or not np.array_equal(runs[True]["R"], runs[False]["R"]):
            raise SystemExit(f"{scene} at {cell} d: the native run is not the Python one bit for bit")
        for native, r in runs.items():
            times[native].append(r["solve"])
    ratio = np.array(times[True]) / np.array(times[False])
    return {"scene": scene, "cell": cell, "hamiltonian": hamiltonian, "triangles": runs[True]["triangles"], "steps": runs[True]["steps"],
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
    for scene, cell, hamiltonian in CASES:
        rows.append(measure(scene, cell, hamiltonian, args.repeats))
        r = rows[-1]
        print(f"{scene} {hamiltonian} {cell} d ({r['triangles']} triangles, {r['steps']} steps): native {r['native_s']*1e3:.2f} ms, "
              f"Python {r['python_s']*1e3:.2f} ms, native / Python {r['native_over_python']:.2f} "
              f"({r['min']:.2f}-{r['max']:.2f})", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    write_table(args.out, "table_native_rhs", rows)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5), layout="constrained")
    for scene, hamiltonian, marker in (("strip30", "corrected", "o"), ("cone40", "corrected", "s"),
                                       ("cone40", "fitted", "^")):
        mine = sorted((r for r in rows if r["scene"] == scene and r["hamiltonian"] == hamiltonian),
                      key=lambda r: r["triangles"])
        tri = [r["triangles"] for r in mine]
        name = f"{scene} ({hamiltonian})"
        line, = ax.loglog(tri, [r["us_per_stage_native"] for r in mine], marker + "-", label=f"{name}, native stage")
        ax.loglog(tri, [r["us_per_stage_python"] for r in mine], marker + "--", color=line.get_color(),
                  label=f"{name}, Python callback")
    ax.set_xlabel("triangles")
    ax.set_ylabel("solve time per stage [µs]")
    ax.set_title("the finite volume on one rank: TS's callback")
    ax.legend(fontsize=8)
    fig.savefig(args.out / "table_native_rhs.png", dpi=110)
    plt.close(fig)
    return rows


if __name__ == "__main__":
    main()
