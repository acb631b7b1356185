"""The run's output: one HDF5 file holding tracks, snapshots, diagnostics, provenance.

Layout
------
::

    /                      the track file's root (tumblerlab.trackfile, format 3):
                           attrs = the case's TrackMetadata (source = "simulation")
    /sets/tracers          the tracers' paths, one track set (names sorted):
                           t [s] (time since rotation began) and frame (= step), shared;
                           x, y, z [m], vx, vy, vz [m/s], one column per tracer;
                           per tracer: tracer_diameter_m, tracer_density_kg_m3,
                           extra.particle_id (its row)
    /sets/beds             the chosen bed particles' paths (bed_<id>), the same columns
    /tracks                empty (a run begun before format 3 kept one group per track
                           there, and goes on doing so when resumed)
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
from tumblerlab.trackfile import REQUIRED_COLUMNS, TrackMetadata, TrackSet, TrackWriter, \
    committed_counts, iter_tracks, list_sets, read_set

__all__ = ["RunOutput", "DIAGNOSTIC_COLUMNS", "TRACK_COLUMNS", "provenance", "read_results",
           "read_diagnostics", "read_snapshot", "join_parts", "part_info"]

#: Diagnostics written over time, each a float64 (or int64) column.
DIAGNOSTIC_COLUMNS = {
    "t_s": np.float64, "phase": np.int8, "kinetic_energy_j": np.float64,
    "max_overlap_ratio": np.float64, "n_contacts": np.int64, "steps_per_s": np.float64,
    "rms_speed_m_s": np.float64, "surface_angle_rad": np.float64,
}
#: Optional track columns the simulation writes beyond t, x, y, z.
TRACK_COLUMNS = ("frame", "vx", "vy", "vz")
#: Largest HDF5 chunk of the bed-track set along time [samples]: longer chunks would
#: reserve their whole length for every bed from the first sample (1.5 GB for 501
#: samples of 61,586 beds), however short the part.
BED_CHUNK_SAMPLES = 64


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
        self._sets: dict[str, list] = {}          # set name -> buffered samples
        self._set_names: dict[str, list] = {}     # set name -> its track names
        self._new_sets: dict[str, tuple] = {}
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

    def add_track_set(self, set_name: str, names, per_track: dict, expected_samples=None):
        """Declare a set of tracks sampled together; it is created at the next flush.

        Parameters
        ----------
        set_name : str
            ``"tracers"`` or ``"beds"``.
        names : sequence of str
            Track names, sorted (the order of the rows given to :meth:`add_samples`).
        per_track : dict
            Metadata that differs between the tracks (one value per track), e.g.
            ``tracer_diameter_m``; the rest is the file's.
        expected_samples : int, optional
            Sizes the HDF5 chunks along time (64 to 4096 samples).
        """
        chunk = None if expected_samples is None else \
            int(min(4096, max(64, int(expected_samples))))
        self._new_sets[set_name] = (list(names), dict(per_track), chunk)
        self._sets.setdefault(set_name, [])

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
    def add_samples(self, set_name: str, names, t_s: float, step: int, positions_m,
                    velocities_m_s):
        """Buffer one sample of a set's tracks (rows of ``positions_m`` in ``names`` order)."""
        self._sets.setdefault(set_name, []).append(
            (float(t_s), int(step), np.array(positions_m, float), np.array(velocities_m_s, float)))
        self._set_names[set_name] = names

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

        if self._new_sets or any(self._sets.values()):
            self._flush_sets()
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

    def _flush_sets(self):
        """Create the declared sets, then append each set's buffered samples (committed
        set by set, each crash-consistent: :meth:`tumblerlab.trackfile.TrackWriter.append_set`).

        A run whose output began before track sets (format 2: one group per track) goes
        on writing its groups when resumed.
        """
        with TrackWriter(self.path, "a") as w:
            for name, (names, per_track, chunk) in self._new_sets.items():
                w.create_set(name, names, per_track=per_track, columns=TRACK_COLUMNS,
                             shared_columns=("frame",), chunk_samples=chunk)
            self._new_sets = {}
            in_file = set(w.set_names())
            for name, rows in self._sets.items():
                if not rows:
                    continue
                t = np.array([r[0] for r in rows])
                frame = np.array([r[1] for r in rows], np.int64)
                p = np.stack([r[2] for r in rows])          # (k, m, 3)
                v = np.stack([r[3] for r in rows])
                if name in in_file:
                    w.append_set(name, t=t, frame=frame, x=p[:, :, 0], y=p[:, :, 1],
                                 z=p[:, :, 2], vx=v[:, :, 0], vy=v[:, :, 1], vz=v[:, :, 2])
                else:                                        # a format-2 run, resumed
                    w.append_many({n: dict(t=t, frame=frame, x=p[:, j, 0], y=p[:, j, 1],
                                           z=p[:, j, 2], vx=v[:, j, 0], vy=v[:, j, 1],
                                           vz=v[:, j, 2])
                                   for j, n in enumerate(self._set_names[name])})
                self._sets[name] = []

    def counts(self) -> dict:
        """Committed samples: per set (and per track stored alone), diagnostics rows,
        snapshots (call after flush)."""
        import h5py

        counts = committed_counts(self.path)
        with h5py.File(self.path, "r") as f:
            g = f["sim"]
            n_diag = int(g["diagnostics"]["t_s"].shape[0])
            n_snap = int(g["snapshots"]["t_s"].shape[0]) if "snapshots" in g and \
                "t_s" in g["snapshots"] else 0
        return {**counts, "diagnostics": n_diag, "snapshots": n_snap}

    def truncate(self, counts: dict):
        """Cut the file back to ``counts`` (from a checkpoint); drop newer tracks and sets."""
        import h5py

        with TrackWriter(self.path, "a") as w:
            w.truncate(counts)
        with h5py.File(self.path, "a") as f:
            g = f["sim"]
            for ds in g["diagnostics"].values():
                ds.resize((int(counts["diagnostics"]),))
            if "snapshots" in g and "t_s" in g["snapshots"]:
                for ds in g["snapshots"].values():
                    ds.resize((int(counts["snapshots"]),) + ds.shape[1:])
            f.flush()
        self._sets, self._new_sets = {}, {}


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


