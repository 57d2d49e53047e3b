"""Checkpoints: the state of a run at an output time (or at an interrupt), to continue it.

`checkpoint.h5` in the output folder holds, in the canonical order of fem.io (cells
sorted by x, so any number of ranks can read it back):

* the nodal values of h̃ and R, the time, the step number and the next Δt;
* the cumulative outflow ∫Q dt (the extra state entry of the explicit scheme, or the
  TS quadrature of the implicit one);
* the per-step records (t, Q0, ∫R dx) and the running figures (R_max, R_min, ...);
* every output frame written so far, so a restarted run rewrites a complete fields.xdmf;
* the rows of the space–time record so far (fem.spacetime), which the restarted run continues;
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
import hashlib
import json
import os
from pathlib import Path

import numpy as np

from .errors import SceneError, on_rank0

NAME = "checkpoint.h5"
# TS types whose steps use earlier steps (BDF's solutions, GL's and generalized-α's extra
# stages or derivative): a checkpoint of the state alone cannot restart them
WITH_HISTORY = ("bdf", "glle", "alpha")
RECORD_LISTS = ("t", "Q0", "dt", "R_integral")
DEVICE_COUNTERS = ("negative_means", "redistributed", "dead_zone_moved", "dead_zone_to_outflow")
RECORD_SCALARS = ("R_max", "t_R_max", "x_R_max", "R_min", "cfl_max", "limited_cells")


def vertices_hash(vertices: np.ndarray) -> str:
    """SHA-256 of the mesh vertices (float64, in order)."""
    return hashlib.sha256(np.ascontiguousarray(vertices, dtype=np.float64).tobytes()).hexdigest()


def scene_key(scene, mesh_hash: str) -> str:
    """What a restart must share with the run it continues: model, cell and scheme, and the mesh
    by the hash of its vertices (the mesh file's path left out)."""
    key = {k: dataclasses.asdict(getattr(scene, k)) for k in ("model", "cell", "mesh", "scheme")}
    key["mesh"].pop("file", None)
    key["mesh_vertices_sha256"] = mesh_hash
    return json.dumps(key, sort_keys=True)


def _value_bytes(v) -> bytes:
    """An attribute's value as bytes that do not depend on the numpy or h5py version (numpy 2
    writes repr(np.float64(1.5)) as 'np.float64(1.5)'): dtype, shape and raw data for numbers."""
    if isinstance(v, str):
        return b"s:" + v.encode()
    if isinstance(v, bytes):
        return b"b:" + v
    a = np.asarray(v)
    if a.dtype.kind in "OUS":
        return b"o:" + repr([str(x) for x in a.ravel()]).encode()
    return f"{a.dtype.str}:{a.shape}:".encode() + np.ascontiguousarray(a).tobytes()


def checksum(h5) -> str:
    """SHA-256 over every dataset (name, dtype, shape, bytes) and every attribute but the checksum,
    in sorted order."""
    digest = hashlib.sha256()

    def attrs(name, obj):
        for k in sorted(obj.attrs):
            if k != "checksum":
                digest.update(f"{name}@{k}=".encode() + _value_bytes(obj.attrs[k]))

    attrs("/", h5)
    names = []
    h5.visit(names.append)
    for name in sorted(names):
        obj = h5[name]
        attrs(name, obj)
        if hasattr(obj, "dtype"):
            data = np.ascontiguousarray(obj[()])
            digest.update(f"{name}:{data.dtype.str}:{data.shape}".encode())
            digest.update(data.tobytes())
    return digest.hexdigest()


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


def atomic_write(path, fill) -> None:
    """Write an HDF5 file through fill(h5), add its checksum, and move it into place atomically:
    a temporary name, fsync, rename, fsync of the folder (rank 0)."""
    import h5py

    tmp = Path(path).with_suffix(".h5.tmp")
    with h5py.File(tmp, "w") as h5:
        fill(h5)
        h5.flush()
        h5.attrs["checksum"] = checksum(h5)
    with open(tmp, "rb+") as fh:                 # on disk before it takes the checkpoint's name
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    directory = os.open(Path(path).parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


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


def verify(h5, path: Path, kind: str | None) -> None:
    """An open checkpoint has its checksum and matches it (else SceneError; KeyError without one),
    and was written by a run of its kind: None for 1-D, "surface" for 2-D."""
    stored = h5.attrs.get("checksum")
    if stored is None:
        raise KeyError("checksum")
    if checksum(h5) != stored:
        raise SceneError(f"checkpoint {str(path)!r} is corrupt: its checksum does not match its "
                         "contents (a torn or damaged file); restart from another checkpoint or from t = 0")
    written = h5.attrs.get("kind")
    if written != kind:
        other = "a 2-D" if written == "surface" else "a 1-D"
        raise SceneError(f"checkpoint {str(path)!r} was written by {other} run; restart it with its scene")


def check_output_times(times, frame_times, t: float) -> None:
    """A restart's output times continue those of its checkpoint (taken at t): the same ones up to
    it, and none before t after them (else SceneError)."""
    done = len(frame_times)
    if len(times) < done:
        raise SceneError(f"the checkpoint holds {done} output times, more than the scene's {len(times)}: "
                         "nothing to continue")
    if not np.allclose(times[:done], frame_times, rtol=1e-14, atol=0.0):
        raise SceneError("the scene's output times up to the checkpoint differ from the run's")
    if done < len(times) and times[done] < t * (1 - 1e-14):
        raise SceneError(f"the scene's output time {times[done]:.6g} lies before the checkpoint "
                         f"(t = {t:.6g}); add no output times before it")


def valid_time(path: Path) -> float | None:
    """The time of a readable checkpoint whose checksum matches, else None."""
    import h5py

    try:
        with h5py.File(path, "r") as h5:
            if h5.attrs.get("checksum") == checksum(h5):
                return float(h5.attrs["t"])
    except (OSError, KeyError, ValueError, TypeError):
        pass
    return None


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
