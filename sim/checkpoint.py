"""Checkpoints: everything needed to continue a run bit for bit.

A checkpoint is a small HDF5 file next to the run's output
(``RUN.h5.checkpoint``) holding the engine's state (:meth:`Engine.get_state`:
a flat dict of arrays and scalars) under ``/engine`` and the run loop's state
(:class:`sim.state.RunState`: phase, step, particle table, steady-flow detector,
committed output counts, results) under ``/run``. It is written to a temporary
file (``RUN.h5.checkpoint.tmp``), flushed to disk and renamed over the previous
one, so a crash at any moment leaves either the old or the new checkpoint, never
a damaged one; a write that fails (disk full) removes the temporary file and
raises :class:`tumblerlab.outputs.OutputWriteError`, leaving the previous
checkpoint as it was.

Format version 3: version 2 (``/run`` with a ``state_version``) plus a SHA-256
digest of the whole content (every dataset's path, type, shape and bytes, every
attribute) in the root attribute ``content_sha256``, computed from the file as
written and checked on resume: a flipped bit anywhere in the stored state is
refused with one line naming the checkpoint file, instead of resuming into a
silently different run. Format 2 (no digest) is still read; a version-1
checkpoint (its loop state a JSON ``loop`` dataset) is refused with a one-line
message.

The engine's arrays are stored compressed (HDF5 gzip with the byte shuffle filter,
:data:`COMPRESSION`), so that a checkpoint can be committed and carried to another
machine (``tumbler sim SCENE -o PART2.h5 --continue-from CHECKPOINT``); compression is
transparent to readers and to the digest, which is taken over the values as read back.
:func:`file_sha256` is the SHA-256 of the file's bytes (what ``sha256sum`` prints), which
a part continued from the checkpoint records in its provenance.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from tumblerlab.errors import TumblerError
from tumblerlab.outputs import write_error

from .state import RunState

__all__ = ["checkpoint_path", "save_checkpoint", "load_checkpoint", "content_digest",
           "file_sha256", "COMPRESSION"]

FORMAT_NAME = "tumblerlab-sim-checkpoint"
FORMAT_VERSION = 3
#: Formats :func:`load_checkpoint` reads (2: without the content digest).
READ_VERSIONS = (2, 3)
#: Root attribute holding the content digest (not itself part of the digest).
DIGEST_ATTR = "content_sha256"
#: HDF5 filters of the engine's arrays (gzip level 4 after the byte shuffle); arrays of
#: fewer than :data:`COMPRESS_MIN_ITEMS` items, and scalars, are stored plain.
COMPRESSION = {"compression": "gzip", "compression_opts": 4, "shuffle": True}
COMPRESS_MIN_ITEMS = 64


def checkpoint_path(output_path) -> Path:
    """The checkpoint file of an output file: ``RUN.h5`` -> ``RUN.h5.checkpoint``."""
    p = Path(output_path)
    return p.with_name(p.name + ".checkpoint")


def save_checkpoint(path, engine_state: dict, run_state: RunState) -> None:
    """Write a checkpoint atomically.

    Parameters
    ----------
    path : str or Path
        Checkpoint file.
    engine_state : dict
        The engine's state: values are numpy arrays, numpy or Python scalars,
        strings, None, or dicts of these.
    run_state : RunState
        The run loop's state.

    Raises
    ------
    OutputWriteError
        If writing fails (disk full, read-only folder): the temporary file is
        removed and the previous checkpoint, if any, is left as it was.
    """
    import h5py

    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT_NAME
            f.attrs["format_version"] = FORMAT_VERSION
            run_state.write(f.create_group("run"))
            g = f.create_group("engine")
            for key, value in engine_state.items():
                _write_value(g, key, value)
            f.flush()
            f.attrs[DIGEST_ATTR] = content_digest(f)
            f.flush()
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        _remove(tmp)
        raise write_error(exc, path, "write the checkpoint") from None
    except BaseException:
        _remove(tmp)
        raise


def content_digest(f) -> str:
    """SHA-256 (hex) of an open HDF5 file's content, as stored.

    Every group and dataset in name order: its path, its attributes (name, type and
    bytes; the root's ``content_sha256`` left out) and, for a dataset, its type, shape
    and bytes. Computed from what h5py reads back, so writing and checking see the
    same representation.

    Parameters
    ----------
    f : h5py.File

    Returns
    -------
    str
    """
    import h5py

    h = hashlib.sha256()

    def feed_attrs(node):
        for name in sorted(node.attrs.keys()):
            if node.name == "/" and name == DIGEST_ATTR:
                continue
            h.update(b"@" + name.encode())
            _feed_value(h, node.attrs[name])

    def visit(name, node):
        h.update(b"\0" + name.encode())
        feed_attrs(node)
        if isinstance(node, h5py.Dataset):
            _feed_value(h, node[()])

    feed_attrs(f)
    names = []
    f.visit(names.append)
    for name in sorted(names):
        visit(name, f[name])
    return h.hexdigest()


def _feed_value(h, value):
    if isinstance(value, bytes):
        h.update(b"b" + value)
    elif isinstance(value, str):
        h.update(b"s" + value.encode())
    else:
        arr = np.ascontiguousarray(value)
        if arr.dtype.kind == "O":      # variable-length strings in an array
            for v in arr.ravel():
                _feed_value(h, v)
            return
        h.update(f"{arr.dtype.str}{arr.shape}".encode())
        h.update(arr.tobytes())


def file_sha256(path) -> str:
    """SHA-256 (hex) of a file's bytes, as ``sha256sum`` prints it."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _remove(path):
    try:
        os.unlink(path)
    except OSError:
        pass


def _write_value(group, key, value):
    if isinstance(value, dict):
        sub = group.create_group(key)
        sub.attrs["kind"] = "dict"
        for k, v in value.items():
            _write_value(sub, k, v)
        return
    if value is None:
        ds = group.create_dataset(key, data=np.zeros(0))
        ds.attrs["kind"] = "none"
    elif isinstance(value, str):
        ds = group.create_dataset(key, data=value)
        ds.attrs["kind"] = "str"
    elif isinstance(value, np.generic):   # before float: np.float64 subclasses float
        ds = group.create_dataset(key, data=np.asarray(value))
        ds.attrs["kind"] = "np_scalar"
    elif isinstance(value, (bool, int, float)):
        ds = group.create_dataset(key, data=np.asarray(value))
        ds.attrs["kind"] = "py_" + type(value).__name__
    else:
        arr = np.asarray(value)
        big = arr.ndim >= 1 and arr.size >= COMPRESS_MIN_ITEMS and arr.dtype.kind in "biuf"
        ds = group.create_dataset(key, data=arr, **(COMPRESSION if big else {}))
        ds.attrs["kind"] = "array"


def _read_value(node):
    import h5py

    kind = node.attrs.get("kind", "array")
    if isinstance(kind, bytes):
        kind = kind.decode()
    if isinstance(node, h5py.Group):
        return {k: _read_value(node[k]) for k in node.keys()}
    if kind == "none":
        return None
    if kind == "str":
        v = node[()]
        return v.decode() if isinstance(v, bytes) else str(v)
    if kind.startswith("py_"):
        v = node[()].item()
        return {"py_bool": bool, "py_int": int, "py_float": float}[kind](v)
    if kind == "np_scalar":
        return node[()]
    return np.ascontiguousarray(node[()])


def load_checkpoint(path):
    """Read a checkpoint written by :func:`save_checkpoint`.

    Returns
    -------
    engine_state : dict
    run_state : RunState

    Raises
    ------
    TumblerError
        If the file is missing, is not a checkpoint, is a checkpoint of an
        older format (one line saying to start the run again), or its content
        does not match its digest (damaged: one line naming the file).
    """
    import h5py

    path = Path(path)
    if not path.exists():
        raise TumblerError(f"{path}: no checkpoint to resume from (run without --resume to "
                           f"start afresh)")
    try:
        with h5py.File(path, "r") as f:
            fmt = f.attrs.get("format")
            fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
            if fmt != FORMAT_NAME:
                raise TumblerError(f"{path}: not a tumblerlab checkpoint (format {fmt!r})")
            version = int(f.attrs.get("format_version", -1))
            if version not in READ_VERSIONS or "run" not in f:
                raise TumblerError(
                    f"{path}: a checkpoint of format {version} (this tumblerlab writes "
                    f"{FORMAT_VERSION}, with a versioned run state); it cannot be resumed: "
                    f"remove it and run the scene again without --resume")
            try:
                state = RunState.read(f["run"], str(path))
                engine = {k: _read_value(f["engine"][k]) for k in f["engine"].keys()}
            except OSError as exc:          # a compressed block that no longer decodes
                raise TumblerError(
                    f"{path}: the checkpoint is damaged (a compressed block does not decode: "
                    f"{' '.join(str(exc).split())}; its content cannot match its SHA-256 "
                    f"checksum); it cannot be resumed: remove it and run the scene again "
                    f"without --resume") from None
            if version >= 3:
                _check_digest(f, path)
    except OSError as exc:
        raise TumblerError(f"{path}: unreadable checkpoint ({exc})") from None
    return engine, state


def _check_digest(f, path):
    stored = f.attrs.get(DIGEST_ATTR)
    stored = stored.decode() if isinstance(stored, bytes) else stored
    if stored is None:
        raise TumblerError(f"{path}: the checkpoint has no content checksum "
                           f"({DIGEST_ATTR}); it cannot be trusted: remove it and run the "
                           f"scene again without --resume")
    if content_digest(f) != stored:
        raise TumblerError(f"{path}: the checkpoint is damaged (its content does not match "
                           f"its SHA-256 checksum); it cannot be resumed: remove it and run "
                           f"the scene again without --resume")