# ------------------------------------------------------------------ a run in parts

def part_info(path) -> dict:
    """What a run file says about its place in a run split into parts.

    Returns
    -------
    dict
        ``number`` (1 for a run started from its scene), ``run_id``, ``phase``,
        ``step`` and ``t_s`` of the checkpoint it continued from (absent for part 1),
        ``continued_from`` (the checkpoint's file name, SHA-256 and part), and
        ``scene_toml``.
    """
    import h5py

    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            if "sim" not in f or "tracks" not in f:
                raise TumblerError(f"{path}: not a tumblerlab sim run (no /sim or /tracks)")
            results = json.loads(f["sim"].attrs["results"])
            scene_toml = f["sim"].attrs["scene_toml"]
    except OSError as exc:
        raise TumblerError(f"{path}: unreadable run file ({' '.join(str(exc).split())})") \
            from None
    info = dict(results.get("part") or {"number": 1})
    info["run_id"] = results.get("run_id")
    info["scene_toml"] = scene_toml if isinstance(scene_toml, str) else scene_toml.decode()
    return info


def join_parts(parts, out_path) -> dict:
    """Stitch a run split into parts (``tumbler sim --continue-from``) into one run file.

    Each part ``k + 1`` holds the samples after the step of the checkpoint it continued
    from; part ``k`` may hold more (it ran on after that checkpoint was copied), and those
    are dropped, so every track, the diagnostics and the snapshots run on one continuous
    time axis and a circulation that spans a boundary is kept whole. Checked, each failure
    one line naming the file: one scene (all but the rotation time), consecutive part
    numbers of one run, no sample missing at a boundary (part ``k`` must reach the
    checkpoint's step on every schedule), the same particle table. The joined file is
    written atomically (nothing is left on a failure); its ``/sim`` results are the last
    part's, with the list of parts (``results["parts"]``).

    Parameters
    ----------
    parts : sequence of str or Path
        The part files in order (part numbers consecutive, e.g. 1, 2, 3).
    out_path : str or Path
        The joined run file (replaced whole if it exists).

    Returns
    -------
    dict
        ``parts`` (per part: file, number, first step, samples kept), ``n_tracks``,
        ``t_end_s``.

    Raises
    ------
    TumblerError
        If the parts do not form one run.
    """
    import h5py

    from .build import physics_key
    from .scene import parse_scene

    parts = [Path(p) for p in parts]
    if len(parts) < 2:
        raise TumblerError("--join: give at least two part files, in order")
    infos = [part_info(p) for p in parts]
    scenes = [parse_scene(i["scene_toml"], str(p)) for i, p in zip(infos, parts)]
    _check_chain(parts, infos, scenes, physics_key)
    cuts = [int(i["step"]) if i.get("phase") == "rotate" else -1 for i in infos[1:]]
    cuts.append(None)                                  # the last part: everything
    starts = [int(i["step"]) if i.get("phase") == "rotate" else -1 for i in infos]
    periods = _track_periods(scenes[-1])
    handles = [h5py.File(p, "r") for p in parts]
    try:
        report = {"parts": [], "n_tracks": 0, "t_end_s": float("nan")}
        with atomic_output(Path(out_path)) as tmp:
            _write_joined(tmp, parts, handles, cuts, starts, periods, report)
            _copy_sim(tmp, parts, handles, infos, cuts, scenes[-1].dt_s, report)
    finally:
        for f in handles:
            f.close()
    return report


