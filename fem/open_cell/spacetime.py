"""The space–time record of a run (`spacetime.h5`): R and h̃ as cell means, resolved in time.

`fem view` draws R(x, t) from this record, not from the few output frames.  The
record holds about `output.spacetime_rows` rows at the evenly spaced times
t_k = k T/(rows − 1), T the last output time: each row is the state after the
first step that reaches t_k, with its actual t (a step that passes several t_k
gives one row).  A row holds the exact cell mean of the finite-element R and h̃
on every cell; a mesh of more than MAX_COLUMNS cells is averaged over
consecutive cells (length-weighted, so Σ value·Δx is kept) to at most
MAX_COLUMNS columns.

Per step the cost is one comparison; only a sampled step gathers the fields to
rank 0 (collective, as fem.core.output's outputs), which keeps the rows and writes the
file.  The rows so far go into checkpoint.h5, so a restarted run continues the
same record.  This module does not import DOLFINx: `fem view` reads the file
with `read`.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from fem.open_cell.diagnostics import fe_cell_averages

log = logging.getLogger(__name__)

NAME = "spacetime.h5"
MAX_COLUMNS = 2000
FIELDS = ("R", "h_tilde")
TIME_TOLERANCE = 1e-10      # relative to T: a step this close before t_k counts as reaching it
UNITS = {"t": "1/Γ", "x_edges": "d", "R": "d", "h_tilde": "d"}


def column_groups(vertex_x: np.ndarray, max_columns: int = MAX_COLUMNS) -> tuple[np.ndarray, np.ndarray]:
    """(first cell of each column, column edges): consecutive cells, at most max_columns columns."""
    n = len(vertex_x)
    per_column = -(-n // max_columns)
    starts = np.arange(0, n, per_column)
    return starts, np.append(vertex_x[starts, 0], vertex_x[-1, 1])


def coarsen(means: np.ndarray, lengths: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Length-weighted means of consecutive cells (the column's integral over its length)."""
    if len(starts) == len(means):
        return means
    return np.add.reduceat(means * lengths, starts) / np.add.reduceat(lengths, starts)


