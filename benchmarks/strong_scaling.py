"""Strong scaling of one large run: the paper's open cell with N = 10⁵ cells on 1 and 2 ranks.

    .venv/bin/python benchmarks/strong_scaling.py --out results/strong_scaling [--cells 100000]
        [--until 0.05*t1] [--ranks 1,2]

Each rank count runs `fem run runs/open_cell.toml` through mpirun (DG-P1, SSP-RK3, CFL 0.5)
to the same time; the solve time comes from its summary.json (JIT and set-up excluded).
The fields of every run are compared with the 1-rank run (serial equals parallel).
Writes strong_scaling.csv/.json and strong_scaling.png.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from prologue import ROOT, parser, mpi_env  # noqa: E402  (first: the checkout's fem)

from fem.core.fields import read_fields  # noqa: E402
from fem.core.output import pyplot, write_table  # noqa: E402


def mpirun(n: int) -> list[str]:
    return ["mpirun", "-n", str(n), "--allow-run-as-root", "--oversubscribe", "--bind-to", "none"]


def run(n: int, cells: int, until: str, out: Path) -> dict:
    cmd = mpirun(n) + [sys.executable, "-m", "fem", "run", str(ROOT / "runs" / "open_cell.toml"),
                       "--set", f"mesh.cells={cells}", "--set", f'output.times=["{until}"]',
                       "--out", str(out), "--overwrite", "--quiet"]
    env = mpi_env()
    print(" ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    return json.loads((out / "summary.json").read_text())


def main(argv=None) -> int:
    ap = parser(__doc__, "strong_scaling")
    ap.add_argument("--cells", type=int, default=100_000)
    ap.add_argument("--until", default="0.05*t1")
    ap.add_argument("--ranks", default="1,2")
    args = ap.parse_args(argv)
    ranks = [int(r) for r in args.ranks.split(",")]
    args.out.mkdir(parents=True, exist_ok=True)
    rows, reference = [], None
    for n in ranks:
        folder = args.out / f"ranks_{n}"
        s = run(n, args.cells, args.until, folder)
        fields = read_fields(folder)
        if reference is None:
            reference = fields
        diff = max(float(np.max(np.abs(fields[name][-1] - reference[name][-1]))) for name in ("R", "h_tilde"))
        rows.append({"ranks": n, "cells": s["open_cell"]["cells"], "dofs": s["open_cell"]["dofs"], "steps": s["steps"],
                     "solve_s": s["wall_s"]["solve"], "jit_s": s["open_cell"]["jit_s"], "total_s": s["wall_s"]["total"],
                     "max_diff_vs_1_rank": diff})
    for r in rows:
        r["speedup"] = rows[0]["solve_s"] / r["solve_s"]
        r["efficiency"] = r["speedup"] / (r["ranks"] / rows[0]["ranks"])
    write_table(args.out, "strong_scaling", rows, {"command": " ".join(sys.argv), "rows": rows,
                                                   "cpu_count": os.cpu_count()})
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 4))
    ax.plot([r["ranks"] for r in rows], [r["speedup"] for r in rows], "o-", label="measured")
    ax.plot([r["ranks"] for r in rows], [r["ranks"] / rows[0]["ranks"] for r in rows], "k:", label="ideal")
    ax.set_xlabel("MPI ranks")
    ax.set_ylabel("speed-up of the solve")
    ax.set_title(f"strong scaling, {args.cells} cells, to t = {args.until}", fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out / "strong_scaling.png", dpi=110)
    for r in rows:
        print(f"{r['ranks']} rank(s): solve {r['solve_s']:.2f} s, speed-up {r['speedup']:.2f}, "
              f"efficiency {r['efficiency']:.2f}, max |diff| vs 1 rank {r['max_diff_vs_1_rank']:.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