def _check_chain(parts, infos, scenes, physics_key):
    key = physics_key(scenes[0])
    for k, (p, info, sc) in enumerate(zip(parts, infos, scenes)):
        if physics_key(sc) != key:
            raise TumblerError(f"{p}: a part of another scene than {parts[0]} (only the "
                               f"rotation time may differ between parts)")
        if k == 0:
            continue
        prev, prev_info = parts[k - 1], infos[k - 1]
        number = int(info.get("number", 1))
        if number != int(prev_info.get("number", 1)) + 1 or "continued_from" not in info:
            raise TumblerError(f"{p}: part {number}, but it follows {prev} (part "
                               f"{prev_info.get('number', 1)}): give the parts in order, "
                               f"each the continuation of the one before")
        rid, prev_rid = info.get("run_id"), prev_info.get("run_id")
        if prev_rid is not None and rid != prev_rid:
            raise TumblerError(f"{p}: continues run {rid}, but {prev} is of run {prev_rid}")


def _track_periods(scene) -> dict:
    """Sampling period [steps] of tracer and bed-particle tracks."""
    from .triggers import interval_steps

    dt, o = scene.dt_s, scene.output
    return {"tracer": interval_steps(o.tracer_interval_s, dt),
            "bed": interval_steps(o.bed_track_interval_s, dt)}


def _set_list(parts) -> list:
    """The parts' track sets (``tracers``, ``beds``), in first-seen order."""
    sets = []
    for p in parts:
        for set_name in _part_set_names(p):
            if set_name not in sets:
                sets.append(set_name)
    return sets


def _part_set_names(p) -> list:
    names = list(list_sets(p))
    if not names:                       # a part written before track sets: its groups
        alone = committed_counts(p)["tracks"]
        names = [n for n, test in (("tracers", lambda k: not k.startswith("bed_")),
                                   ("beds", lambda k: k.startswith("bed_")))
                 if any(test(k) for k in alone)]
    return names


def _part_set(p, set_name, cache) -> TrackSet:
    """A part's track set; for a part written before track sets (one group per track,
    track-file format 2), the set built from its groups of that kind (both kinds built
    from one pass over the file, kept in ``cache``)."""
    if list_sets(p):
        return read_set(p, set_name)
    if p not in cache:
        kinds = {"tracers": [], "beds": []}
        for tr in iter_tracks(p):
            kinds["beds" if tr.name.startswith("bed_") else "tracers"].append(tr)
        cache[p] = {k: _tracks_as_set(p, k, v) for k, v in kinds.items() if v}
    return cache[p][set_name]


