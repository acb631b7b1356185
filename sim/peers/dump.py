"""Streaming reader of LAMMPS / LIGGGHTS ``dump custom`` files into track files.

A dump is a sequence of snapshots::

    ITEM: TIMESTEP
    1000
    ITEM: TIME                      (optional, LAMMPS ``dump_modify time yes``)
    0.002
    ITEM: NUMBER OF ATOMS
    3
    ITEM: BOX BOUNDS pp pp pp       (or "xy xz yz pp pp pp" for a triclinic box)
    -0.07 0.07
    -0.07 0.07
    -0.07 0.07
    ITEM: ATOMS id type x y z vx vy vz radius
    1 1 0.01 0.02 0.03 ...

Positions are read from ``x y z``, unwrapped ``xu yu zu`` or scaled ``xs ys zs``
(converted with the box bounds, orthogonal boxes only). Files are read line by
line and written to the track file in chunks, so a dump larger than memory
imports with memory bounded by ``chunk_snapshots`` x tracked particles. The
particles of the first chunk's every snapshot are written as one track set.

A snapshot cut short at the end of a file (a run killed mid-write) is dropped
with a warning; everything before it is imported. A malformed line anywhere
else is an error naming the file and the line.
"""

from __future__ import annotations

import gzip
import io
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tumblerlab import frame
from tumblerlab.errors import TumblerError
from tumblerlab.trackfile import FLAG_LOST, TrackMetadata, TrackWriter

__all__ = ["AxisMap", "DumpSnapshot", "read_dump", "import_dumps", "DumpWarning"]


class DumpWarning(UserWarning):
    """A recoverable problem in a dump (e.g. a truncated last snapshot)."""


