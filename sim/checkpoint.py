"""Checkpoints: everything needed to continue a run bit for bit.

A checkpoint is a small HDF5 file next to the run's output
(``RUN.h5.checkpoint``) holding the engine's state (:meth:`Engine.get_state`:
a flat dict of arrays and scalars) under ``/engine`` and the driver's own
state (phase, schedule, steady-flow detector, committed output counts) as
JSON in the ``loop`` dataset. It is written to a temporary file, flushed to
disk and renamed over the previous one, so a crash at any moment leaves
either the old or the new checkpoint, never a damaged one.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from tumblerlab.errors import TumblerError

__all__ = ["checkpoint_path", "save_checkpoint", "load_checkpoint"]

FORMAT_NAME = "tumblerlab-sim-checkpoint"
FORMAT_VERSION = 1


def checkpoint_path(output_path) -> Path:
    """The checkpoint file of an output file: ``RUN.h5`` -> ``RUN.h5.checkpoint``."""
    p = Path(output_path)
    return p.with_name(p.name + ".checkpoint")


def save_checkpoint(path, engine_state: dict, loop_state: dict) -> None:
    """Write a checkpoint atomically.

    Parameters
    ----------
    path : str or Path
        Checkpoint file.
    engine_state : dict
        The engine's state: values are numpy arrays, numpy or Python scalars,
        strings, or None.
    loop_state : dict
        JSON-serialisable driver state (floats round-trip exactly).
    """
    import h5py

    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = FORMAT_NAME
        f.attrs["format_version"] = FORMAT_VERSION
        # a dataset, not an attribute: attributes are limited to 64 kB and the loop state
        # holds per-particle lists for large beds
        f.create_dataset("loop", data=json.dumps(loop_state))
        g = f.create_group("engine")
        for key, value in engine_state.items():
            _write_value(g, key, value)
        f.flush()
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)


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
        ds = group.create_dataset(key, data=arr)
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
    loop_state : dict

    Raises
    ------
    TumblerError
        If the file is missing or is not a checkpoint.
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
            if fmt != FORMAT_NAME or int(f.attrs.get("format_version", -1)) != FORMAT_VERSION:
                raise TumblerError(f"{path}: not a tumblerlab checkpoint (format {fmt!r})")
            raw = f["loop"][()]
            loop = json.loads(raw.decode() if isinstance(raw, bytes) else raw)
            engine = {k: _read_value(f["engine"][k]) for k in f["engine"].keys()}
    except OSError as exc:
        raise TumblerError(f"{path}: unreadable checkpoint ({exc})") from None
    return engine, loop
