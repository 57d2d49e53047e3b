"""FE / PyClaw at equal error, over several runs of the work-precision report: the spread.

    .venv/bin/python benchmarks/ratio_spread.py --out results/ratio_spread [--runs 3]
        [--schemes dg-p1-ssp,dg-p2-ssp,pyclaw-mc]

Runs `fem convergence runs/open_cell.toml` `--runs` times, one after the other, each in its
own process (the ladders to t_end, so both the t₁ and the full-avalanche measures), and
collects every run's ratios.csv.  For each measure and error level: the fastest FE
scheme and FE / PyClaw of each run, and their smallest, median and largest value.
Writes ratio_spread.csv/.json and ratio_spread.png.
"""
from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np

from prologue import ROOT, parser  # noqa: E402  (first: the checkout's fem)

from fem.core.output import pyplot, write_table  # noqa: E402


def one_run(out: Path, schemes: str) -> list[dict]:
    cmd = [sys.executable, "-m", "fem", "convergence", str(ROOT / "runs" / "open_cell.toml"), "--out", str(out),
           "--schemes", schemes, "--overwrite", "--quiet"]
    print(" ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    with open(out / "ratios.csv") as fh:
        return list(csv.DictReader(fh))


def spread(runs: list[list[dict]]) -> list[dict]:
    rows = []
    for k, first in enumerate(runs[0]):
        per_run = [float(r[k]["best_fe_wall_s"]) / float(r[k]["pyclaw-mc_wall_s"]) for r in runs]
        rows.append({"measure": first["measure"], "level": float(first["level"]),
                     "fastest_fe": "/".join(sorted({r[k]["best_fe"] for r in runs})),
                     "fe_over_pyclaw_min": min(per_run), "fe_over_pyclaw_median": float(np.median(per_run)),
                     "fe_over_pyclaw_max": max(per_run), "runs": " ".join(f"{v:.3g}" for v in per_run)})
    return rows


def plot(rows: list[dict], path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    for measure, marker in (("t1", "o"), ("full", "s")):
        rs = [r for r in rows if r["measure"] == measure]
        if not rs:
            continue
        lv = [r["level"] for r in rs]
        med = np.array([r["fe_over_pyclaw_median"] for r in rs])
        lo = med - np.array([r["fe_over_pyclaw_min"] for r in rs])
        hi = np.array([r["fe_over_pyclaw_max"] for r in rs]) - med
        ax.errorbar(lv, med, yerr=[lo, hi], marker=marker, capsize=4,
                    label="error at t₁" if measure == "t1" else "largest error to t_end")
    ax.axhline(0.5, ls="--", color="gray", label="target 0.5")
    ax.axhline(1.0, ls=":", color="k")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.invert_xaxis()
    ax.set_xlabel("rel. L1 error of R")
    ax.set_ylabel("FE / PyClaw wall time at equal error")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = parser(__doc__, "ratio_spread")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--schemes", default="dg-p1-ssp,dg-p2-ssp,pyclaw-mc")
    args = ap.parse_args(argv)
    if "pyclaw-mc" not in args.schemes.split(","):
        print("ratio_spread: error: --schemes must include pyclaw-mc", file=sys.stderr)
        return 2
    runs = [one_run(args.out / f"run_{i + 1}", args.schemes) for i in range(args.runs)]
    rows = spread(runs)
    write_table(args.out, "ratio_spread", rows)
    plot(rows, args.out / "ratio_spread.png")
    for r in rows:
        print(f"{r['measure']:>4} {r['level']:.0e}: {r['fastest_fe']}, FE / PyClaw {r['fe_over_pyclaw_median']:.2f} "
              f"(runs {r['runs']})")
    print(f"wrote {args.out}/ratio_spread.csv, ratio_spread.json, ratio_spread.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
