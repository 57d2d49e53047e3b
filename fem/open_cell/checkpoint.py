"""Checkpoints: the state of a run at an output time (or at an interrupt), to continue it.

`checkpoint.h5` in the output folder holds, in the canonical order of fem.core.output (cells
sorted by x, so any number of ranks can read it back):

* the nodal values of h̃ and R, the time, the step number and the next Δt;
* the cumulative outflow ∫Q dt (the extra state entry of the explicit scheme, or the
  TS quadrature of the implicit one);
* the per-step records (t, Q0, ∫R dx) and the running figures (R_max, R_min, ...);
* every output frame written so far, so a restarted run rewrites a complete fields.xdmf;
* the rows of the space–time record so far (fem.open_cell.spacetime), which the restarted run continues;
* the scene's physics, mesh and scheme, which a restart must match: the mesh by a hash of
  its vertices (a mesh file is matched by what it holds, not by its path);
* a SHA-256 checksum of all of the above (every dataset and attribute), so that a torn or
  bit-flipped file is refused with one line instead of restarting from a wrong state.

The file is written beside its place under a temporary name, flushed to disk (fsync) and
renamed into place: a run killed during the write leaves the previous checkpoint whole.

`fem run SCENE --restart DIR` continues from DIR/checkpoint.h5 to the scene's last
output time; the result equals an uninterrupted run to round-off.  A checkpoint that holds
every output time (a run killed while it wrote its last outputs) writes them again.  Methods with a history
(`WITH_HISTORY`: bdf, glle, alpha) are refused a restart, rather than restarted at a lower order.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from fem.core.checkpoint_file import (  # noqa: F401  (NAME, valid_time: the checkpoint's API)
    NAME,
    atomic_write,
    check_output_times,
    checksum,
    valid_time,
    verify,
    vertices_hash,
)
from fem.core.errors import SceneError, on_rank0

# TS types whose steps use earlier steps (BDF's solutions, GL's and generalized-α's extra
# stages or derivative): a checkpoint of the state alone cannot restart them
WITH_HISTORY = ("bdf", "glle", "alpha")
RECORD_LISTS = ("t", "Q0", "dt", "R_integral")
DEVICE_COUNTERS = ("negative_means", "redistributed", "dead_zone_moved", "dead_zone_to_outflow")
RECORD_SCALARS = ("R_max", "t_R_max", "x_R_max", "R_min", "cfl_max", "limited_cells")


def scene_key(scene, mesh_hash: str) -> str:
    """What a restart must share with the run it continues: model, cell and scheme, and the mesh
    by the hash of its vertices (the mesh file's path left out)."""
    key = {k: dataclasses.asdict(getattr(scene, k)) for k in ("model", "cell", "mesh", "scheme")}
    key["mesh"].pop("file", None)
    key["mesh_vertices_sha256"] = mesh_hash
    return json.dumps(key, sort_keys=True)


def save(path: Path, scene, stepper, layouts, result, t: float, complete_frames: int) -> None:
    """Write the checkpoint (collective; rank 0 writes, atomically)."""
    disc = stepper.disc
    stepper.state()
    fields = {n: lay.gather(disc.u.x.array) for n, lay in layouts.items()}
    outflow = stepper.outflow_integral()
    extra = stepper.device_counters()
    mesh_hash = layouts["R"].vertices_hash() if disc.mesh.comm.rank == 0 else None
    on_rank0(disc.mesh.comm, str(path), _write, Path(path), scene, stepper, fields, outflow, extra, result,
             t, complete_frames, mesh_hash)


def _write(path, scene, stepper, fields, outflow, extra, result, t, complete_frames, mesh_hash) -> None:
    def fill(h5):
        h5.attrs.update(t=t, step=stepper.steps, dt_cfl=stepper.dt_cfl, outflow=outflow,
                        scene=scene_key(scene, mesh_hash), frames=complete_frames, **extra)
        for n, v in fields.items():
            h5[f"state/{n}"] = v
        for k in RECORD_LISTS:
            h5[f"record/{k}"] = np.asarray(getattr(stepper.record, k), dtype=float)
        for k in RECORD_SCALARS:
            h5["record"].attrs[k] = getattr(stepper.record, k)
        h5["frames/times"] = np.asarray(result.times[:complete_frames], dtype=float)
        for n, frames in result.frames.items():
            for k, f in enumerate(frames[:complete_frames]):
                h5[f"frames/{n}/{k}"] = f
        rows = result.spacetime.arrays() if result.spacetime is not None else None
        if rows is not None:
            for k, v in rows.items():
                h5[f"spacetime/{k}"] = v
            h5["spacetime"].attrs.update(result.spacetime.checkpoint_attrs())
    atomic_write(path, fill)


def _check_spacetime(rows: dict) -> None:
    """The space–time rows of a checkpoint are complete and consistent (else KeyError), so that
    every rank takes the same path when it restores them."""
    for key in ("t", "x_edges", "R", "h_tilde"):
        if key not in rows:
            raise KeyError(f"spacetime/{key}")
    t, edges = rows["t"], rows["x_edges"]
    if t.ndim != 1 or edges.ndim != 1 or len(edges) < 2:
        raise KeyError("spacetime/t or spacetime/x_edges has the wrong shape")
    for key in ("R", "h_tilde"):
        if rows[key].shape != (len(t), len(edges) - 1):
            raise KeyError(f"spacetime/{key} has shape {rows[key].shape}, not {(len(t), len(edges) - 1)}")


class Checkpoint:
    """A checkpoint read back on every rank."""

    def __init__(self, folder: Path, scene, mesh_hash: str | None = None):
        import h5py

        path = Path(folder) / NAME
        if not path.is_file():
            raise SceneError(f"no checkpoint to restart from: {str(path)!r} does not exist")
        try:
            with h5py.File(path, "r") as h5:
                verify(h5, path, kind=None)
                self.attrs = dict(h5.attrs)
                self.state = {n: np.asarray(h5[f"state/{n}"]) for n in h5["state"]}
                self.record = {k: list(np.asarray(h5[f"record/{k}"])) for k in RECORD_LISTS}
                self.record_scalars = {k: h5["record"].attrs[k] for k in RECORD_SCALARS}
                self.frame_times = list(np.asarray(h5["frames/times"]))
                self.frames = {n: [np.asarray(h5[f"frames/{n}/{k}"]) for k in range(len(self.frame_times))]
                               for n in self.state}
                self.spacetime, self.spacetime_attrs = None, {}
                if "spacetime" in h5:
                    self.spacetime = {k: np.asarray(h5[f"spacetime/{k}"]) for k in h5["spacetime"]}
                    self.spacetime_attrs = dict(h5["spacetime"].attrs)
                    _check_spacetime(self.spacetime)
            for key in ("scene", "t", "step", "dt_cfl", "outflow"):
                if key not in self.attrs:
                    raise KeyError(key)
        except SceneError:
            raise
        except (OSError, KeyError, ValueError, TypeError) as exc:
            raise SceneError(f"checkpoint {str(path)!r} is unreadable ({exc})") from None
        self.path = path
        self.t = float(self.attrs["t"])
        self.frame_times = list(self.frame_times)
        if mesh_hash is not None:
            self.check_scene(scene, mesh_hash)

    def check_scene(self, scene, mesh_hash: str) -> None:
        """The scene (and the mesh it builds) is the one that wrote the checkpoint."""
        path = self.path
        if self.attrs["scene"] != scene_key(scene, mesh_hash):
            raise SceneError(f"checkpoint {str(path)!r} was written by a different model, cell, mesh or "
                             "scheme; restart with the scene that wrote it")
        self.t = float(self.attrs["t"])
        check_output_times(scene.output_times(), self.frame_times, self.t)

    def restore(self, stepper, layouts, result) -> None:
        """Put the state, time, Δt, outflow and records back into a fresh stepper, and the
        space–time rows into result.spacetime (collective)."""
        disc = stepper.disc
        for n, lay in layouts.items():
            lay.scatter(self.state[n], disc.u.x.array)
        stepper.resume(self.t, int(self.attrs["step"]), float(self.attrs["dt_cfl"]), float(self.attrs["outflow"]),
                       self.record, self.record_scalars,
                       {k: self.attrs[k] for k in DEVICE_COUNTERS if k in self.attrs})
        for n in result.frames:
            result.frames[n] = list(self.frames[n]) if disc.mesh.comm.rank == 0 else []
        if result.spacetime is not None:
            result.spacetime.restore(self.spacetime, self.spacetime_attrs, self.t)
