"""A stage with the fitted Hamiltonian against one with the default (corrected) one, in turn in one process.

    .venv/bin/python benchmarks/table_fitted_stage.py --out results/table_fitted_stage
        [--triangles 1.2e4 1e5] [--rounds 7] [--calls 5]

On the cone's disc of `benchmarks/table_profile.py` (a cone under a wavy layer), the finite-volume layer,
one rank: `TableScheme.rates` with `hamiltonian = "corrected"` and with `"fitted"` (fem.table.fitted),
round after round in turn; the two schemes' set-up times too (the fitted one builds its least-squares
fits).  ns per triangle and stage, median and range over the rounds, and fitted / corrected per round.
Writes table_fitted_stage.csv/.json and .png.
"""
from __future__ import annotations

import time

import numpy as np

from prologue import parser  # noqa: E402  (first: the checkout's fem)

HAMILTONIANS = ("corrected", "fitted")


def measure(triangles: float, rounds: int, calls: int) -> list[dict]:
    import table_profile as prof
    from mpi4py import MPI

    from fem.table import run as table_run, scene as table_scene
    from fem.table.scheme import TableScheme

    sc = table_scene.load(prof.ROOT / "runs" / "cone.toml", [f"table.size=[{prof.RADIUS}]",
                                                             f"table.cell_size={prof.cell_size_for(triangles)}"])
    mesh, tags, sides, delta_of = table_run.build_table(sc.table, MPI.COMM_SELF)
    schemes, setup = {}, {}
    for name in HAMILTONIANS:
        t0 = time.perf_counter()
        schemes[name] = TableScheme(mesh, tags, sides, sc.table_model(), layer="fv", hamiltonian=name)
        setup[name] = time.perf_counter() - t0
    s = schemes["corrected"]
    h = sc.names()["theta_max"] * delta_of(s.X)
    h[s.fixed] = 0.0
    P = s.R_points
    R = sc.model.d * 2.0 * (1.0 + 0.5 * np.sin(P[:, 0] / 20.0) * np.cos(P[:, 1] / 20.0))
    dh, dR, q = np.zeros(s.nh), np.zeros(s.nR), np.zeros(len(sides.open_tags))
    for scheme in schemes.values():
        scheme.rates(0.0, h, R, dh, dR, q)
    times = {name: [] for name in HAMILTONIANS}
    for _ in range(rounds):
        for name, scheme in schemes.items():
            t0 = time.perf_counter()
            for _ in range(calls):
                scheme.rates(0.0, h, R, dh, dR, q)
            times[name].append((time.perf_counter() - t0) / calls / s.ncells * 1e9)
    ratio = np.array(times["fitted"]) / np.array(times["corrected"])
    return [{"triangles": s.ncells, "hamiltonian": name, "ns_per_triangle": float(np.median(ts)),
             "min": float(min(ts)), "max": float(max(ts)), "setup_s": setup[name],
             "fitted_over_corrected": f"{np.median(ratio):.2f} ({ratio.min():.2f}–{ratio.max():.2f})"}
            for name, ts in times.items()]


def main(argv=None) -> list[dict]:
    ap = parser(__doc__, "table_fitted_stage")
    ap.add_argument("--triangles", type=float, nargs="+", default=[1.2e4, 1e5])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--calls", type=int, default=5)
    args = ap.parse_args(argv)
    from fem.core.output import pyplot, write_table

    rows = []
    for size in args.triangles:
        rows += measure(size, args.rounds, args.calls)
        print(f"{rows[-1]['triangles']} triangles: " + ", ".join(
            f"{r['hamiltonian']} {r['ns_per_triangle']:.0f} ns (set-up {r['setup_s']:.2f} s)" for r in rows[-2:])
            + f"; fitted / corrected {rows[-1]['fitted_over_corrected']}", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    write_table(args.out, "table_fitted_stage", rows)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5), layout="constrained")
    sizes = sorted({r["triangles"] for r in rows})
    for k, name in enumerate(HAMILTONIANS):
        mine = [next(r for r in rows if r["triangles"] == sz and r["hamiltonian"] == name) for sz in sizes]
        med = np.array([r["ns_per_triangle"] for r in mine])
        err = np.array([med - [r["min"] for r in mine], [r["max"] for r in mine] - med])
        ax.bar(np.arange(len(sizes)) + (k - 0.5) * 0.4, med, 0.4, yerr=err, label=name)
    ax.set_xticks(np.arange(len(sizes)), [f"{sz} triangles" for sz in sizes])
    ax.set_ylabel("ns per triangle and stage")
    ax.set_title("a finite-volume stage: the two Hamiltonians, one rank")
    ax.legend()
    fig.savefig(args.out / "table_fitted_stage.png", dpi=110)
    plt.close(fig)
    return rows


if __name__ == "__main__":
    main()