@dataclass(frozen=True)
class AxisMap:
    """Map a peer engine's coordinates into the tumbler frame.

    ``r_tumbler = scale_m * R @ (r_dump - origin)``, where row ``k`` of ``R``
    picks the dump axis that becomes tumbler axis ``k``.

    Parameters
    ----------
    axes : str
        Three signed dump axes giving tumbler x, y, z, e.g. ``"+x,+y,+z"``
        (identity) or ``"+y,+z,+x"`` (the dump's rotation axis is ``y`` and its
        ``x`` points up). Must be a proper rotation (right-handed), so that the
        sense of rotation is kept; mirror the rotation with the sign of omega
        instead.
    origin : tuple of float
        The tumbler centre in dump coordinates (dump length units).
    scale_m : float
        Metres per dump length unit (1 for SI dumps, 1e-3 for millimetres).
    """

    axes: str = "+x,+y,+z"
    origin: tuple = (0.0, 0.0, 0.0)
    scale_m: float = 1.0

    def matrix(self) -> np.ndarray:
        parts = [p.strip() for p in self.axes.split(",")]
        if len(parts) != 3:
            raise TumblerError(f"axis map {self.axes!r}: expected three signed axes such as "
                               f"'+x,+y,+z'")
        rows = []
        for part in parts:
            sign = -1.0 if part.startswith("-") else 1.0
            name = part.lstrip("+-")
            if name not in ("x", "y", "z"):
                raise TumblerError(f"axis map {self.axes!r}: {part!r} is not one of "
                                   f"+x, -x, +y, -y, +z, -z")
            row = np.zeros(3)
            row["xyz".index(name)] = sign
            rows.append(row)
        m = np.array(rows)
        det = np.linalg.det(m)
        if abs(abs(det) - 1) > 1e-12:
            raise TumblerError(f"axis map {self.axes!r}: every dump axis must be used once")
        if det < 0:
            raise TumblerError(f"axis map {self.axes!r} is a mirror image (left-handed); flip one "
                               f"axis so that the map is a rotation")
        if not self.scale_m > 0:
            raise TumblerError(f"axis map: scale must be > 0 m per dump unit; got {self.scale_m}")
        return m

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Points of shape (N, 3) in dump coordinates -> tumbler frame [m]."""
        return self.scale_m * (points - np.asarray(self.origin, float)) @ self.matrix().T


@dataclass
class DumpSnapshot:
    """One snapshot: step, optional time [dump units], box bounds and the atom table."""

    timestep: int
    time: float | None
    box: np.ndarray
    columns: list
    table: np.ndarray
    line: int = 0
    extra: dict = field(default_factory=dict)


def _open_text(path: Path):
    if path.suffix == ".gz":
        return io.TextIOWrapper(gzip.open(path, "rb"), encoding="ascii", errors="replace")
    return open(path, "r", encoding="ascii", errors="replace")


class _Truncated(Exception):
    pass


def read_dump(path):
    """Yield the snapshots of one dump file in order.

    Warns with :class:`DumpWarning` and stops if the last snapshot is cut
    short; raises :class:`~tumblerlab.errors.TumblerError` naming the file and
    line for malformed content before that.
    """
    path = Path(path)
    if not path.is_file():
        raise TumblerError(f"{path}: no such dump file")
    with _open_text(path) as fh:
        lineno = 0

        def next_line():
            nonlocal lineno
            line = fh.readline()
            if not line:
                raise _Truncated
            lineno += 1
            return line.rstrip("\n")

        while True:
            try:
                header = fh.readline()
            except (EOFError, OSError) as exc:  # a cut gzip stream
                warnings.warn(f"{path}: stream ends early ({exc}); import stops at line {lineno}",
                              DumpWarning, stacklevel=2)
                return
            if not header:
                return
            lineno += 1
            if not header.strip():
                continue
            start = lineno
            try:
                snap = _read_snapshot(header.rstrip("\n"), next_line, path, lambda: lineno)
            except (_Truncated, EOFError, OSError):
                warnings.warn(f"{path}: the snapshot starting at line {start} is cut short "
                              f"(truncated file); it is dropped and import keeps the "
                              f"snapshots before it", DumpWarning, stacklevel=2)
                return
            snap.line = start
            yield snap


def _expect(line, prefix, path, lineno):
    if not line.startswith(prefix):
        raise TumblerError(f"{path}, line {lineno}: expected '{prefix}', found {line[:60]!r}")


def _read_snapshot(header, next_line, path, lineno):
    _expect(header, "ITEM: TIMESTEP", path, lineno())
    timestep = _parse(next_line, int, path, lineno, "a timestep")
    line = next_line()
    time = None
    if line.startswith("ITEM: TIME"):
        time = _parse(next_line, float, path, lineno, "a time")
        line = next_line()
    _expect(line, "ITEM: NUMBER OF ATOMS", path, lineno())
    n_atoms = _parse(next_line, int, path, lineno, "an atom count")
    line = next_line()
    _expect(line, "ITEM: BOX BOUNDS", path, lineno())
    triclinic = "xy" in line.split()
    box = np.array([[float(v) for v in next_line().split()[:2]] for _ in range(3)])
    line = next_line()
    _expect(line, "ITEM: ATOMS", path, lineno())
    columns = line.split()[2:]
    rows = [next_line() for _ in range(n_atoms)]
    try:
        table = np.loadtxt(rows, ndmin=2) if n_atoms else np.empty((0, len(columns)))
    except ValueError as exc:
        raise TumblerError(f"{path}, near line {lineno()}: atom table of timestep {timestep} "
                           f"is malformed ({exc})") from None
    if table.shape[1] != len(columns):
        raise TumblerError(f"{path}, near line {lineno()}: timestep {timestep} has "
                           f"{table.shape[1]} values per atom but the header names "
                           f"{len(columns)} columns")
    return DumpSnapshot(timestep, time, box, columns, table, extra={"triclinic": triclinic})


def _parse(next_line, kind, path, lineno, what):
    text = next_line()
    try:
        return kind(text.split()[0])
    except (ValueError, IndexError):
        raise TumblerError(f"{path}, line {lineno()}: expected {what}, found {text[:60]!r}") \
            from None


def _positions(snap: DumpSnapshot, path) -> np.ndarray:
    cols = snap.columns
    for names in (("xu", "yu", "zu"), ("x", "y", "z")):
        if all(n in cols for n in names):
            return snap.table[:, [cols.index(n) for n in names]]
    if all(n in cols for n in ("xs", "ys", "zs")):
        if snap.extra.get("triclinic"):
            raise TumblerError(f"{path}: scaled coordinates in a triclinic box are not supported; "
                               f"dump x y z or xu yu zu")
        lo, hi = snap.box[:, 0], snap.box[:, 1]
        return lo + snap.table[:, [cols.index(n) for n in ("xs", "ys", "zs")]] * (hi - lo)
    raise TumblerError(f"{path}, line {snap.line}: the ATOMS columns {cols} hold no positions "
                       f"(need x y z, xu yu zu or xs ys zs)")


def import_dumps(dump_paths, out_path, metadata: TrackMetadata, *, timestep_s=None,
                 time_scale_s=1.0, axis_map: AxisMap = AxisMap(), rotating_frame=False,
                 ids=None, types=None, chunk_snapshots=512, progress=True):
    """Convert dumps into a track file, one track ``p<id>`` per selected particle.

    The particles present in every snapshot of the first chunk are stored as one track
    set, ``atoms`` (track-file format 3: one dataset per column, shared ``t`` and
    ``frame``); one that is missing from a later snapshot (an atom deleted) has that
    sample lost (NaN, :data:`tumblerlab.trackfile.FLAG_LOST`). Particles that appear
    later (inserted) are tracks of their own. Readers see the same tracks either way.

    Parameters
    ----------
    dump_paths : sequence of path
        Dump files (plain or ``.gz``), read in the order given; timesteps must
        increase within each. A file that starts at or before the last timestep
        already read (a run continued from a restart file, whose dump repeats the
        steps after the restart point) has those snapshots skipped: the earlier
        file's are kept, with a warning when more than the restart snapshot repeats.
    out_path : path
        Track file to write.
    metadata : TrackMetadata
        The case (source is normally "simulation"). If the dump has a
        ``radius`` or ``diameter`` column, each track's ``tracer_diameter_m``
        is taken from it.
    timestep_s : float, optional
        Integration time step [s]; time = timestep x step. Needed unless the
        dump has ``ITEM: TIME``.
    time_scale_s : float
        Seconds per dump time unit (for ``ITEM: TIME``).
    axis_map : AxisMap
        Dump coordinates -> tumbler frame.
    rotating_frame : bool
        True if the dump's coordinates turn with the tumbler (a simulation run
        in the rotating frame with rotating gravity); positions are then turned
        back by ``omega t`` into the tumbler frame.
    ids, types : sequence of int, optional
        Keep only these atom ids / types (default: every atom).
    chunk_snapshots : int
        Snapshots buffered before each append.

    Returns
    -------
    dict
        ``{"snapshots": n, "tracks": n, "samples": n, "truncated": bool,
        "overlapping_snapshots": n}`` (snapshots skipped as repeats of earlier steps).
    """
    from tqdm import tqdm

    dump_paths = [Path(p) for p in dump_paths]
    if not dump_paths:
        raise TumblerError("no dump files given")
    id_filter = None if ids is None else np.array(sorted(int(i) for i in ids), np.int64)
    type_filter = None if types is None else np.array(sorted(int(t) for t in types), np.int64)
    summary = {"snapshots": 0, "tracks": 0, "samples": 0, "truncated": False,
               "overlapping_snapshots": 0}
    last_step = None
    writer = TrackWriter(out_path, file_metadata=metadata)
    out = _TrackSink(writer)
    buffered: list[_Sample] = []
    bar = tqdm(desc="import", unit=" snapshots", disable=not progress)
    try:
        for path in dump_paths:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", DumpWarning)
                kept_here, overlap = 0, []
                for snap in read_dump(path):
                    if last_step is not None and snap.timestep <= last_step:
                        if kept_here == 0:   # a continued run re-dumping steps already read
                            overlap.append(snap.timestep)
                            continue
                        raise TumblerError(f"{path}, line {snap.line}: timestep {snap.timestep} "
                                           f"goes back (previous {last_step}); give the dumps "
                                           f"in time order")
                    last_step = snap.timestep
                    kept_here += 1
                    buffered.append(_sample(snap, path, metadata, timestep_s, time_scale_s,
                                            axis_map, rotating_frame, id_filter, type_filter))
                    summary["snapshots"] += 1
                    bar.update()
                    if len(buffered) == chunk_snapshots:
                        summary["samples"] += out.write(buffered)
                        buffered = []
            for w in caught:
                summary["truncated"] = True
                warnings.warn(w.message, DumpWarning, stacklevel=2)
            if overlap and kept_here == 0 and overlap != [last_step]:
                raise TumblerError(f"{path}: every snapshot (timesteps {overlap[0]}-"
                                   f"{overlap[-1]}) lies at or before timestep {last_step} of "
                                   f"the dumps before it; give the dumps in time order")
            if len(overlap) > 1:
                warnings.warn(f"{path}: its first {len(overlap)} snapshots (timesteps "
                              f"{overlap[0]}-{overlap[-1]}) repeat timesteps the dumps before it "
                              f"hold (a run continued from a restart file); the earlier ones "
                              f"were kept", DumpWarning, stacklevel=2)
            summary["overlapping_snapshots"] += len(overlap)
        if buffered:
            summary["samples"] += out.write(buffered)
    finally:
        bar.close()
        writer.close()
    summary["tracks"] = out.n_tracks
    if summary["snapshots"] == 0:
        raise TumblerError(f"{dump_paths[0]}: no complete snapshot found")
    return summary


@dataclass
class _Sample:
    """One snapshot's selected particles, sorted by id, in the tumbler frame (SI)."""

    t_s: float
    step: int
    ids: np.ndarray                      # (k,) int64, increasing
    pos_m: np.ndarray                    # (k, 3)
    vel_m_s: np.ndarray | None           # (k, 3)
    diameter_m: np.ndarray | None        # (k,)
    where: str


