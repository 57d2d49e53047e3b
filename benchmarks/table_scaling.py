"""Strong scaling of a 2-D run: the cone's disc at about 2·10⁵ triangles on 1 and 2 ranks (issue 19).

    .venv/bin/python benchmarks/table_scaling.py --out results/table_scaling
        [--triangles 2e5] [--until 5.0] [--degree 0] [--repeats 3] [--ranks 1,2]

Each rank count runs `fem run runs/cone.toml` through mpirun on a disc of radius 300 d meshed at the
cell size that gives about `--triangles` triangles, to `--until` (a few dozen steps; the fields are
not written), in turn, `--repeats` times.  The time is the summary's `solve_s`: the time loop, without
meshing, JIT and set-up.  The speed-up of each repeat is the 1-rank time over the 2-rank time of
that repeat, side by side; the runs must take the same steps and end with the same mass to 1e-12.
Writes table_scaling.csv/.json and table_scaling.png.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

from prologue import ROOT, parser, mpi_env  # noqa: E402  (first: the checkout's fem)

from fem.core.output import pyplot, write_table  # noqa: E402

RADIUS = 300.0


def cell_size_for(triangles: float) -> float:
    return math.sqrt(math.pi * RADIUS * RADIUS / (math.sqrt(3.0) / 4.0 * triangles))


def run(ranks: int, triangles: float, until: float, degree: int, out: Path) -> dict:
    cmd = ["mpirun", "-n", str(ranks), "--allow-run-as-root", "--oversubscribe", "--bind-to", "none",
           sys.executable, "-m", "fem", "run", str(ROOT / "runs" / "cone.toml"),
           "--set", f"table.size=[{RADIUS}]", "--set", f"table.cell_size={cell_size_for(triangles)}",
           "--set", f"scheme.degree={degree}", "--set", "scheme.hamiltonian='corrected'",
           "--set", f"output.times=[{until}]", "--set", "output.fields=false",
           "--out", str(out), "--overwrite", "--quiet"]
    env = mpi_env()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    s = json.loads((out / "summary.json").read_text())
    return {**s["table"], "steps": s["steps"], "solve_s": s["wall_s"]["solve"]}


def main(argv=None) -> list[dict]:
    ap = parser(__doc__, "table_scaling")
    ap.add_argument("--triangles", type=float, default=2e5)
    ap.add_argument("--until", type=float, default=5.0)
    ap.add_argument("--degree", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ranks", default="1,2")
    args = ap.parse_args(argv)
    ranks = [int(r) for r in args.ranks.split(",")]
    args.out.mkdir(parents=True, exist_ok=True)
    found = {n: [] for n in ranks}
    for k in range(args.repeats):
        for n in ranks:
            s = run(n, args.triangles, args.until, args.degree, args.out / f"run_{n}")
            found[n].append(s)
            print(f"repeat {k + 1}: {n} rank(s), {s['triangles']} triangles, {s['steps']} steps, "
                  f"solve {s['solve_s']:.2f} s", flush=True)
    base = found[ranks[0]]
    for n in ranks:
        for a, b in zip(base, found[n]):
            if a["steps"] != b["steps"] or abs(a["mass_final"] - b["mass_final"]) > 1e-12 * abs(a["mass_final"]):
                raise SystemExit(f"table_scaling: {n} ranks differ from {ranks[0]}: steps {a['steps']} / "
                                 f"{b['steps']}, mass {a['mass_final']!r} / {b['mass_final']!r}")
    rows = []
    for n in ranks:
        t = np.array([s["solve_s"] for s in found[n]])
        speedups = np.array([a["solve_s"] for a in base]) / t
        rows.append({"ranks": n, "triangles": found[n][0]["triangles"], "degree": args.degree,
                     "steps": found[n][0]["steps"], "solve_s_median": float(np.median(t)),
                     "solve_s_min": float(t.min()), "solve_s_max": float(t.max()),
                     "speedup_median": float(np.median(speedups)), "speedup_min": float(speedups.min()),
                     "speedup_max": float(speedups.max()),
                     "ns_per_triangle_step": float(np.median(t)) / found[n][0]["steps"] / found[n][0]["triangles"] * 1e9 * n})
    write_table(args.out, "table_scaling", rows)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.6), layout="constrained")
    ax.errorbar([r["ranks"] for r in rows], [r["speedup_median"] for r in rows],
                yerr=[[r["speedup_median"] - r["speedup_min"] for r in rows],
                      [r["speedup_max"] - r["speedup_median"] for r in rows]], marker="o", label="measured")
    ax.plot(ranks, [n / ranks[0] for n in ranks], "k--", label="ideal")
    ax.axhline(1.8, color="tab:red", ls=":", label="target at 2 ranks (1.8)")
    ax.set_xlabel("ranks")
    ax.set_ylabel("speed-up of the time loop")
    ax.set_title(f"cone, {rows[0]['triangles']} triangles, DG-P{args.degree}")
    ax.legend()
    fig.savefig(args.out / "table_scaling.png", dpi=110)
    plt.close(fig)
    for r in rows:
        print(f"{r['ranks']} rank(s): {r['solve_s_median']:.2f} s [{r['solve_s_min']:.2f}, {r['solve_s_max']:.2f}], "
              f"speed-up {r['speedup_median']:.2f} [{r['speedup_min']:.2f}, {r['speedup_max']:.2f}]")
    return rows


if __name__ == "__main__":
    main()