class Recorder:
    """Samples the state into rows on rank 0; `after_step(t)` is called after every step.

    state() must load the current state into the dolfinx function and return its full
    array (owned and ghost dofs); it is collective, as is every sample.
    """

    def __init__(self, layouts: dict, rows: int, t_final: float, state: Callable[[], np.ndarray]):
        self.layouts, self.state = layouts, state
        self.comm = next(iter(layouts.values())).comm
        self.rows, self.t_final = int(rows), float(t_final)
        self.enabled = self.rows > 0
        # the sampling times t_k, less a round-off margin; `due` is the next one not yet sampled
        self.schedule = np.linspace(0.0, self.t_final, self.rows) - TIME_TOLERANCE * self.t_final
        self.due = self.schedule[0] if self.enabled else np.inf
        self.t: list[float] = []                       # on every rank (it decides the collective samples)
        self.values: dict[str, list] = {n: [] for n in FIELDS}   # float32 rows, rank 0 only
        self.x_edges = None
        if self.comm.rank == 0 and self.enabled:
            lay = layouts["R"]
            vx = lay.vertex_x_all
            self.lengths = vx[:, 1] - vx[:, 0]
            self.starts, self.x_edges = column_groups(vx)
            # ∫φ_j over its cell / |cell| for each node: the exact mean is a weighted sum of nodal values
            self.mean_weights = {n: self._weights(lay.vertex_x_all, lay.node_x_all)
                                 for n, lay in layouts.items()}

    @staticmethod
    def _weights(vertex_x: np.ndarray, node_x: np.ndarray) -> np.ndarray:
        k = node_x.shape[1]
        unit = np.zeros((len(vertex_x), k))
        w = np.empty_like(unit)
        for j in range(k):
            unit[:, j] = 1.0
            w[:, j] = fe_cell_averages(vertex_x, node_x, unit)
            unit[:, j] = 0.0
        return w

    def after_step(self, t: float) -> None:
        """After every step, and once before the first: that gives the row at t = 0 (at a restart,
        a row only if the next sampling time has passed, as after a change of spacing)."""
        if t >= self.due:
            self.sample(t)

    def sample(self, t: float) -> None:
        """Gather both fields and keep their cell means as one row (collective)."""
        full = self.state()
        gathered = {n: lay.gather(full) for n, lay in self.layouts.items()}
        if self.comm.rank == 0:
            for n in FIELDS:
                means = np.einsum("ij,ij->i", gathered[n], self.mean_weights[n])
                self.values[n].append(coarsen(means, self.lengths, self.starts).astype(np.float32))
        self._advance(t)

    def _advance(self, t: float) -> None:
        self.t.append(float(t))
        k = int(np.searchsorted(self.schedule, t, side="right"))
        self.due = self.schedule[k] if k < self.rows else np.inf

    # -- outputs and checkpoints ----------------------------------------------------------
    def arrays(self) -> dict[str, np.ndarray] | None:
        """t, x_edges, R, h_tilde (rank 0; None elsewhere or without rows)."""
        if self.comm.rank != 0 or not self.t:
            return None
        out = {"t": np.asarray(self.t, dtype=np.float64), "x_edges": self.x_edges}
        out.update({n: np.stack(self.values[n]) for n in FIELDS})
        return out

    def checkpoint_attrs(self) -> dict:
        return {"rows": self.rows, "t_final": self.t_final}

    def restore(self, saved: dict | None, attrs: dict, t: float) -> None:
        """Continue from the rows of a checkpoint (read on every rank)."""
        if not self.enabled:
            return
        reason = None
        if saved is None:
            reason = "the checkpoint holds no space–time rows"
        elif self.comm.rank == 0 and not np.array_equal(saved["x_edges"], self.x_edges):
            reason = "the checkpoint's space–time columns differ from this mesh's"
        reason = self.comm.bcast(reason, root=0)
        if reason:
            if self.comm.rank == 0:
                log.warning("%s: %s starts at the restart, t = %.6g", reason, NAME, t)
            return
        for tk in saved["t"]:
            self._advance(tk)
        if self.comm.rank == 0:
            for n in FIELDS:
                self.values[n] = list(np.asarray(saved[n], dtype=np.float32))
            if (int(attrs.get("rows", -1)), float(attrs.get("t_final", np.nan))) != (self.rows, self.t_final):
                log.info("%s: the %d rows up to t = %.6g keep the spacing of the run that wrote the "
                         "checkpoint (%d rows to t = %.6g)", NAME, len(saved["t"]), saved["t"][-1],
                         attrs.get("rows", -1), attrs.get("t_final", np.nan))


def write(path: Path, arrays: dict[str, np.ndarray], attrs: dict) -> None:
    """spacetime.h5: t (rows), x_edges (columns + 1), R and h_tilde (rows × columns), with units."""
    import h5py

    with h5py.File(path, "w") as h5:
        h5.attrs.update({"description": "cell means of R and h_tilde (rows: times, columns: x intervals)",
                         "length_unit": "d", "time_unit": "1/Γ", **attrs})
        for name, value in arrays.items():
            h5[name] = value
            h5[name].attrs["units"] = UNITS[name]


@dataclass
class SpaceTime:
    """A space–time record read back: rows of cell means over columns [x_edges[i], x_edges[i+1]]."""

    t: np.ndarray
    x_edges: np.ndarray
    R: np.ndarray
    h_tilde: np.ndarray
    attrs: dict = field(default_factory=dict)

    def __post_init__(self):
        rows, cols = len(self.t), len(self.x_edges) - 1
        for name in FIELDS:
            if getattr(self, name).shape != (rows, cols):
                raise ValueError(f"{name} has shape {getattr(self, name).shape}, expected {(rows, cols)}")
        if rows == 0 or cols < 1:
            raise ValueError("the record is empty")

    def integrals(self) -> np.ndarray:
        """(rows, 2): Σ value·Δx of R and h̃ per row (float64 sums of the stored values)."""
        dx = np.diff(self.x_edges)
        return np.stack([self.R.astype(np.float64) @ dx, self.h_tilde.astype(np.float64) @ dx], axis=1)


def read(folder: Path) -> SpaceTime:
    """FOLDER/spacetime.h5; FileNotFoundError if absent, OSError/KeyError/ValueError if unreadable."""
    import h5py

    path = Path(folder) / NAME
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist")
    with h5py.File(path, "r") as h5:
        return SpaceTime(np.asarray(h5["t"], dtype=np.float64), np.asarray(h5["x_edges"], dtype=np.float64),
                         np.asarray(h5["R"]), np.asarray(h5["h_tilde"]), dict(h5.attrs))
