"""Checkpoints of 2-D runs: the state at an output time (or at an interrupt), to continue it.

`checkpoint.h5` in the output folder of a 2-D run holds, in the partition-independent order of
fem.table.run.CanonicalTable (so a run on any number of ranks can continue it):

* h at the vertices, R on the triangles (one value, or three for DG-P1, each at its vertex in
  the canonical order), the cumulative outflow of each open side, the time and the step number;
* the initial mass, the smallest R so far, and the outflow after every step (outflow.csv);
* every output frame so far, so that a restarted run writes a complete fields.xdmf;
* the scene's model, table, heap and scheme, and a hash of the table's mesh, which a restart
  must match;
* a SHA-256 checksum of all of it, and the same atomic write as the 1-D checkpoint
  (fem.core.checkpoint_file.atomic_write): a run killed while it writes leaves the previous one whole.

The stepper (SSP Runge–Kutta, Δt from the state) has no other memory, so a restarted run takes
the same steps as an uninterrupted one, and ends with the same fields to the last bit.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from fem.core.checkpoint_file import NAME, atomic_write, check_output_times, verify
from fem.core.errors import SceneError, on_rank0

KIND = "surface"


def mesh_hash(table) -> str | None:
    """SHA-256 of the canonical geometry and topology (rank 0; None elsewhere)."""
    if table.comm.rank != 0:
        return None
    digest = hashlib.sha256(np.ascontiguousarray(table.geometry, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(table.topology, dtype=np.int64).tobytes())
    return digest.hexdigest()


def scene_key(sc, table_hash: str) -> str:
    """What a restart must share with the run it continues: the model, θ_n, the table (a mesh file
    by what it holds, not by its path), the heap, the scheme and a steady solve's [steady]."""
    key = {k: dataclasses.asdict(getattr(sc, k)) for k in ("model", "table", "heap", "scheme")}
    if sc.steady is not None:                    # a steady solve's pseudo-time is not a run's time
        key["steady"] = dataclasses.asdict(sc.steady)
    key["table"].pop("file", None)
    key["theta_n"] = sc.theta_n
    key["mesh_sha256"] = table_hash
    return json.dumps(key, sort_keys=True, default=str)


def save(path: Path, sc, stepper, table, result, t: float, done: int, mass0: float) -> None:
    """Write the checkpoint of a 2-D run at time t after `done` output frames (collective)."""
    surf = stepper.surf
    h, R, _ = stepper.state
    state = {"h": table.vertices(h), "R": table.cell_rows(R[surf.cells_R])}
    moved = stepper.comm.allreduce(stepper.drained_moved)
    if stepper.drained is not None:              # the drained set's history (fem.table.drained)
        state["drain_time"] = table.vertices(stepper.drained.T)
        state["drained"] = table.vertices(stepper.drained.drained.astype(float))
    frames = {"h": [table.vertices(f) for f in result.frames["h"][:done]],
              "R": [table.cell_rows(f[surf.cells_R]) for f in result.frames["R"][:done]]}
    outflow = stepper.outflow()
    key = scene_key(sc, stepper.comm.bcast(mesh_hash(table), root=0))
    attrs = dict(kind=KIND, t=float(t), step=stepper.steps, mass0=float(mass0), min_R=float(stepper.min_R),
                 frames=int(done), scene=key, stage_evaluations=int(stepper.stage_evaluations),
                 drained_moved=float(moved))
    if stepper.local is not None:                # a steady solve's settling streak (fem.table.steady)
        attrs["steady_held"] = int(stepper.local.held)

    def fill(h5):
        h5.attrs.update(attrs)
        for name, values in state.items():
            h5[f"state/{name}"] = values
        h5["state/outflow"] = np.asarray(outflow, dtype=float)
        h5["record/t"] = np.asarray(result.outflow_t, dtype=float)
        h5["record/q"] = np.asarray(result.outflow_q, dtype=float).reshape(len(result.outflow_t), len(outflow))
        h5["frames/times"] = np.asarray(result.times[:done], dtype=float)
        for name, values in frames.items():
            for k, f in enumerate(values):
                h5[f"frames/{name}/{k}"] = f

    on_rank0(stepper.comm, str(path), atomic_write, Path(path), fill)