def _sample(snap, path, metadata, timestep_s, time_scale_s, axis_map, rotating_frame,
            id_filter, type_filter) -> _Sample:
    cols = snap.columns
    where = f"{path}, line {snap.line}"
    if "id" not in cols:
        raise TumblerError(f"{where}: the ATOMS columns {cols} have no 'id'")
    if snap.time is not None:
        t = snap.time * time_scale_s
    elif timestep_s is not None:
        t = snap.timestep * timestep_s
    else:
        raise TumblerError(f"{path}: the dump has no 'ITEM: TIME'; give the integration "
                           f"time step (--timestep-s)")
    ids = snap.table[:, cols.index("id")].astype(np.int64)
    keep = np.ones(len(ids), bool)
    if id_filter is not None:
        keep &= np.isin(ids, id_filter)
    if type_filter is not None:
        if "type" not in cols:
            raise TumblerError(f"{where}: selection by type needs a 'type' column")
        keep &= np.isin(snap.table[:, cols.index("type")].astype(np.int64), type_filter)
    order = np.flatnonzero(keep)[np.argsort(ids[keep], kind="stable")]
    if np.any(np.diff(ids[order]) == 0):
        raise TumblerError(f"{where}: atom ids repeat within the snapshot")
    pos = axis_map.apply(_positions(snap, path)[order])
    if rotating_frame:
        pos = frame.from_rotating_frame(pos, t, metadata.omega_rad_s)
    vel = None
    if all(c in cols for c in ("vx", "vy", "vz")):
        v_dump = snap.table[order][:, [cols.index(c) for c in ("vx", "vy", "vz")]]
        vel = axis_map.scale_m * v_dump @ axis_map.matrix().T
        if rotating_frame:
            vel = frame.from_rotating_frame(vel, t, metadata.omega_rad_s)
            vel += frame.solid_body_velocity(pos, metadata.omega_rad_s)
    diam = None
    if "radius" in cols:
        diam = 2 * axis_map.scale_m * snap.table[order, cols.index("radius")]
    elif "diameter" in cols:
        diam = axis_map.scale_m * snap.table[order, cols.index("diameter")]
    return _Sample(t, snap.timestep, ids[order], pos, vel, diam, where)


