"""FE / Cartesian FV at equal error in 2-D, over several runs of the work-precision report: the spread.

    .venv/bin/python benchmarks/table_ratio_spread.py --out results/table_ratio_spread [--runs 3]
        [--schemes fv-muscl,dg-p0-ssp,cartesian-muscl]

Runs `fem convergence` on runs/strip30.toml and runs/cone40.toml `--runs` times, one after the
other, each in its own process, and collects every run's ratios.csv: at rel. L1 of R = 1e-2 and
3e-3 (at t₁), the fastest FE scheme, its wall time, the Cartesian baseline's and FE / FV, with
their smallest, median and largest value.  The last run's report folders are kept
(DIR/strip30, DIR/cone40).  Writes table_ratio_spread.csv/.json and table_ratio_spread.png.
"""
from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np

from prologue import ROOT, parser  # noqa: E402  (first: the checkout's fem)

from fem.core.output import pyplot, write_table  # noqa: E402

SCENES = ("strip30", "cone40")


def one_run(scene: str, out: Path, schemes: str | None = None) -> list[dict]:
    cmd = [sys.executable, "-m", "fem", "convergence", str(ROOT / "runs" / f"{scene}.toml"), "--out", str(out),
           "--overwrite", "--quiet", *(["--schemes", schemes] if schemes else [])]
    print(" ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    with open(out / "ratios.csv") as fh:
        return list(csv.DictReader(fh))


def _f(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def spread(scene: str, runs: list[list[dict]]) -> list[dict]:
    rows = []
    for k, first in enumerate(runs[0]):
        row = {"scene": scene, "level": _f(first["level"]), "best_fe": ",".join(sorted({r[k]["best_fe"] for r in runs}))}
        for key in ("best_fe_wall_s", "cartesian_muscl_wall_s", "fe_over_fv"):
            vals = np.array([_f(r[k][key]) for r in runs])
            row[f"{key}_runs"] = " ".join(f"{v:.4g}" for v in vals)
            ok = vals[np.isfinite(vals)]
            row[f"{key}_min"], row[f"{key}_median"], row[f"{key}_max"] = (
                (float(ok.min()), float(np.median(ok)), float(ok.max())) if len(ok) == len(vals) else (float("nan"),) * 3)
        rows.append(row)
    return rows


def plot(rows: list[dict], path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, scene in enumerate(SCENES):
        rs = [r for r in rows if r["scene"] == scene]
        for j, r in enumerate(rs):
            vals = [float(v) for v in r["fe_over_fv_runs"].split()]
            x = i * 3 + j
            ax.plot([x] * len(vals), vals, "o", color=f"C{j}", label=f"rel. L1 {r['level']:.0e}" if i == 0 else None)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_yscale("log")
    ax.set_xticks([0.5, 3.5], list(SCENES))
    ax.set_ylabel("FE wall time / Cartesian FV wall time (each run)")
    ax.set_title("2-D: fem's fastest scheme against a Cartesian MUSCL code at equal error", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = parser(__doc__, "table_ratio_spread")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--schemes", help="the methods of each report (fem convergence --schemes; default: all)")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for scene in SCENES:
        runs = [one_run(scene, args.out / scene, args.schemes) for _ in range(args.runs)]
        rows += spread(scene, runs)
    write_table(args.out, "table_ratio_spread", rows, {"runs": args.runs, "scenes": list(SCENES)})
    plot(rows, args.out / "table_ratio_spread.png")
    for r in rows:
        print(f"{r['scene']:8s} {r['level']:.0e}: FE {r['best_fe']:10s} FE/FV runs {r['fe_over_fv_runs']}"
              f" (median {r['fe_over_fv_median']:.3g})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
