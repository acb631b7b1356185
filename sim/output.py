"""The run's output: one HDF5 file holding tracks, snapshots, diagnostics, provenance.

Layout
------
::

    /                      the track file's root (tumblerlab.trackfile, format v1):
                           attrs = the tracer's TrackMetadata (source = "simulation")
    /tracks/<tracer name>  tracer paths: t [s] (time since rotation began),
                           x, y, z [m], vx, vy, vz [m/s], frame (= step)
    /tracks/bed_<id>       paths of the chosen bed particles (same columns; their
                           tracer_diameter_m / tracer_density_kg_m3 are the particle's)
    /sim                   attrs: scene_toml (the fully resolved scene), title,
                           results (JSON: particle counts, settling, fill reached,
                           steady-flow time, wall geometry, ...)
    /sim/provenance        attrs: package version, python, numpy, numba, h5py,
                           host, platform, command line, git commit, threads, start time
    /sim/particles         ids (N,), radii_m (N,), densities_kg_m3 (N,),
                           is_tracer (N,) -- written when the rotation starts
    /sim/diagnostics       t_s, phase (0 settle, 1 rotate), kinetic_energy_j,
                           max_overlap_ratio, n_contacts, steps_per_s, rms_speed_m_s,
                           surface_angle_rad: 1-D, one row per sample
    /sim/snapshots         t_s (n,), step (n,), positions_m, velocities_m_s,
                           angular_velocities_rad_s (n, N, 3), only if asked for

Every ``/sim`` dataset carries an HDF5 fletcher32 checksum, as the tracks do
(:mod:`tumblerlab.trackfile` format 2): a flipped bit is refused when read
(:func:`read_diagnostics`, :func:`read_snapshot`: one line naming the file and the
dataset) instead of read as a wrong number.

Every dataset is resizable; samples are buffered in memory and written by
:meth:`RunOutput.flush` (at every checkpoint and at the end). The counts that
were committed when a checkpoint was taken are stored in the checkpoint, and
:meth:`RunOutput.truncate` cuts the file back to them on ``--resume``, so a
resumed file holds exactly what an uninterrupted run would have written.
"""

from __future__ import annotations

import json
import os
import platform
import socket
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from tumblerlab._version import __version__
from tumblerlab.errors import TumblerError
from tumblerlab.outputs import atomic_output
from tumblerlab.trackfile import TrackMetadata, TrackWriter

__all__ = ["RunOutput", "DIAGNOSTIC_COLUMNS", "TRACK_COLUMNS", "provenance", "read_results",
           "read_diagnostics", "read_snapshot"]

#: Diagnostics written over time, each a float64 (or int64) column.
DIAGNOSTIC_COLUMNS = {
    "t_s": np.float64, "phase": np.int8, "kinetic_energy_j": np.float64,
    "max_overlap_ratio": np.float64, "n_contacts": np.int64, "steps_per_s": np.float64,
    "rms_speed_m_s": np.float64, "surface_angle_rad": np.float64,
}
#: Optional track columns the simulation writes beyond t, x, y, z.
TRACK_COLUMNS = ("frame", "vx", "vy", "vz")


def _git_commit():
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5)
        return out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def provenance(threads=None) -> dict:
    """What produced a run: versions, host, command line, git commit, threads, time."""
    import h5py
    import numba

    return {
        "producer": "tumblerlab.sim", "package_version": __version__,
        "python": sys.version.split()[0], "numpy": np.__version__, "numba": numba.__version__,
        "h5py": h5py.__version__, "host": socket.gethostname(),
        "platform": platform.platform(), "command": " ".join(sys.argv),
        "git_commit": _git_commit(), "threads": -1 if threads is None else int(threads),
        "started_utc": datetime.now(timezone.utc).isoformat(), "pid": os.getpid(),
    }