class TableCheckpoint:
    """A 2-D checkpoint, read on rank 0 and checked on every rank."""

    def __init__(self, folder: Path, comm):
        self.path = Path(folder) / NAME
        self.comm = comm
        err, data = None, None
        if comm.rank == 0:
            try:
                data = self._read()
            except SceneError as exc:
                err = str(exc)
        err = comm.bcast(err, root=0)
        if err:
            raise SceneError(err)
        self.data = data                             # rank 0 only
        self.attrs = comm.bcast(data["attrs"] if data else None, root=0)
        self.t = float(self.attrs["t"])
        self.frame_times = [float(x) for x in self.attrs["frame_times"]]

    def _read(self) -> dict:
        import h5py

        path = self.path
        if not path.is_file():
            raise SceneError(f"no checkpoint to restart from: {str(path)!r} does not exist")
        try:
            with h5py.File(path, "r") as h5:
                verify(h5, path, kind=KIND)
                attrs = {k: h5.attrs[k] for k in ("t", "step", "mass0", "min_R", "frames", "scene",
                                                      "stage_evaluations", "drained_moved")}
                attrs["steady_held"] = int(h5.attrs.get("steady_held", 0))
                times = np.asarray(h5["frames/times"], dtype=float)
                attrs["frame_times"] = list(times)
                return {"attrs": attrs,
                        "h": np.asarray(h5["state/h"]), "R": np.asarray(h5["state/R"]),
                        "drained": {k: np.asarray(h5[f"state/{k}"]) for k in ("drain_time", "drained")
                                    if f"state/{k}" in h5},
                        "outflow": np.asarray(h5["state/outflow"]),
                        "record_t": np.asarray(h5["record/t"]), "record_q": np.asarray(h5["record/q"]),
                        "frames_h": [np.asarray(h5[f"frames/h/{k}"]) for k in range(len(times))],
                        "frames_R": [np.asarray(h5[f"frames/R/{k}"]) for k in range(len(times))]}
        except SceneError:
            raise
        except (OSError, KeyError, ValueError, TypeError) as exc:
            raise SceneError(f"checkpoint {str(path)!r} is unreadable ({exc})") from None

    def check_scene(self, sc, table, times: list) -> None:
        """The scene, and the mesh it builds, are those that wrote the checkpoint; its output times
        up to the checkpoint are the run's (collective)."""
        key = scene_key(sc, self.comm.bcast(mesh_hash(table), root=0))
        if self.attrs["scene"] != key:
            raise SceneError(f"checkpoint {str(self.path)!r} was written by a different model, table, mesh, heap "
                             "or scheme; restart with the scene that wrote it")
        check_output_times(times, self.frame_times, self.t)

    def restore(self, stepper, table, result) -> int:
        """Put the state, time, step count, outflow, records and frames back (collective); the number
        of output frames already done."""
        surf, d = stepper.surf, self.data
        h = table.scatter_vertices(d["h"] if d else None)
        R = np.zeros(surf.nR)
        R[surf.cells_R] = table.scatter_cell_rows(d["R"] if d else None)
        if stepper.drained is not None:           # first: the drained vertices are frozen in the rates below
            if self.comm.bcast(bool(d) and len(d["drained"]) != 2, root=0):
                raise SceneError(f"checkpoint {str(self.path)!r} holds no drained set; restart with the scene "
                                 "that wrote it")
            T = table.scatter_vertices(d["drained"]["drain_time"] if d else None)
            flags = table.scatter_vertices(d["drained"]["drained"] if d else None)
            stepper.drained.restore(T, flags)
            stepper.drained_moved = float(self.attrs["drained_moved"]) if self.comm.rank == 0 else 0.0
        stepper.resume(h, R, d["outflow"] if d else None, self.t, int(self.attrs["step"]),
                       float(self.attrs["min_R"]))
        stepper.stage_evaluations = int(self.attrs["stage_evaluations"])
        if stepper.local is not None:             # a steady solve: its streak, and whether it had settled
            stepper.local.held = int(self.attrs["steady_held"])
            stepper.settled = len(self.frame_times) > 0
        result.frames["h"] = [table.scatter_vertices(d["frames_h"][k] if d else None)
                              for k in range(len(self.frame_times))]
        result.frames["R"] = []
        for k in range(len(self.frame_times)):
            Rk = np.zeros(surf.nR)
            Rk[surf.cells_R] = table.scatter_cell_rows(d["frames_R"][k] if d else None)
            result.frames["R"].append(Rk)
        result.outflow_t = [float(x) for x in self.comm.bcast(d["record_t"] if d else None, root=0)]
        result.outflow_q = ([np.array(q) for q in d["record_q"]] if d else
                            [np.zeros(0) for _ in result.outflow_t])
        return len(self.frame_times)

    @property
    def mass0(self) -> float:
        return float(self.attrs["mass0"])
