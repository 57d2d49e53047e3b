"""The long fuzz run: 5000 generated scenes and command lines through `fem run` (tests/helpers/fuzzing.py).

    .venv/bin/python demos/fuzz_report.py [--out results/fuzz] [--examples 5000] [--seed 0]

Each example runs in-process in its own folder (removed after it is judged) and either
completes or exits 2 with one `fem: error:` line; anything else is a finding (a traceback,
another exit status, a hang, a NaN, a write outside --out).  Writes examples.csv (one row per
example: the outcome and the first words of the error), findings.json (each finding with its
command line, scene and stderr), fuzz.json (the counts) and fuzz.png.  About 10 minutes.
"""
from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE.parent / "tests" / "helpers"))

import fuzzing  # noqa: E402
from hypothesis import HealthCheck, Phase, given, seed, settings  # noqa: E402

from fem.core.output import pyplot, write_json, write_table  # noqa: E402


def _kind(outcome) -> str:
    if not outcome.ok:
        return "finding"
    if outcome.code == 0:
        return "completed"
    line = next(ln for ln in outcome.stderr.splitlines() if ln.startswith("fem: error:"))
    words = ["<path>" if "/" in w else w for w in line[len("fem: error:"):].split()]
    return "refused: " + " ".join(words[:4])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/fuzz")
    ap.add_argument("--examples", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, findings = [], []
    t0 = time.perf_counter()

    @seed(args.seed)
    @settings(max_examples=args.examples, database=None, deadline=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(fuzzing.examples())
    def each(ex):
        o = fuzzing.run_in_temporary_folder(ex)
        kind = _kind(o)
        rows.append({"example": len(rows), "exit": o.code, "outcome": kind, "why": o.why[:200]})
        if not o.ok:
            findings.append({"why": o.why, "argv": o.argv, "scene": o.scene, "stderr": o.stderr[-4000:]})
        if len(rows) % 250 == 0:
            print(f"{len(rows)} examples, {len(findings)} findings, {time.perf_counter() - t0:.0f} s", flush=True)

    each()
    counts = collections.Counter(r["outcome"] for r in rows)
    summary = {"examples": len(rows), "findings": len(findings), "completed": counts["completed"],
               "refused": sum(v for k, v in counts.items() if k.startswith("refused")),
               "seed": args.seed, "wall_s": time.perf_counter() - t0, "outcomes": dict(counts.most_common())}
    write_table(out, "examples", rows)
    write_json(out / "findings.json", findings)
    write_json(out / "fuzz.json", summary)
    plt = pyplot()
    top = counts.most_common(25)
    fig, ax = plt.subplots(figsize=(10, 0.3 * len(top) + 1.5))
    ax.barh(range(len(top)), [v for _, v in top],
            color=["tab:red" if k == "finding" else "tab:green" if k == "completed" else "tab:gray" for k, _ in top])
    ax.set_yticks(range(len(top)), [k for k, _ in top], fontsize=8)
    ax.invert_yaxis()
    ax.set_xscale("log")
    ax.set_title(f"{len(rows)} fuzzed runs: completed (green), refused with one line (gray), findings (red): "
                 f"{len(findings)}", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "fuzz.png", dpi=100)
    print(f"{len(rows)} examples: {summary['completed']} completed, {summary['refused']} refused with one line, "
          f"{len(findings)} findings; wrote {out}/examples.csv, findings.json, fuzz.json, fuzz.png")


if __name__ == "__main__":
    main()