class RunOutput:
    """Buffered writer of a run's output file.

    Parameters
    ----------
    path : str or Path
        Output file (created by :meth:`create`, reopened by :meth:`open_existing`).
    """

    def __init__(self, path):
        self.path = Path(path)
        self._tracks: dict[str, list] = {}
        self._new_tracks: dict[str, dict] = {}
        self._diag: list[tuple] = []
        self._snaps: list[tuple] = []

    # ------------------------------------------------------------ creation
    @classmethod
    def create(cls, path, file_metadata: TrackMetadata, scene_toml: str, title: str,
               prov: dict) -> "RunOutput":
        """Create the output file with its metadata and empty groups.

        The file is built under a temporary name and renamed over ``path`` when
        complete (:func:`tumblerlab.outputs.atomic_output`), so an existing file is
        replaced whole or not at all.
        """
        import h5py

        out = cls(path)
        with atomic_output(out.path) as tmp:
            with TrackWriter(tmp, "w", file_metadata=file_metadata):
                pass
            with h5py.File(tmp, "a") as f:
                g = f.create_group("sim")
                g.attrs["scene_toml"] = scene_toml
                g.attrs["title"] = title
                g.attrs["results"] = "{}"
                p = g.create_group("provenance")
                for k, v in prov.items():
                    p.attrs[k] = v
                d = g.create_group("diagnostics")
                for name, dtype in DIAGNOSTIC_COLUMNS.items():
                    d.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dtype,
                                     chunks=(1024,), fletcher32=True)
        return out

    @classmethod
    def open_existing(cls, path) -> "RunOutput":
        """Reopen an output file to continue it (after :meth:`truncate`)."""
        return cls(path)

    def add_track(self, name: str, overrides: dict | None = None, expected_samples=None):
        """Declare a track; it is created in the file at the next flush.

        ``expected_samples`` sizes the HDF5 chunks (64 to 4096 samples), so that
        thousands of short bed-particle tracks do not each reserve 4096 rows.
        """
        chunk = None if expected_samples is None else \
            int(min(4096, max(64, int(expected_samples))))
        self._new_tracks[name] = (dict(overrides or {}), chunk)
        self._tracks.setdefault(name, [])

    def declare_existing_track(self, name: str):
        """A track already in the file (after resume)."""
        self._tracks.setdefault(name, [])

    def write_particles(self, ids, radii_m, densities_kg_m3, is_tracer):
        """Write the particle table of the rotating phase (once)."""
        import h5py

        with h5py.File(self.path, "a") as f:
            g = f["sim"].require_group("particles")
            for name, arr in (("ids", ids), ("radii_m", radii_m),
                              ("densities_kg_m3", densities_kg_m3), ("is_tracer", is_tracer)):
                if name in g:
                    del g[name]
                g.create_dataset(name, data=np.asarray(arr), fletcher32=True)

    # ------------------------------------------------------------ buffering
    def add_samples(self, names, t_s: float, step: int, positions_m, velocities_m_s):
        """Buffer one sample of several tracks (rows of ``positions_m`` in ``names`` order)."""
        p = np.asarray(positions_m, float)
        v = np.asarray(velocities_m_s, float)
        for k, name in enumerate(names):
            self._tracks[name].append((t_s, step, p[k, 0], p[k, 1], p[k, 2],
                                       v[k, 0], v[k, 1], v[k, 2]))

    def add_diagnostics(self, **row):
        """Buffer one diagnostics row (every column of :data:`DIAGNOSTIC_COLUMNS`)."""
        self._diag.append(tuple(row[c] for c in DIAGNOSTIC_COLUMNS))

    def add_snapshot(self, t_s, step, positions_m, velocities_m_s, angular_velocities_rad_s):
        """Buffer one snapshot of every particle."""
        self._snaps.append((t_s, step, np.asarray(positions_m), np.asarray(velocities_m_s),
                            np.asarray(angular_velocities_rad_s)))

    # ------------------------------------------------------------ writing
    def flush(self, results: dict | None = None):
        """Write everything buffered (and the results summary) to the file."""
        import h5py

        if self._new_tracks or any(self._tracks.values()):
            with TrackWriter(self.path, "a") as w:
                for name, (overrides, chunk) in self._new_tracks.items():
                    w.create_track(name, overrides, columns=TRACK_COLUMNS, flush=False,
                                   chunk_samples=chunk)
                self._new_tracks = {}
                batch = {}
                for name, rows in self._tracks.items():
                    if not rows:
                        continue
                    a = np.array(rows, dtype=float)
                    batch[name] = dict(t=a[:, 0], frame=a[:, 1].astype(np.int64), x=a[:, 2],
                                       y=a[:, 3], z=a[:, 4], vx=a[:, 5], vy=a[:, 6], vz=a[:, 7])
                    self._tracks[name] = []
                w.append_many(batch)  # two flushes for all tracks, crash-consistent
        with h5py.File(self.path, "a") as f:
            g = f["sim"]
            if self._diag:
                d = g["diagnostics"]
                n_old = d["t_s"].shape[0]
                cols = list(zip(*self._diag))
                for name, values in zip(DIAGNOSTIC_COLUMNS, cols):
                    ds = d[name]
                    ds.resize((n_old + len(values),))
                    ds[n_old:] = np.asarray(values, dtype=ds.dtype)
                self._diag = []
            if self._snaps:
                s = g.require_group("snapshots")
                n = self._snaps[0][2].shape[0]
                if "t_s" not in s:
                    s.create_dataset("t_s", shape=(0,), maxshape=(None,), dtype=np.float64,
                                     chunks=(256,), fletcher32=True)
                    s.create_dataset("step", shape=(0,), maxshape=(None,), dtype=np.int64,
                                     chunks=(256,), fletcher32=True)
                    for name in ("positions_m", "velocities_m_s", "angular_velocities_rad_s"):
                        s.create_dataset(name, shape=(0, n, 3), maxshape=(None, n, 3),
                                         dtype=np.float64, chunks=(1, n, 3), fletcher32=True)
                n_old = s["t_s"].shape[0]
                k = len(self._snaps)
                for name in s.keys():
                    ds = s[name]
                    ds.resize((n_old + k,) + ds.shape[1:])
                for j, (t, step, p, v, w_) in enumerate(self._snaps):
                    s["t_s"][n_old + j] = t
                    s["step"][n_old + j] = step
                    s["positions_m"][n_old + j] = p
                    s["velocities_m_s"][n_old + j] = v
                    s["angular_velocities_rad_s"][n_old + j] = w_
                self._snaps = []
            if results is not None:
                g.attrs["results"] = json.dumps(results)
            f.flush()

    def counts(self) -> dict:
        """Committed samples: per track, diagnostics rows, snapshots (call after flush)."""
        import h5py

        with h5py.File(self.path, "r") as f:
            tracks = {name: int(grp.attrs["n_samples"]) for name, grp in f["tracks"].items()}
            g = f["sim"]
            n_diag = int(g["diagnostics"]["t_s"].shape[0])
            n_snap = int(g["snapshots"]["t_s"].shape[0]) if "snapshots" in g and \
                "t_s" in g["snapshots"] else 0
        return {"tracks": tracks, "diagnostics": n_diag, "snapshots": n_snap}

    def truncate(self, counts: dict):
        """Cut the file back to ``counts`` (from a checkpoint); drop newer tracks."""
        import h5py

        with h5py.File(self.path, "a") as f:
            for name in list(f["tracks"].keys()):
                grp = f["tracks"][name]
                if name not in counts["tracks"]:
                    del f["tracks"][name]
                    continue
                n = int(counts["tracks"][name])
                for col in grp.keys():
                    grp[col].resize((n,))
                grp.attrs["n_samples"] = n
            g = f["sim"]
            for ds in g["diagnostics"].values():
                ds.resize((int(counts["diagnostics"]),))
            if "snapshots" in g and "t_s" in g["snapshots"]:
                for ds in g["snapshots"].values():
                    ds.resize((int(counts["snapshots"]),) + ds.shape[1:])
            f.flush()
        self._tracks = {name: [] for name in counts["tracks"]}
        self._new_tracks = {}


