"""Outputs of a run: gathered fields, XDMF written faithfully, CSV, JSON, and safe folders.

DOLFINx 0.5.2's XDMF writer averages a DG field to the mesh vertices.  Here
every field is gathered to rank 0 as a *canonical piecewise polynomial* (cells
sorted by position, nodes sorted inside each cell) and written as a P1 field on
a discontinuous output mesh: each cell of degree p becomes p sub-cells with
their own vertices, so jumps between cells survive and the written values are
the finite-element nodal values exactly.  The same file results on any number
of ranks.

DOLFINx (fem.core.compat) is imported only where it is used, so `fem view` can use `pyplot`
without loading it.
"""
from __future__ import annotations

import csv
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from fem.core.errors import on_rank0  # noqa: F401  (re-exported: io.on_rank0)


class CanonicalLayout:
    """How to turn one field of a distributed state into sorted cells on rank 0."""

    def __init__(self, disc, field_index: int):
        from fem.core import compat

        V, to_W = disc.sub[field_index]
        cd = compat.cell_dofs(V, disc.ncells)
        xd = compat.dof_x(V)[cd]
        order = np.argsort(xd, axis=1)
        self.cell_W = to_W[np.take_along_axis(cd, order, axis=1)]     # (ncells, k) W dofs, by x
        self.node_x = np.take_along_axis(xd, order, axis=1)
        self.vertex_x = compat.cell_vertex_x(disc.mesh, disc.ncells)
        self.comm = disc.mesh.comm
        self.degree = disc.scheme.degree
        g = self.comm.gather((self.vertex_x, self.node_x), root=0)
        left = None
        if self.comm.rank == 0:
            vx = np.concatenate([a for a, _ in g])
            nx = np.concatenate([b for _, b in g])
            self.sort = np.argsort(vx[:, 0])
            self.vertex_x_all, self.node_x_all = vx[self.sort], nx[self.sort]
            left = self.vertex_x_all[:, 0]
        # where each owned cell sits in the canonical order (to read canonical data back)
        left = self.comm.bcast(left, root=0)
        self.canonical_index = np.searchsorted(left, self.vertex_x[:, 0])

    def vertices_hash(self) -> str:
        """The checkpoint's hash of the mesh: its sorted vertices (rank 0)."""
        from fem.core.checkpoint_file import vertices_hash

        return vertices_hash(np.concatenate([self.vertex_x_all[:, 0], self.vertex_x_all[-1:, 1]]))

    def gather(self, full_array: np.ndarray) -> np.ndarray | None:
        """(ncells_global, k) nodal values sorted by x on rank 0; None elsewhere."""
        g = self.comm.gather(full_array[self.cell_W], root=0)
        if self.comm.rank != 0:
            return None
        return np.concatenate(g)[self.sort]

    def scatter(self, canonical: np.ndarray, full_array: np.ndarray) -> None:
        """The inverse of gather: write canonical (ncells_global, k) values into this rank's dofs."""
        full_array[self.cell_W] = canonical[self.canonical_index]

    def output_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """Vertices (2 per sub-cell) and cells of the discontinuous output mesh."""
        sub = self._subcell_ends(self.vertex_x_all, self.node_x_all)
        x = sub.reshape(-1)
        cells = np.arange(len(x)).reshape(-1, 2)
        return x, cells

    def output_values(self, nodal: np.ndarray) -> np.ndarray:
        return self._subcell_ends(None, nodal).reshape(-1)

    def _subcell_ends(self, vertex_x, nodal) -> np.ndarray:
        if self.degree == 0:
            if vertex_x is not None:
                return vertex_x
            return np.repeat(nodal, 2, axis=1)
        return np.stack([nodal[:, :-1], nodal[:, 1:]], axis=2).reshape(nodal.shape[0], -1)


class FieldWriter:
    """fields.xdmf (+ .h5): a time series of `R` and `h_tilde`, written by rank 0."""

    def __init__(self, path: Path, layouts: dict[str, CanonicalLayout]):
        self.layouts = layouts
        self.comm = next(iter(layouts.values())).comm
        self.xdmf = None
        on_rank0(self.comm, str(path), self._open, path)

    def _open(self, path: Path) -> None:
        from fem.core import compat

        x, cells = next(iter(self.layouts.values())).output_mesh()
        self.xdmf = compat.SerialXDMF(str(path), x, cells)

    def write(self, gathered: dict[str, np.ndarray | None], t: float) -> None:
        on_rank0(self.comm, "fields.xdmf", self._write, gathered, t)

    def _write(self, gathered, t) -> None:
        for name, nodal in gathered.items():
            self.xdmf.write(name, self.layouts[name].output_values(nodal), t)

    def close(self) -> None:
        if self.xdmf is not None:
            self.xdmf.close()
            self.xdmf = None


def write_table(out: Path, stem: str, rows: list[dict], json_data=None) -> None:
    """A report's numbers: out/stem.csv (one row per dict) and out/stem.json (rows, or json_data)."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / f"{stem}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    write_json(out / f"{stem}.json", rows if json_data is None else json_data)


def pyplot():
    """matplotlib's pyplot on the off-screen Agg backend (reports run without a display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_outflow_csv(path: Path, t, q) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "Q0"])
        for a, b in zip(t, q):
            w.writerow([repr(float(a)), repr(float(b))])


