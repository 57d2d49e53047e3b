"""The checkpoint file of either dimension: `checkpoint.h5`, its SHA-256 checksum over every dataset and
attribute, its atomic write (temporary name, fsync, rename) and the checks a restart makes of it.
What a checkpoint holds is the wing's (fem.open_cell.checkpoint, fem.table.checkpoint)."""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from fem.core.errors import SceneError

NAME = "checkpoint.h5"


def vertices_hash(vertices: np.ndarray) -> str:
    """SHA-256 of the mesh vertices (float64, in order)."""
    return hashlib.sha256(np.ascontiguousarray(vertices, dtype=np.float64).tobytes()).hexdigest()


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
