"""What every benchmark starts with (`from prologue import ...`, first): the checkout's root on the
import path, so that a benchmark measures the checkout's fem; the environment of an `mpirun` as root;
and the argument parser, whose --out defaults to results/<name>."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def mpi_env() -> dict:
    """The environment of an `mpirun` started by a benchmark (root is allowed)."""
    return dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")


def parser(doc: str, name: str) -> argparse.ArgumentParser:
    """The parser of a benchmark: its docstring's first line, and --out (default results/<name>)."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results" / name)
    return ap