class _TrackSink:
    """Writes buffered snapshots: the first chunk's steady particles as the set ``atoms``,
    the others one track each."""

    SET = "atoms"

    def __init__(self, writer: TrackWriter):
        self.writer = writer
        self.set_ids = None              # ids of the set's tracks, in its (name) order
        self.has_vel = None
        self.single: set[int] = set()    # particles stored as tracks of their own

    @property
    def n_tracks(self) -> int:
        return (0 if self.set_ids is None else self.set_ids.size) + len(self.single)

    def write(self, samples) -> int:
        """Append the samples; returns how many particle samples were written."""
        if self.has_vel is None:
            self.has_vel = samples[0].vel_m_s is not None
        for s in samples:
            if (s.vel_m_s is not None) != self.has_vel:
                raise TumblerError(f"{s.where}: the ATOMS columns change within the dump "
                                   f"(vx, vy, vz {'missing' if self.has_vel else 'added'})")
        if self.set_ids is None:
            self._create_set(samples)
        n = self._append_set(samples) if self.set_ids.size else 0
        return n + self._append_single(samples)

    def _create_set(self, samples):
        steady = samples[0].ids
        for s in samples[1:]:
            steady = np.intersect1d(steady, s.ids, assume_unique=True)
        names = np.array([f"p{i}" for i in steady], dtype=object)
        order = np.argsort(names, kind="stable")
        self.set_ids = steady[order]
        if not self.set_ids.size:
            return
        first = samples[0]
        per_track = {}
        if first.diameter_m is not None:
            per_track["tracer_diameter_m"] = first.diameter_m[np.searchsorted(first.ids,
                                                                              self.set_ids)]
        columns = ["flags", "frame"] + (["vx", "vy", "vz"] if self.has_vel else [])
        self.writer.create_set(self.SET, list(names[order]), per_track=per_track,
                               columns=columns, shared_columns=["frame"],
                               chunk_samples=min(max(len(samples), 64), 4096))

    def _append_set(self, samples) -> int:
        k, m = len(samples), self.set_ids.size
        pos = np.full((k, m, 3), np.nan)
        vel = np.full((k, m, 3), np.nan) if self.has_vel else None
        flags = np.full((k, m), FLAG_LOST, np.uint8)
        for r, s in enumerate(samples):
            at = np.searchsorted(s.ids, self.set_ids).clip(max=max(s.ids.size - 1, 0))
            here = s.ids[at] == self.set_ids if s.ids.size else np.zeros(m, bool)
            pos[r, here] = s.pos_m[at[here]]
            flags[r, here] = 0
            if vel is not None:
                vel[r, here] = s.vel_m_s[at[here]]
        cols = dict(t=np.array([s.t_s for s in samples]),
                    frame=np.array([s.step for s in samples], np.int64),
                    x=pos[..., 0], y=pos[..., 1], z=pos[..., 2], flags=flags)
        if vel is not None:
            cols.update(vx=vel[..., 0], vy=vel[..., 1], vz=vel[..., 2])
        self.writer.append_set(self.SET, **cols)
        return int(np.count_nonzero(flags == 0))

    def _append_single(self, samples) -> int:
        rows: dict[int, list] = {}
        for s in samples:
            other = ~np.isin(s.ids, self.set_ids, assume_unique=True)
            for k in np.flatnonzero(other):
                rows.setdefault(int(s.ids[k]), []).append((s, k))
        batch = {}
        for pid, picks in rows.items():
            name = f"p{pid}"
            if pid not in self.single:
                s0, k0 = picks[0]
                over = ({} if s0.diameter_m is None
                        else {"tracer_diameter_m": float(s0.diameter_m[k0])})
                self.writer.create_track(name, over, columns=["frame"] + (
                    ["vx", "vy", "vz"] if self.has_vel else []), flush=False,
                    chunk_samples=min(max(len(picks), 64), 4096))
                self.single.add(pid)
            pos = np.array([s.pos_m[k] for s, k in picks])
            cols = dict(t=np.array([s.t_s for s, _ in picks]), x=pos[:, 0], y=pos[:, 1],
                        z=pos[:, 2], frame=np.array([s.step for s, _ in picks], np.int64))
            if self.has_vel:
                vel = np.array([s.vel_m_s[k] for s, k in picks])
                cols.update(vx=vel[:, 0], vy=vel[:, 1], vz=vel[:, 2])
            batch[name] = cols
        if batch:
            self.writer.append_many(batch)
        return sum(len(p) for p in rows.values())