def read_results(path) -> dict:
    """The results summary of a run (JSON attribute ``/sim.results``)."""
    import h5py

    with h5py.File(path, "r") as f:
        return json.loads(f["sim"].attrs["results"])


def read_diagnostics(path):
    """Diagnostics of a run as a pandas DataFrame (one column per quantity)."""
    import h5py
    import pandas as pd

    with h5py.File(path, "r") as f:
        d = f["sim"]["diagnostics"]
        return pd.DataFrame({name: _read(d[name], path) for name in DIAGNOSTIC_COLUMNS})


def read_snapshot(path, index: int) -> dict:
    """One snapshot: t_s, step, ids, radii_m, positions_m, velocities_m_s, angular velocities."""
    import h5py

    with h5py.File(path, "r") as f:
        s = f["sim"]["snapshots"]
        p = f["sim"]["particles"]
        return {"t_s": float(_read(s["t_s"], path, index)),
                "step": int(_read(s["step"], path, index)),
                "ids": _read(p["ids"], path), "radii_m": _read(p["radii_m"], path),
                "positions_m": _read(s["positions_m"], path, index),
                "velocities_m_s": _read(s["velocities_m_s"], path, index),
                "angular_velocities_rad_s": _read(s["angular_velocities_rad_s"], path, index)}


def _read(ds, path, index=()):
    """``ds[index]``; a checksum failure or damaged chunk: one line naming file and dataset."""
    try:
        return ds[index]
    except OSError as exc:
        raise TumblerError(f"{path}: dataset {ds.name}: file damaged (checksum mismatch or "
                           f"unreadable chunk: {' '.join(str(exc).split())})") from None
