"""The README's verified figures on the Debian release this runs on (one column per release).

    .venv/bin/python demos/release_figures.py [--out results/release_figures]

Run it on Debian 12 and on Debian 13 (`./dev shell-matrix` runs it in the other
release's root) and compare the two `release_figures.md` tables.  It measures:

* the delivered open-cell scene (`runs/open_cell.toml`, 500 cells, 13 output times to
  t_end) with DG-P1/SSP-RK3 and SUPG-P1/Crank–Nicolson: the largest relative L1 error of
  R and h̃ over the frames, the R_max error, t_Qmax against t_exit, the mass balance;
* serial against `mpirun -n 2`: the largest field difference, relative to the field's
  largest value over the frames (0 means bitwise equal);
* the faithful DG output: fields.xdmf read back against the nodal values of the run;
* ParaView: pvbatch opens fields.xdmf and checks h̃ against the analytic solution.

Writes release_figures.json, release_figures.md and release_figures.png (the per-frame
errors of both schemes).
"""
from __future__ import annotations

import argparse
import json
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fem.core.output import pyplot  # noqa: E402

SCENE = REPO / "runs" / "open_cell.toml"
SCHEMES = {"DG-P1, SSP-RK3, CFL 0.5": [],
           "SUPG-P1, Crank–Nicolson, CFL 0.5": ["--set", 'scheme.family="supg"', "--set", 'scheme.ts="cn"']}


def fem_cli(*args, ranks: int | None = None) -> None:
    cmd = [sys.executable, "-m", "fem", *map(str, args)]
    if ranks:
        cmd = ["mpirun", "-n", str(ranks), "--oversubscribe", "--allow-run-as-root", *cmd]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"release_figures: {' '.join(cmd)} failed (exit {proc.returncode}):\n{proc.stdout[-2000:]}{proc.stderr[-3000:]}")


def versions() -> dict:
    import dolfinx
    import petsc4py
    import ufl

    pv = None
    if shutil.which("pvbatch"):
        p = subprocess.run(["pvbatch", "--version"], capture_output=True, text=True)
        pv = (p.stdout + p.stderr).strip().splitlines()[-1] if (p.stdout + p.stderr).strip() else None
    release = {}
    for line in Path("/etc/os-release").read_text().splitlines():
        k, _, v = line.partition("=")
        release[k] = v.strip('"')
    return {"debian": release.get("PRETTY_NAME"), "dolfinx": dolfinx.__version__, "ufl": ufl.__version__,
            "petsc4py": petsc4py.__version__, "numpy": np.__version__, "python": platform.python_version(),
            "paraview": pv}


def field_difference(a: Path, b: Path) -> float:
    from fem.core.fields import read_fields

    fa, fb = read_fields(a), read_fields(b)
    worst = 0.0
    for name in ("R", "h_tilde"):
        scale = max(np.abs(u).max() for u in fa[name])
        worst = max(worst, max(float(np.abs(u - v).max()) for u, v in zip(fa[name], fb[name])) / scale)
    return worst


def faithful_output(folder: Path) -> float:
    """Largest |written − nodal| over the frames, relative to max |R|, for a fresh in-process run."""
    from fem.open_cell import scene
    from fem.core.fields import read_fields
    from fem import run

    r = run(scene.load(SCENE), out=folder, overwrite=True)
    data = read_fields(folder)
    worst = 0.0
    for name in ("R", "h_tilde"):
        scale = max(np.abs(f).max() for f in r.frames[name])
        for frame, written in zip(r.frames[name], data[name]):
            expected = np.stack([frame[:, :-1], frame[:, 1:]], axis=2).reshape(-1, 2)
            worst = max(worst, float(np.abs(written - expected).max()) / scale)
    return worst