def _finite(obj):
    """NaN and ±inf become null: summary.json stays strict JSON."""
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def write_json(path: Path, data) -> None:
    path.write_text(json.dumps(_finite(data), indent=2, sort_keys=False, allow_nan=False) + "\n")


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux renameat2 with RENAME_EXCHANGE); False if not supported."""
    import ctypes
    import errno

    libc = ctypes.CDLL(None, use_errno=True)
    if not hasattr(libc, "renameat2"):
        return False
    at_fdcwd, rename_exchange = -100, 2
    if libc.renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


class OutputFolder:
    """Writes into a temporary folder beside `target`; renames it into place on success.

    An existing target is refused unless overwrite=True, and even then it is only
    replaced once the new run has finished: a failed run loses nothing.
    Only rank 0 touches the file system; the path is broadcast.

    **One run per target.**  Rank 0 holds an exclusive lock (`flock`) on `.NAME.lock` beside
    the target for the folder's life; the kernel drops it when the process dies, even by
    kill -9 (the file then stays, unlocked, and the next run takes it).  A second run on
    the same target gets a clear error.
    **The swap.**  A finished folder replaces the target in one atomic exchange of the two
    names, so the target always holds complete results, old or new.
    **Stale folders.**  With the lock held, any `.NAME.tmp-*` beside the target was left by a
    run that died (and a `.NAME.old-*`, by one that died just after its swap: removed).  One with a valid checkpoint is kept, and the run says in one line how to
    continue it; one without is removed, and the run says that too.
    """

    def __init__(self, target: Path, comm, overwrite: bool = False, restarting: Path | None = None):
        from fem.core.errors import SceneError

        self.target, self.comm, self.overwrite = Path(target), comm, overwrite
        self.restarting = Path(restarting).resolve() if restarting is not None else None
        self.lock = None
        self.stale: list[Path] = []                 # stale folders with a valid checkpoint (rank 0)
        err, tmp = None, None
        if comm.rank == 0:
            try:
                if self.target.exists() and not overwrite:
                    err = f"output folder {str(self.target)!r} exists; pass --overwrite to replace it"
                else:
                    self.target.parent.mkdir(parents=True, exist_ok=True)
                    err = self._lock()
                    if err is None:
                        self._stale_folders()
                        tmp = tempfile.mkdtemp(prefix=f".{self.target.name}.tmp-", dir=self.target.parent)
            except OSError as exc:
                err = f"cannot create the output folder beside {str(self.target)!r}: {exc.strerror or exc}"
            if err:
                self._unlock()
        err, tmp = comm.bcast((err, tmp), root=0)
        if err:
            raise SceneError(err)
        self.path = Path(tmp)
        self.committed = False

    def _lock(self) -> str | None:
        """Take the target's lock (rank 0); an error message if another live run holds it.  The lock
        file is removed on release; a lock taken on a file that was removed meanwhile is retried."""
        import fcntl

        path = self.target.parent / f".{self.target.name}.lock"
        while True:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 64).decode(errors="replace").strip() or "?"
                os.close(fd)
                return (f"another run (pid {holder}) is writing to {str(self.target)!r}; wait for it to "
                        "finish, or choose another --out")
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)                             # the holder removed it as we opened it: again
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.lock, self.lock_path = fd, path
        return None

    def _unlock(self) -> None:
        if self.lock is not None:
            try:
                os.unlink(self.lock_path)            # first remove, then release (see _lock)
            except FileNotFoundError:
                pass
            os.close(self.lock)                      # closing the file drops the flock
            self.lock = None

    def _stale_folders(self) -> None:
        """Report (and keep) or remove what dead runs left beside the target (rank 0, lock held)."""
        import logging

        from fem.core.checkpoint_file import NAME, valid_time

        log = logging.getLogger(__name__)
        for old in sorted(self.target.parent.glob(f".{self.target.name}.old-*")):
            shutil.rmtree(old, ignore_errors=True)
            log.warning("removed %s: the results that a finished run on %s replaced", old, self.target)
        for old in sorted(self.target.parent.glob(f".{self.target.name}.tmp-*")):
            if old.resolve() == self.restarting:     # the folder this run continues
                self.stale.append(old)
                continue
            t = valid_time(old / NAME)
            if t is None:
                shutil.rmtree(old, ignore_errors=True)
                log.warning("removed %s, left by a run on %s that died, without a valid checkpoint", old, self.target)
            else:
                self.stale.append(old)
                log.warning("a run on %s died and left a valid checkpoint at t = %.6g in %s: continue it with "
                            "--restart %s (same scene and --out)", self.target, t, old, old)

    def target_exists(self) -> bool:
        return self.comm.bcast(self.target.exists() if self.comm.rank == 0 else None, root=0)

    def commit(self, target: Path | None = None) -> Path:
        """Rename the finished folder to target (default: the requested one), replacing it."""
        target = Path(target or self.target)
        if self.comm.rank == 0:
            if target.exists():
                # swap the two folders in one step (renameat2 RENAME_EXCHANGE): at every moment
                # the target holds either the old results or the new ones
                old = target.with_name(f".{target.name}.old-{os.getpid()}")
                if _exchange(self.path, target):
                    self.path.rename(old)
                else:                                # a file system without the exchange
                    target.rename(old)
                    self.path.rename(target)
                shutil.rmtree(old)
            else:
                self.path.rename(target)
            self._unlock()
        self.comm.barrier()
        self.committed = True
        return target

    def drop_stale(self, folder: Path) -> None:
        """After a run restarted from a stale folder of this target has committed: remove it."""
        if self.comm.rank == 0 and any(Path(folder).resolve() == s.resolve() for s in self.stale):
            shutil.rmtree(folder, ignore_errors=True)

    def discard(self) -> None:
        if self.comm.rank == 0:
            shutil.rmtree(self.path, ignore_errors=True)
            self._unlock()
        self.comm.barrier()
