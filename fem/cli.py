"""Command line: `fem run SCENE`, `fem view DIR`.  Also `python -m fem`.

Only this module configures logging; only rank 0 logs.  Any argument that
starts with a single dash and is not one of ours (`-ts_type bdf`,
`-snes_monitor`, ...) goes to PETSc's options database.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import fem

DEFAULT_OUT = Path("results")


class _OneLine(argparse.ArgumentParser):
    def error(self, message):
        sys.stderr.write(f"fem: error: {message}\n")
        raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    p = _OneLine(prog="fem", description="Thick granular surface flows (Aradian, Raphaël, de Gennes) in DOLFINx.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_OneLine)
    r = sub.add_parser("run", help="run a scene file")
    r.add_argument("scene")
    r.add_argument("--out", help="output folder (default results/<scene name>)")
    r.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a scene value")
    r.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    r.add_argument("--quiet", action="store_true", help="no progress bar, warnings only")
    r.add_argument("--restart", metavar="DIR", help="continue from DIR/checkpoint.h5 (same scene)")
    st = sub.add_parser("stability", help="run the stiff and extreme cases; write stability.csv/.md/.png")
    st.add_argument("--out", default="results/stability")
    st.add_argument("--only", nargs="+", metavar="CASE", help="run only these cases")
    st.add_argument("--quick", action="store_true", help="skip the long cases (dune, v_uh = 0.01, 10⁵ cells)")
    st.add_argument("--quiet", action="store_true")
    c = sub.add_parser("convergence", help="error against run time: mesh ladders of the FE schemes and the "
                                           "baselines; work_precision.csv/.png, orders.csv, ratios.csv")
    c.add_argument("scene")
    c.add_argument("--out", help="output folder (default results/<scene name>-work-precision)")
    c.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a scene value")
    c.add_argument("--schemes", help="comma-separated methods (default: all): " + ", ".join(_method_names())
                   + "; on a 2-D scene: fv-muscl, dg-p0-ssp, dg-p1-ssp, cartesian-muscl")
    c.add_argument("--cells", help="comma-separated mesh ladder for every FE scheme (default: one per scheme); "
                                   "on a 2-D scene, cells along the table's length")
    c.add_argument("--baseline-cells", help="comma-separated mesh ladder for the baselines")
    c.add_argument("--until", choices=("t1", "t_end"), default="t_end",
                   help="(1-D scenes) stop at t1 (with the scene's output times before it), or go on through them to t_end (the *_full columns)")
    c.add_argument("--repeat", type=int, default=5,
                   help="time a solve to t1 shorter than 1 s this many times in all, keep the fastest (default 5)")
    c.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    c.add_argument("--quiet", action="store_true")
    sw = sub.add_parser("sweep", help="a parameter sweep over scenes, spread across the MPI ranks; one table")
    sw.add_argument("sweep")
    sw.add_argument("--out", help="output folder (default results/<sweep name>)")
    sw.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    sw.add_argument("--quiet", action="store_true")
    v = sub.add_parser("view", help="draw a run folder: R(x, t) from spacetime.h5, R(x) and h̃(x) at the "
                                    "output times; optionally an animation")
    v.add_argument("folder")
    v.add_argument("--png", help="image file (default FOLDER/view.png)")
    v.add_argument("--animate", metavar="FILE", help="also write an animation of R(x, t) and h̃(x, t) over the "
                                                     "space–time rows: FILE.gif, or FILE.mp4 (needs ffmpeg)")
    v.add_argument("--fps", type=float, default=20.0, help="frames per second of --animate (default 20)")
    v.add_argument("--window", action="store_true", help="also open a window (needs a display)")
    v.add_argument("--heaps", metavar="DIR", nargs="?", const="", default=None,
                   help="(2-D runs) also render the heap at each output time in 3-D with pyvista: "
                        "DIR/heap_K.png and DIR/heaps.gif (default FOLDER/heaps)"), 
    k = sub.add_parser("keys", help="print the scene-key reference of both dimensions (markdown), from the "
                                    "dataclasses that read scene files")
    k.add_argument("--write", metavar="FILE", help="write it to FILE (docs/scene_keys.md) instead")
    return p


def _method_names() -> list[str]:
    from fem.reports.methods import ALL_METHODS

    return list(ALL_METHODS)


def _ints(text: str | None, what: str) -> tuple | None:
    if text is None:
        return None
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        from fem.core.errors import SceneError

        raise SceneError(f"{what} expects comma-separated integers, got {text!r}") from None


def _split_petsc(argv: list[str]) -> tuple[list[str], list[str]]:
    ours, petsc, i = [], [], 0
    known = {"--out", "--set", "--overwrite", "--quiet", "--restart", "--png", "--window", "--only", "--quick",
             "-h", "--help"}
    while i < len(argv):
        a = argv[i]
        if a.startswith("-") and not a.startswith("--") and a not in known and len(a) > 2:
            petsc.append(a)
            if i + 1 < len(argv) and not argv[i + 1].startswith("-"):
                petsc.append(argv[i + 1])
                i += 1
        else:
            ours.append(a)
        i += 1
    return ours, petsc


def _rank() -> int:
    """MPI rank without initialising MPI for commands that do not need it."""
    import os

    for var in ("OMPI_COMM_WORLD_RANK", "PMI_RANK"):
        if var in os.environ:
            return int(os.environ[var])
    return 0


def _configure_logging(quiet: bool) -> None:
    level = logging.WARNING if quiet else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = []
    root.setLevel(logging.WARNING)
    fem_log = logging.getLogger("fem")
    fem_log.handlers[:] = [handler] if _rank() == 0 else [logging.NullHandler()]
    fem_log.setLevel(level)
    fem_log.propagate = False
    for noisy in ("ffcx", "UFL", "dolfinx"):
        logging.getLogger(noisy).setLevel(logging.WARNING)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ours, petsc = _split_petsc(argv)
    args = _parser().parse_args(ours)
    _configure_logging(getattr(args, "quiet", False))
    from fem.core.errors import RunInterrupted, SceneError, SolverError

    rank0 = _rank() == 0
    try:
        if petsc:
            from petsc4py import PETSc

            PETSc.Options().insertString(" ".join(petsc))
        if args.command == "run":
            return _run(args)
        if args.command == "stability":
            return _stability(args)
        if args.command == "convergence":
            return _convergence(args, argv)
        if args.command == "sweep":
            return _sweep(args)
        if args.command == "keys":
            return _keys(args)
        return _view(args)
    except (SceneError, SolverError) as exc:
        if rank0:
            sys.stderr.write(f"fem: error: {exc}\n")
        return 2
    except RunInterrupted as exc:
        if rank0:
            where = exc.result.out_dir
            sys.stderr.write(f"fem: interrupted by signal {exc.signum} at t = {exc.t:.6g}"
                             + (f"; partial results in {where} (summary.json: complete = false); "
                                f"continue with --restart {where} --out NEW_FOLDER" if where else "") + "\n")
        return 128 + exc.signum
    except KeyboardInterrupt:
        if rank0:
            sys.stderr.write("fem: interrupted before the time stepping; no output was committed\n")
        return 130


def _run(args) -> int:
    from mpi4py import MPI

    sc = fem.load_scene(args.scene, args.set)
    out = Path(args.out) if args.out else DEFAULT_OUT / sc.name
    result = fem.run(sc, out=out, overwrite=args.overwrite, progress=not args.quiet, restart=args.restart)
    if MPI.COMM_WORLD.rank == 0:
        print(format_summary(result.summary))
        print(f"outputs in {result.out_dir}")
    return 0


def _g(v) -> str:
    return "–" if v is None else format(v, ".6g")


def format_summary(s: dict) -> str:
    """The table that `fem run` prints, from summary.json of either dimension: the common figures, then
    the open cell's (finite elements against the analytic stages) or the table's."""
    wing = s["open_cell"] if s["dimension"] == 1 else s["table"]
    lines = _open_cell_lines(s, wing) if s["dimension"] == 1 else _table_lines(s, wing)
    w = s["wall_s"]
    state = "" if s["complete"] else f"; stopped at t = {s['t_reached']:.6g}" + (f" ({s['failure']})" if s["failure"] else "")
    lines.append(f"wall time: setup {w['setup']:.2f} s, solve {w['solve']:.2f} s, total {w['total']:.2f} s{state}")
    return "\n".join(lines)


def _open_cell_lines(s: dict, c: dict) -> list[str]:
    a, m = c.get("analytic"), c["measured"]
    lines = [f"{s['scene']}: {c['scheme'].upper()}-P{c['degree']}, ts {c['ts']}, CFL {c['cfl']}, "
             f"{c['cells']} cells, {s['steps']} steps, {s['ranks']} rank(s)",
             f"model: velocity {c['model']['velocity']}, exchange {c['model']['exchange']}, R0 = {c['model']['R0']}, "
             f"R_in = {c['model'].get('R_in', 0.0)}",
             f"{'quantity':<24}{'exact':>14}{'FE':>14}{'rel. diff':>12}"]
    if a:
        for name, fe, ref in (("R_max", m["R_max"], a["R_max"]), ("t_Qmax ~ t_exit", m["t_Qmax"], a["t_exit"])):
            diff = f"{(fe - ref) / ref:>12.2e}" if fe is not None and ref != 0 else f"{'–':>12}"
            lines.append(f"{name:<24}{ref:>14.6g}{_g(fe):>14}{diff}")
    else:
        lines.append(f"{'R_max (at t, x)':<24}{'-':>14}{m['R_max']:>14.6g}   t = {m['t_R_max']:.5g}, x = {m['x_R_max']:.5g}")
        lines.append(f"{'t_Qmax':<24}{'-':>14}{_g(m['t_Qmax']):>14}")
    lines.append(f"{'mass balance':<24}{'0':>14}{s['mass_balance']:>14.3e}")
    lines.append(f"{'min R':<24}{'≥ 0':>14}{m['R_min']:>14.3e}")
    if m["negative_mean_cells"]:
        lines.append(f"{'positivity device':<24}{m['negative_mean_cells']:>10d} cell(s) with a negative mean; "
                     f"{m['redistributed_mass']:.3e} of mass moved to the positive cells (the total kept)")
    if c["errors"]:
        lines.append(f"{'t':>10} {'stage':>6} {'rel L1 R':>12} {'rel L1 h~':>12}")
        for e in c["errors"]:
            lines.append(f"{e['t']:>10.4f} {e['stage']:>6} {e['rel_l1_R']:>12.3e} {e['rel_l1_h_tilde']:>12.3e}")
    else:
        lines.append("no exact solution for this model: no error table (see the model-comparison report)")
    res = c.get("resolution")
    if res:
        diff = res.get("companion_difference") or {}
        edge = res.get("edge") or []
        lines.append(f"resolution: {res['verdict']}"
                     + (f", every-other-vertex run differs by {max(diff.values()):.2%}" if diff else "")
                     + (f", edge offset ≤ {max(r['offset'] for r in edge):.3g}" if edge else "")
                     + (f"; about {res['cells_needed']} cells needed" if res["verdict"] != "resolved" else ""))
    lines.append(f"compilation (JIT): {c['jit_s']:.2f} s")
    return lines


def _table_lines(s: dict, t: dict) -> list[str]:
    q = t["mesh_quality"]
    steady = t.get("steady")
    reached = (f"{s['steps']} pseudo-time steps to the equilibrium ({'settled' if steady['settled'] else 'NOT settled'})"
               if steady else f"{s['steps']} steps to t = {s['t_reached']:.6g}")
    lines = [f"{s['scene']}: 2-D heap, {t['triangles']} triangles (radius ratio ≥ {q['radius_ratio_min']:.2f}), "
             f"{t['vertices']} vertices, {reached}, {s['ranks']} rank(s)",
             f"{'mass balance (rel.)':<24}{s['mass_balance']:>14.3e}" + ("  (outflow rate / source − 1)" if steady else ""),
             f"{'min R':<24}{t['min_R']:>14.3e}",
             f"{'source rate' if steady else 'poured':<24}{t['poured']:>14.6g}",
             f"{'stage evaluations':<24}{t['stage_evaluations']:>14.4g}  (triangle-stages)"]
    if steady:
        lines.append(f"{'residual (rel. L1)':<24}{steady['residual']:>14.3e}")
    if t.get("drained_set"):
        lines.append(f"{'moved off drained set':<24}{t['drained_mass_moved']:>14.6g}")
    for side, v in t["outflow"].items():
        lines.append(f"{('outflow rate ' if steady else 'outflow ') + side:<24}{v:>14.6g}")
    return lines


def _stability(args) -> int:
    from fem.reports.stability import run_suite

    rows = run_suite(Path(args.out), args.only, args.quick)
    if _rank() == 0:
        from fem.reports.stability import markdown

        print(markdown(rows))
        print(f"wrote {args.out}/stability.csv, stability.md, stability.png")
    return 0


def _convergence(args, argv) -> int:
    from fem.reports import convergence
    from fem.open_cell import scene as scene_mod
    from fem.core.errors import SceneError
    from fem.reports.methods import methods

    if args.repeat < 1:
        raise SceneError(f"--repeat must be ≥ 1, got {args.repeat}")
    if fem.is_table_scene(scene_mod.read_toml(args.scene)):
        return _convergence_2d(args, argv)
    sc = scene_mod.load(args.scene, args.set)
    chosen = methods(args.schemes.split(",") if args.schemes else None,
                     _ints(args.cells, "--cells"), _ints(args.baseline_cells, "--baseline-cells"))
    out = Path(args.out) if args.out else DEFAULT_OUT / f"{sc.name}-work-precision"
    info = convergence.run_report(sc, out, chosen, args.until, args.repeat, args.overwrite,
                                  "fem " + " ".join(argv))
    if _rank() == 0 and info:
        print(convergence.markdown_ratios(info["ratios"]))
        print(f"wrote {out}/work_precision.csv, work_precision.png, orders.csv, ratios.csv")
    return 0


def _convergence_2d(args, argv) -> int:
    from fem.reports import convergence
    from fem.table import scene as table_scene
    from fem.core.errors import SceneError

    if args.until != "t_end":
        raise SceneError("--until is for 1-D scenes; a 2-D report measures t₁ and every output time")
    sc = table_scene.load(args.scene, args.set)
    out = Path(args.out) if args.out else DEFAULT_OUT / f"{sc.name}-work-precision"
    info = convergence.run_table_report(sc, out, args.schemes.split(",") if args.schemes else None,
                                    _ints(args.cells, "--cells"), _ints(args.baseline_cells, "--baseline-cells"),
                                    args.repeat, args.overwrite, "fem " + " ".join(argv))
    if _rank() == 0 and info:
        print(convergence.markdown_table_ratios(info["ratios"]))
        print(f"wrote {out}/work_precision.csv, work_precision.png, orders.csv, ratios.csv")
    return 0


def _keys(args) -> int:
    from fem.reports import scene_keys

    text = scene_keys.markdown()
    if args.write:
        Path(args.write).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


def _sweep(args) -> int:
    from fem.reports.sweep import run_sweep

    out = Path(args.out) if args.out else DEFAULT_OUT / Path(args.sweep).stem
    rows = run_sweep(args.sweep, out, args.overwrite)
    if _rank() == 0 and rows:
        keys = [k for k in rows[0] if "." in k]
        print(f"{'case':>4} " + " ".join(f"{k:>14}" for k in keys) + f" {'R_max':>10} {'rel err':>10} "
              f"{'max L1 R':>10} {'solve s':>8}")
        fmt = lambda v, spec: "-" if v is None else format(v, spec)  # noqa: E731
        for r in rows:
            print(f"{r['case']:>4} " + " ".join(f"{str(r[k]):>14}" for k in keys)
                  + f" {fmt(r['R_max'], '10.4g')} {fmt(r['R_max_rel_err'], '10.2e')} "
                  f"{fmt(r['max_rel_l1_R'], '10.2e')} {fmt(r['solve_s'], '8.2f')}")
        print(f"wrote {out}/sweep.csv, sweep.json, sweep.png")
    return 0


def _view(args) -> int:
    from fem.table import view as view2d
    from fem.open_cell.view import render

    if view2d.is_table_run(Path(args.folder)):
        png = view2d.render(Path(args.folder), Path(args.png) if args.png else None,
                            animate=Path(args.animate) if args.animate else None, fps=args.fps)
        print(f"wrote {png}" + (f" and {args.animate}" if args.animate else ""))
        if args.heaps is not None:
            from fem.table.view_heaps import render_heaps

            written = render_heaps(Path(args.folder), Path(args.heaps) if args.heaps else None)
            print(f"wrote {len(written) - 1} heap pictures and {written[-1]}")
        return 0
    if args.heaps is not None:
        from fem.core.errors import SceneError

        raise SceneError("--heaps draws the heap of a 2-D run; this folder holds a 1-D run")

    view = render(Path(args.folder), Path(args.png) if args.png else None, window=args.window,
                  animate=Path(args.animate) if args.animate else None, fps=args.fps)
    print(f"wrote {view.png}" + (f" and {view.animation}" if view.animation else ""))
    return 0
