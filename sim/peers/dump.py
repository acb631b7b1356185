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
imports with memory bounded by ``chunk_snapshots`` x tracked particles.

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
from tumblerlab.trackfile import TrackMetadata, TrackWriter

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
    id_filter = None if ids is None else set(int(i) for i in ids)
    type_filter = None if types is None else set(int(t) for t in types)
    buffers: dict[int, list] = {}
    summary = {"snapshots": 0, "tracks": 0, "samples": 0, "truncated": False,
               "overlapping_snapshots": 0}
    last_step = None
    writer = TrackWriter(out_path, file_metadata=metadata)
    created: set[int] = set()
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
                    _buffer_snapshot(snap, path, buffers, metadata, timestep_s, time_scale_s,
                                     axis_map, rotating_frame, id_filter, type_filter)
                    summary["snapshots"] += 1
                    bar.update()
                    if summary["snapshots"] % chunk_snapshots == 0:
                        summary["samples"] += _flush(writer, buffers, created)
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
        summary["samples"] += _flush(writer, buffers, created)
    finally:
        bar.close()
        writer.close()
    summary["tracks"] = len(created)
    if summary["snapshots"] == 0:
        raise TumblerError(f"{dump_paths[0]}: no complete snapshot found")
    return summary


def _buffer_snapshot(snap, path, buffers, metadata, timestep_s, time_scale_s, axis_map,
                     rotating_frame, id_filter, type_filter):
    cols = snap.columns
    if "id" not in cols:
        raise TumblerError(f"{path}, line {snap.line}: the ATOMS columns {cols} have no 'id'")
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
        keep &= np.isin(ids, list(id_filter))
    if type_filter is not None:
        if "type" not in cols:
            raise TumblerError(f"{path}, line {snap.line}: selection by type needs a 'type' column")
        keep &= np.isin(snap.table[:, cols.index("type")].astype(np.int64), list(type_filter))
    pos = axis_map.apply(_positions(snap, path)[keep])
    if rotating_frame:
        pos = frame.from_rotating_frame(pos, t, metadata.omega_rad_s)
    vel = None
    if all(c in cols for c in ("vx", "vy", "vz")):
        v_dump = snap.table[keep][:, [cols.index(c) for c in ("vx", "vy", "vz")]]
        vel = axis_map.scale_m * v_dump @ axis_map.matrix().T
        if rotating_frame:
            vel = frame.from_rotating_frame(vel, t, metadata.omega_rad_s)
            vel += frame.solid_body_velocity(pos, metadata.omega_rad_s)
    diam = None
    if "radius" in cols:
        diam = 2 * axis_map.scale_m * snap.table[keep, cols.index("radius")]
    elif "diameter" in cols:
        diam = axis_map.scale_m * snap.table[keep, cols.index("diameter")]
    for k, pid in enumerate(ids[keep]):
        row = (t, snap.timestep, pos[k], None if vel is None else vel[k],
               None if diam is None else diam[k])
        buffers.setdefault(int(pid), []).append(row)


def _flush(writer, buffers, created) -> int:
    """Append every particle's buffered samples in one batch; returns the samples written.

    A particle's track is created at its first flush, with an HDF5 chunk as long as that
    first batch (64 to 4096 samples): an import of a few hundred snapshots is then about
    the size of its data, not one 4096-sample chunk per column per particle.
    """
    n = 0
    batch = {}
    for pid, rows in buffers.items():
        if not rows:
            continue
        name = f"p{pid}"
        has_vel = rows[0][3] is not None
        if pid not in created:
            over = {} if rows[0][4] is None else {"tracer_diameter_m": float(rows[0][4])}
            writer.create_track(name, over, columns=["frame"] + (["vx", "vy", "vz"] if has_vel
                                                                 else []),
                                flush=False, chunk_samples=min(max(len(rows), 64), 4096))
            created.add(pid)
        pos = np.array([r[2] for r in rows])
        cols = dict(t=np.array([r[0] for r in rows]), x=pos[:, 0], y=pos[:, 1], z=pos[:, 2],
                    frame=np.array([r[1] for r in rows], np.int64))
        if has_vel:
            vel = np.array([r[3] for r in rows])
            cols.update(vx=vel[:, 0], vy=vel[:, 1], vz=vel[:, 2])
        batch[name] = cols
        n += len(rows)
        rows.clear()
    if batch:
        writer.append_many(batch)
    return n