def paraview_check(folder: Path, work: Path) -> str | None:
    if not shutil.which("pvbatch"):
        return None
    from fem.core import analytic
    from fem.open_cell import scene
    from fem.core.fields import read_fields

    data = read_fields(folder)
    cell = scene.load(SCENE).open_cell()
    x = data["x"].reshape(-1)
    k = 3
    exact = analytic.h_tilde(cell, x, data["times"][k])
    expected = work / "expected.json"
    expected.write_text(json.dumps({"times": data["times"], "frame": k, "x": x.tolist(),
                                    "h_tilde": np.asarray(exact).tolist()}))
    p = subprocess.run(["pvbatch", str(REPO / "tests" / "helpers" / "paraview_check.py"), str(folder), str(expected)],
                       capture_output=True, text=True)
    if p.returncode != 0 or "paraview ok" not in p.stdout:
        raise SystemExit(f"release_figures: pvbatch failed:\n{p.stdout[-2000:]}{p.stderr[-2000:]}")
    return p.stdout.strip().splitlines()[-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(REPO / "results" / "release_figures"))
    out = Path(ap.parse_args().out)
    out.mkdir(parents=True, exist_ok=True)
    fig = {"schemes": {}}
    # the mpirun runs come first: a parent process that has started MPI (importing dolfinx)
    # passes its MPI environment to a child mpirun, which Open MPI 4 (Debian 12) refuses
    for label, args in SCHEMES.items():
        tag = "supg" if "SUPG" in label else "dg"
        serial, parallel = out / f"{tag}-serial", out / f"{tag}-2ranks"
        fem_cli("run", SCENE, "--quiet", "--overwrite", *args, "--out", serial)
        fem_cli("run", SCENE, "--quiet", "--overwrite", *args, "--out", parallel, ranks=2)
        whole = json.loads((serial / "summary.json").read_text())
        s = {**whole["open_cell"], "steps": whole["steps"]}
        a, m = s["analytic"], s["measured"]
        fig["schemes"][label] = {
            "max_rel_l1_R": max(e["rel_l1_R"] for e in s["errors"]),
            "max_rel_l1_h_tilde": max(e["rel_l1_h_tilde"] for e in s["errors"]),
            "R_max_error": m["R_max"] / a["R_max"] - 1.0,
            "t_Qmax_vs_t_exit": m["t_Qmax"] / a["t_exit"] - 1.0,
            "mass_balance": whole["mass_balance"],
            "steps": s["steps"],
            "serial_vs_2_ranks": field_difference(serial, parallel),
            "errors": s["errors"],
        }
        print(f"release_figures: {label}: done", file=sys.stderr)
    fig["versions"] = versions()
    print(f"release_figures: {fig['versions']}", file=sys.stderr)
    fig["faithful_output"] = faithful_output(out / "faithful")
    fig["paraview"] = paraview_check(out / "dg-serial", out)
    (out / "release_figures.json").write_text(json.dumps(fig, indent=1))

    v = fig["versions"]
    lines = [f"{v['debian']}: DOLFINx {v['dolfinx']}, UFL {v['ufl']}, petsc4py {v['petsc4py']}, "
             f"numpy {v['numpy']}, Python {v['python']}, {v['paraview']}", "",
             "| scheme | max rel. L1 of R | max rel. L1 of h̃ | R_max error | t_Qmax vs t_exit | mass balance "
             "| serial vs 2 ranks |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for label, r in fig["schemes"].items():
        lines.append(f"| {label} | {r['max_rel_l1_R']:.2g} | {r['max_rel_l1_h_tilde']:.2g} | {r['R_max_error']:+.2g} "
                     f"| {r['t_Qmax_vs_t_exit']:+.2g} | {r['mass_balance']:+.2g} | {r['serial_vs_2_ranks']:.2g} |")
    lines += ["", f"faithful DG output: largest |written − nodal| / max|field| = {fig['faithful_output']:.2g}",
              f"pvbatch: {fig['paraview']}"]
    (out / "release_figures.md").write_text("\n".join(lines) + "\n")

    plt = pyplot()
    f, ax = plt.subplots(figsize=(7, 4))
    for label, r in fig["schemes"].items():
        t = [e["t"] for e in r["errors"]]
        ax.semilogy(t, [e["rel_l1_R"] for e in r["errors"]], "o-", label=f"R, {label}")
        ax.semilogy(t, [e["rel_l1_h_tilde"] for e in r["errors"]], "s--", label=f"h̃, {label}")
    ax.set_xlabel("t [1/Γ]")
    ax.set_ylabel("relative L1 error")
    ax.set_title(f"open cell, DOLFINx {v['dolfinx']} ({v['debian']})", fontsize=9)
    ax.legend(fontsize=7)
    f.tight_layout()
    f.savefig(out / "release_figures.png", dpi=120)
    print((out / "release_figures.md").read_text())


if __name__ == "__main__":
    main()