def _tracks_as_set(p, set_name, tracks) -> TrackSet:
    """Tracks of one sampling schedule as a :class:`TrackSet`."""
    t = tracks[0].data["t"].to_numpy()
    for tr in tracks[1:]:
        if not np.array_equal(tr.data["t"].to_numpy(), t):
            raise TumblerError(f"{p}: track '{tr.name}' is sampled at other times than "
                               f"'{tracks[0].name}': not one sampling schedule")
    cols = [c for c in tracks[0].data.columns if c not in ("t", "frame")]
    return TrackSet(
        name=set_name, names=[tr.name for tr in tracks], metadata={},
        units=dict(tracks[0].units),
        per_track={"tracer_diameter_m": np.array([tr.meta.tracer_diameter_m for tr in tracks]),
                   "tracer_density_kg_m3": np.array([tr.meta.tracer_density_kg_m3
                                                     for tr in tracks]),
                   "extra.particle_id": np.array([int(tr.meta.extra.get("particle_id", -1))
                                                  for tr in tracks], np.int64)},
        shared={"t": t, "frame": tracks[0].data["frame"].to_numpy()},
        columns={c: np.stack([tr.data[c].to_numpy() for tr in tracks], axis=1) for c in cols})


def _kept_rows(frames, cut, start, period, where, nxt):
    """Rows of a part's track up to step ``cut`` (all if None), the part starting after
    step ``start``; a sample missing before the cut is an error."""
    if cut is None:
        return len(frames)
    n = int(np.searchsorted(frames, cut, side="right"))
    due = (cut // period) * period if cut >= 0 else -1     # the last sample before the cut
    if due > start and (n == 0 or int(frames[n - 1]) < due):
        last = f"ends at step {int(frames[n - 1])}" if n else "has no sample"
        raise TumblerError(f"{where} {last}, but {nxt} continues from the checkpoint at "
                           f"step {cut}: samples up to step {due} are missing (this part's "
                           f"file is older than that checkpoint)")
    return n


def _write_joined(tmp, parts, handles, cuts, starts, periods, report):
    file_meta = TrackMetadata.from_attrs(dict(handles[-1].attrs), f"{parts[-1]}: metadata")
    kept = [0] * len(parts)
    sets = _set_list(parts)
    cache = {}
    with TrackWriter(tmp, "w", file_metadata=file_meta) as w:
        for set_name in sets:
            report["n_tracks"] += _join_set(w, set_name, parts, cuts, starts, periods, kept,
                                            cache)
    for k, p in enumerate(parts):
        report["parts"].append({"file": str(p), "samples_kept": kept[k]})


def _join_set(w, set_name, parts, cuts, starts, periods, kept, cache):
    """One track set of the joined file: each part's rows up to its cut, in order;
    returns its number of tracks."""
    period = periods["tracer" if set_name == "tracers" else "bed"]
    pieces, first = [], None
    for k, p in enumerate(parts):
        if set_name not in _part_set_names(p):
            continue
        ts = _part_set(p, set_name, cache)
        if first is None:
            first = (p, ts)
        elif ts.names != first[1].names:
            raise TumblerError(f"{p}: set '{set_name}' tracks other particles than in "
                               f"{first[0]}: not parts of one run")
        nxt = parts[k + 1] if k + 1 < len(parts) else None
        n = _kept_rows(ts.shared["frame"], cuts[k], starts[k], period,
                       f"{p}: set '{set_name}'", nxt)
        pieces.append({**{c: a[:n] for c, a in ts.shared.items()},
                       **{c: a[:n] for c, a in ts.columns.items()}})
        kept[k] += n * len(ts.names)
    p, ts = first
    n_total = sum(len(piece["t"]) for piece in pieces)
    w.create_set(set_name, ts.names, ts.metadata, ts.per_track,
                 columns=[c for c in [*ts.shared, *ts.columns] if c not in REQUIRED_COLUMNS],
                 shared_columns=[c for c in ts.shared if c != "t"],
                 chunk_samples=int(min(BED_CHUNK_SAMPLES if set_name == "beds" else 4096,
                                       max(64, n_total))))
    for piece in pieces:
        if len(piece["t"]):
            w.append_set(set_name, **piece)
    return len(ts.names)


def _copy_sim(tmp, parts, handles, infos, cuts, dt_s, report):
    """``/sim`` of the joined file: the last part's attributes, the parts' diagnostics and
    snapshots cut at the boundaries, the particle table (the same in every part)."""
    import h5py

    last = handles[-1]["sim"]
    with h5py.File(tmp, "a") as out:
        g = out.create_group("sim")
        for a in ("scene_toml", "title"):
            g.attrs[a] = last.attrs[a]
        results = json.loads(last.attrs["results"])
        results["parts"] = [dict({k: v for k, v in i.items() if k != "scene_toml"},
                                 file=Path(p).name) for p, i in zip(parts, infos)]
        g.attrs["results"] = json.dumps(results)
        prov = g.create_group("provenance")
        for a, v in last["provenance"].attrs.items():
            prov.attrs[a] = v
        prov.attrs["joined_from"] = json.dumps([Path(p).name for p in parts])
        _join_diagnostics(g, parts, handles, infos, dt_s)
        _join_snapshots(g, parts, handles, cuts)
        _copy_particles(g, parts, handles)
        if "t_s" in g["diagnostics"] and len(g["diagnostics"]["t_s"]):
            report["t_end_s"] = float(g["diagnostics"]["t_s"][-1])


def _join_diagnostics(g, parts, handles, infos, dt_s):
    """The parts' diagnostics rows, each part's cut after the step the next continued
    from (settling rows: ``t_s`` is the settling time; rotation rows: the rotation's)."""
    d = g.create_group("diagnostics")
    pieces = {name: [] for name in DIAGNOSTIC_COLUMNS}
    for k, f in enumerate(handles):
        src = f["sim"]["diagnostics"]
        cols = {name: _read(src[name], parts[k]) for name in DIAGNOSTIC_COLUMNS}
        keep = np.ones(len(cols["t_s"]), bool)
        if k + 1 < len(handles):
            nxt = infos[k + 1]
            if nxt.get("phase") == "rotate":
                t_cut, phase = float(nxt["t_s"]), 1
            else:
                t_cut, phase = int(nxt.get("step", 0)) * dt_s, 0
            keep = (cols["phase"] < phase) | ((cols["phase"] == phase)
                                              & (cols["t_s"] <= t_cut + dt_s / 2))
        for name in DIAGNOSTIC_COLUMNS:
            pieces[name].append(cols[name][keep])
    for name, dtype in DIAGNOSTIC_COLUMNS.items():
        d.create_dataset(name, data=np.concatenate(pieces[name]).astype(dtype),
                         maxshape=(None,), chunks=(1024,), fletcher32=True)


def _join_snapshots(g, parts, handles, cuts):
    names = ("t_s", "step", "positions_m", "velocities_m_s", "angular_velocities_rad_s")
    pieces = {n: [] for n in names}
    for k, f in enumerate(handles):
        s = f["sim"].get("snapshots")
        if s is None or "t_s" not in s:
            continue
        step = _read(s["step"], parts[k])
        keep = step <= cuts[k] if cuts[k] is not None else np.ones(len(step), bool)
        idx = np.flatnonzero(keep)
        for n in names:
            pieces[n].append(_read(s[n], parts[k], slice(0, len(step)))[idx])
    if not any(len(p) for p in pieces["t_s"]):
        return
    s = g.create_group("snapshots")
    for n in names:
        a = np.concatenate(pieces[n])
        s.create_dataset(n, data=a, maxshape=(None,) + a.shape[1:],
                         chunks=(256,) if a.ndim == 1 else (1,) + a.shape[1:],
                         fletcher32=True)


def _copy_particles(g, parts, handles):
    table = None
    for k, f in enumerate(handles):
        p = f["sim"].get("particles")
        if p is None:
            continue
        mine = {n: _read(p[n], parts[k]) for n in p.keys()}
        if table is None:
            table, first = mine, parts[k]
        elif any(not np.array_equal(table[n], mine.get(n)) for n in table):
            raise TumblerError(f"{parts[k]}: its particle table differs from {first}'s: not "
                               f"parts of one run")
    if table is not None:
        gp = g.create_group("particles")
        for n, a in table.items():
            gp.create_dataset(n, data=a, fletcher32=True)
