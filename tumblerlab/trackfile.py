"""The track file: tracer paths in the tumbler frame, in HDF5.

This is the one data contract between the packages: :mod:`tracking` and
:mod:`sim` write it, :mod:`compare` reads it, and ``tumbler import`` brings
other engines' output into it. The layout is documented in
``docs/trackfile.md`` and versioned by :data:`FORMAT_VERSION`.

Layout (version 3)
------------------
::

    /                          attrs: format = "tumblerlab-track",
                                      format_version = 3,
                                      + file-level metadata (defaults for every track)
    /tracks/<name>/            a track stored alone: group, attrs: per-track metadata
                                      (overrides the file's), n_samples = samples committed
    /tracks/<name>/t           float64 (n,)  time [s], strictly increasing
    /tracks/<name>/x, y, z     float64 (n,)  position [m], tumbler frame
    /tracks/<name>/<optional>  see OPTIONAL_COLUMNS, or a float column with a
                                      ``unit`` attribute
    /sets/<set>/               tracks sampled at one set of times (a simulation's
                                      tracked particles): attrs: metadata shared by the
                                      set's tracks, n_samples
    /sets/<set>/names          bytes (m,)  the tracks' names, strictly increasing
    /sets/<set>/t              float64 (n,)  time [s], shared
    /sets/<set>/x, y, z        float64 (n, m)  position [m]; column j is track j's
    /sets/<set>/<optional>     (n,) shared by the set (e.g. frame) or (n, m)
    /sets/<set>/meta/<field>   (m,)  metadata that differs between the set's tracks

Every reader (:func:`read_track`, :func:`iter_tracks`, :func:`list_tracks`,
:func:`time_spans`) returns a set's tracks exactly as tracks stored alone: a set is a
storage layout, not a different kind of track. A file of 61,586 tracked beds writes one
dataset per column instead of 61,586 groups (26 kB of HDF5 overhead each).

Datasets are chunked and resizable; :class:`TrackWriter` appends in chunks
and flushes after each append, then raises ``n_samples``. A reader trusts
only the first ``n_samples`` rows, so a producer killed between two appends
leaves a readable file holding every committed sample.

Version 2 adds integrity: every dataset carries an HDF5 fletcher32 checksum and
the file is written with HDF5 1.8+ object headers, which checksum the metadata
(attributes) too, so a flipped bit anywhere is an error on reading, not a
silently different number. Version 1 files (no checksums) and version 2 files (no
sets) are still read.

Positions may be NaN only where ``flags`` has the :data:`FLAG_LOST` bit; a
finite position must lie within the tumbler radius plus
:data:`RADIUS_MARGIN_FRACTION` of it (a measurement may scatter past the wall,
a wrong radius or a damaged sample may not). The reader refuses a file that breaks
this; the writer refuses, before writing, samples that would.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import sys
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Iterator, Mapping

import numpy as np

from ._version import __version__
from .errors import TrackFileError

if TYPE_CHECKING:     # pandas is imported where a track is read (0.5 s a process)
    import pandas as pd

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "FLAG_LOST",
    "FLAG_INTERPOLATED",
    "FLAG_LOW_CONFIDENCE",
    "REQUIRED_COLUMNS",
    "OPTIONAL_COLUMNS",
    "TrackMetadata",
    "Track",
    "TrackWriter",
    "write_track",
    "list_tracks",
    "read_track",
    "read_tracks",
    "iter_tracks",
    "read_metadata",
    "time_spans",
    "TrackSet",
    "list_sets",
    "read_set",
    "committed_counts",
]

FORMAT_NAME = "tumblerlab-track"
FORMAT_VERSION = 3
#: Versions this module reads: 1 (no checksums), 2 (fletcher32 on every dataset) and
#: 3 (track sets: many tracks of one time base, one 2-D dataset per column).
READABLE_VERSIONS = (1, 2, 3)
#: A finite position must satisfy ``|p| <= (1 + RADIUS_MARGIN_FRACTION) * tumbler_radius_m``:
#: a tracked position may scatter past the wall by its measurement error (a few mm in a
#: tumbler of several cm), a simulated one by a wall-particle radius; a sample beyond this
#: is a damaged file, a wrong unit or a wrong radius in the metadata.
RADIUS_MARGIN_FRACTION = 0.25
#: HDF5 object-header versions with metadata checksums (HDF5 >= 1.8 reads them).
_LIBVER = ("v108", "latest")

#: ``flags`` bit: the tracer was not found in this sample; x, y, z are NaN.
FLAG_LOST = 1
#: ``flags`` bit: the position was interpolated, not measured.
FLAG_INTERPOLATED = 2
#: ``flags`` bit: measured, but with a poor fit (see the uncertainty columns).
FLAG_LOW_CONFIDENCE = 4

REQUIRED_COLUMNS = ("t", "x", "y", "z")
_REQUIRED_UNITS = {"t": "s", "x": "m", "y": "m", "z": "m"}

#: Optional per-sample columns with their dtype and unit.
OPTIONAL_COLUMNS = {
    "frame": (np.int64, "1"),       # image frame index or simulation step
    "sigma_x": (np.float64, "m"),   # one-sigma uncertainty of x
    "sigma_y": (np.float64, "m"),
    "sigma_z": (np.float64, "m"),
    "flags": (np.uint8, "1"),       # bit set of FLAG_*
    "vx": (np.float64, "m/s"),
    "vy": (np.float64, "m/s"),
    "vz": (np.float64, "m/s"),
}

_NAME_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")
_CHUNK = 4096
#: Target size of one HDF5 chunk of a track set's 2-D column [bytes].
_SET_CHUNK_BYTES = 1 << 20


@dataclass
class TrackMetadata:
    """What a comparison needs to know about a track, in SI units.

    Parameters
    ----------
    source : {"experiment", "simulation"}
        Where the path comes from.
    wall_kind : {"smooth", "rough"}
        Tumbler wall: geometrically smooth, or a monolayer of fixed particles.
    wall_particle_diameter_m : float
        Diameter of the wall particles [m]; 0 for a smooth wall.
    tumbler_radius_m : float
        Inner radius of the spherical tumbler [m].
    fill_fraction : float
        Volume fill fraction of the bed, in (0, 1).
    omega_rad_s : float
        Rotation rate [rad/s], positive about ``+x``.
    bed_particle_diameter_m, bed_particle_density_kg_m3 : float
        Mean bed-particle diameter [m] and density [kg/m^3].
    tracer_diameter_m, tracer_density_kg_m3 : float
        The tracked particle's diameter [m] and density [kg/m^3].
    label : str
        Short human label of the case (e.g. "smooth, experiment").
    producer : str
        The program that wrote the track (e.g. "tumblerlab.sim").
    package_version : str
        Version of the producer.
    config_text : str
        Full text of the configuration that produced the track.
    created_utc : str
        ISO 8601 creation time.
    extra : dict
        Further scalar metadata (str, int, float), kept as is.
    """

    source: str
    wall_kind: str
    wall_particle_diameter_m: float
    tumbler_radius_m: float
    fill_fraction: float
    omega_rad_s: float
    bed_particle_diameter_m: float
    bed_particle_density_kg_m3: float
    tracer_diameter_m: float
    tracer_density_kg_m3: float
    label: str = ""
    producer: str = "tumblerlab"
    package_version: str = __version__
    config_text: str = ""
    created_utc: str = field(default_factory=lambda: datetime.now(timezone.utc).isoformat())
    extra: dict = field(default_factory=dict)

    def validate(self, where: str = "metadata") -> "TrackMetadata":
        """Check every field; raise :class:`TrackFileError` naming the bad one."""
        if self.source not in ("experiment", "simulation"):
            raise TrackFileError(f"{where}: 'source' must be 'experiment' or 'simulation'; "
                                 f"got {self.source!r}")
        if self.wall_kind not in ("smooth", "rough"):
            raise TrackFileError(f"{where}: 'wall_kind' must be 'smooth' or 'rough'; "
                                 f"got {self.wall_kind!r}")
        positive = ["tumbler_radius_m", "bed_particle_diameter_m", "bed_particle_density_kg_m3",
                    "tracer_diameter_m", "tracer_density_kg_m3"]
        for name in positive + ["wall_particle_diameter_m", "fill_fraction", "omega_rad_s"]:
            value = getattr(self, name)
            if not isinstance(value, (int, float, np.floating, np.integer)) or \
                    isinstance(value, bool) or not math.isfinite(value):
                raise TrackFileError(f"{where}: '{name}' must be a finite number; got {value!r}")
        for name in positive:
            if getattr(self, name) <= 0:
                raise TrackFileError(f"{where}: '{name}' must be > 0; got {getattr(self, name)}")
        if not 0.0 < self.fill_fraction < 1.0:
            raise TrackFileError(f"{where}: 'fill_fraction' must lie in (0, 1); "
                                 f"got {self.fill_fraction}")
        if self.wall_kind == "smooth" and self.wall_particle_diameter_m != 0:
            raise TrackFileError(f"{where}: a smooth wall has 'wall_particle_diameter_m' = 0; "
                                 f"got {self.wall_particle_diameter_m}")
        if self.wall_kind == "rough" and self.wall_particle_diameter_m <= 0:
            raise TrackFileError(f"{where}: a rough wall needs 'wall_particle_diameter_m' > 0; "
                                 f"got {self.wall_particle_diameter_m}")
        return self

    def to_attrs(self) -> dict:
        """Flat dict of HDF5-storable attributes (``extra`` as ``extra.<key>``)."""
        out = {}
        for f in dataclasses.fields(self):
            if f.name == "extra":
                continue
            out[f.name] = getattr(self, f.name)
        for key, value in self.extra.items():
            out[f"extra.{key}"] = value
        return out

    @classmethod
    def from_attrs(cls, attrs: Mapping, where: str = "metadata") -> "TrackMetadata":
        """Build from stored attributes; raise naming the first missing field."""
        kwargs, extra = {}, {}
        names = {f.name: f for f in dataclasses.fields(cls)}
        for key, value in attrs.items():
            if isinstance(value, bytes):
                value = value.decode()
            if isinstance(value, np.generic):
                value = value.item()
            if key.startswith("extra."):
                extra[key[6:]] = value
            elif key in names and key != "extra":
                kwargs[key] = value
        for f in dataclasses.fields(cls):
            required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            if required and f.name not in kwargs:
                raise TrackFileError(f"{where}: metadata field '{f.name}' is missing")
        meta = cls(**kwargs, extra=extra)
        return meta.validate(where)

    @property
    def omega_rpm(self) -> float:
        """Rotation rate in revolutions per minute (for display only)."""
        return self.omega_rad_s * 60.0 / (2 * math.pi)

    def describe(self) -> str:
        """One-line human description of the case."""
        wall = "smooth wall" if self.wall_kind == "smooth" else \
            f"rough wall ({self.wall_particle_diameter_m * 1e3:g} mm)"
        return (f"{self.source}, {wall}, R = {self.tumbler_radius_m:g} m, "
                f"fill {self.fill_fraction:.0%}, {self.omega_rpm:.3g} rpm, "
                f"bed d = {self.bed_particle_diameter_m * 1e3:g} mm, "
                f"tracer d = {self.tracer_diameter_m * 1e3:g} mm")


@dataclass
class Track:
    """One named path: samples as a DataFrame plus its metadata.

    Attributes
    ----------
    name : str
    data : pandas.DataFrame
        Columns ``t`` [s], ``x``, ``y``, ``z`` [m] and any optional columns.
    meta : TrackMetadata
    units : dict
        Unit of every column.
    """

    name: str
    data: pd.DataFrame
    meta: TrackMetadata
    units: dict = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        t = self.data["t"].to_numpy()
        return float(t[-1] - t[0]) if len(t) > 1 else 0.0

    @property
    def sample_rate_hz(self) -> float:
        """Median sample rate [Hz] (NaN for fewer than two samples)."""
        t = self.data["t"].to_numpy()
        return float(1.0 / np.median(np.diff(t))) if len(t) > 1 else float("nan")


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise TrackFileError(f"track name {name!r}: use letters, digits, '_', '.', '-' only")
    return name


def _open(path, mode):
    import h5py

    path = Path(path)
    if mode != "r":
        _check_writable(path, mode)
    try:
        if mode == "w":
            return h5py.File(path, mode, libver=_LIBVER)
        return h5py.File(path, mode)
    except OSError as exc:
        if mode != "r":
            raise TrackFileError(f"{path}: cannot write the track file "
                                 f"({_reason(exc)})") from None
        if isinstance(exc, FileNotFoundError):
            raise TrackFileError(f"{path}: no such file") from None
        raise TrackFileError(f"{path}: not a readable HDF5 track file ({_reason(exc)})") from None


def _reason(exc) -> str:
    """The short cause of an OSError (h5py's messages span several clauses)."""
    if getattr(exc, "errno", None):
        return os.strerror(exc.errno)
    return " ".join(str(exc).split())


def _check_writable(path: Path, mode: str):
    """Refuse, in one line, a target that cannot be written, before anything is opened."""
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise TrackFileError(f"{path}: cannot write the track file (it is a folder)")
    if parent.exists() and not parent.is_dir():
        raise TrackFileError(f"{path}: cannot write the track file ({parent} is a file, "
                             f"not a folder)")
    if not parent.is_dir():
        raise TrackFileError(f"{path}: cannot write the track file (folder {parent} "
                             f"does not exist)")
    if path.exists() and not os.access(path, os.W_OK):
        raise TrackFileError(f"{path}: cannot write the track file (the file is read-only)")
    if not path.exists() and not os.access(parent, os.W_OK | os.X_OK):
        raise TrackFileError(f"{path}: cannot write the track file (folder {parent} "
                             f"is not writable)")


@contextmanager
def _damage_as_error(path, where=None):
    """Turn HDF5's errors on a damaged file (bad checksum, broken header) into one line."""
    try:
        yield
    except TrackFileError:
        raise
    except (OSError, KeyError, RuntimeError, ValueError) as exc:
        raise TrackFileError(f"{where or path}: damaged HDF5 file ({_reason(exc)})") from None


class TrackWriter:
    """Write tracks to a track file, in chunks, flushing after every append.

    Parameters
    ----------
    path : str or Path
        File to write.
    mode : {"w", "a"}
        ``"w"`` creates (truncating), ``"a"`` appends to an existing track file.
    file_metadata : TrackMetadata, optional
        Case metadata shared by every track in the file; per-track metadata
        given to :meth:`create_track` overrides it field by field.

    Examples
    --------
    >>> with TrackWriter("run.h5", file_metadata=meta) as w:   # doctest: +SKIP
    ...     w.create_track("tracer0")
    ...     w.append("tracer0", t=t, x=x, y=y, z=z)
    """

    def __init__(self, path, mode: str = "w", file_metadata: TrackMetadata | None = None):
        if mode not in ("w", "a"):
            raise ValueError("mode must be 'w' or 'a'")
        self.path = Path(path)
        if file_metadata is not None:   # before opening: "w" would truncate an existing file
            file_metadata.validate(f"{self.path}: file metadata")
        self._file = _open(self.path, mode)
        root = self._file.attrs
        if mode == "w" or "format" not in root:
            root["format"] = FORMAT_NAME
            root["format_version"] = FORMAT_VERSION
        else:
            try:
                _check_format(self._file, self.path)
            except TrackFileError:
                self._file.close()
                raise
        if file_metadata is not None:
            for key, value in file_metadata.to_attrs().items():
                root[key] = value
        self._tracks = self._file.require_group("tracks")
        self._root_attrs = dict(root)
        self._columns: dict[str, tuple] = {}
        self._groups: dict = {}
        self._last_t: dict[str, float] = {}
        self._members: dict | None = None
        self._file.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        """Flush and close the file."""
        if self._file is not None:
            self._file.flush()
            self._file.close()
            self._file = None

    def create_track(self, name: str, metadata: TrackMetadata | Mapping | None = None,
                     columns=(), column_units: Mapping[str, str] | None = None, *,
                     flush: bool = True, chunk_samples: int | None = None):
        """Create an empty track.

        Parameters
        ----------
        name : str
            Track name (letters, digits, ``_ . -``).
        metadata : TrackMetadata or mapping, optional
            Full metadata, or a mapping of fields that override the file's
            (e.g. ``{"tracer_diameter_m": 3e-3}``). The effective metadata must
            validate.
        columns : sequence of str
            Optional columns beyond t, x, y, z (see :data:`OPTIONAL_COLUMNS`);
            any other name needs a unit in ``column_units`` and is float64.
        column_units : mapping, optional
            Unit of each extra column.
        flush : bool
            Flush the file now (pass False when creating many tracks at once,
            then call :meth:`flush`).
        chunk_samples : int, optional
            HDF5 chunk length of the columns (default 4096); a file of many
            short tracks is much smaller with short chunks.
        """
        _check_name(name)
        tracks = self._tracks
        if name in tracks or name in self._set_members():
            raise TrackFileError(f"{self.path}: track '{name}' already exists")
        where = f"{self.path}: track '{name}'"
        spec = _column_spec(columns, column_units, where)
        attrs = self._override_attrs(metadata, where)
        TrackMetadata.from_attrs({**self._root_attrs, **attrs}, where)
        group = tracks.create_group(name)
        for key, value in attrs.items():
            group.attrs[key] = value
        group.attrs["n_samples"] = 0
        for col, (dtype, unit) in spec.items():
            ds = group.create_dataset(col, shape=(0,), maxshape=(None,), dtype=dtype,
                                      chunks=(int(chunk_samples or _CHUNK),), fletcher32=True)
            ds.attrs["unit"] = unit
        self._columns[name] = tuple(spec)
        self._groups[name] = group
        if flush:
            self._file.flush()

    def flush(self):
        """Flush the file (everything created or appended so far is committed)."""
        self._file.flush()

    def append(self, name: str, **columns):
        """Append samples to a track and flush.

        Every column of the track must be given, each a 1-D array of the same
        length; ``t`` must continue strictly increasing.
        """
        self.append_many({name: columns})

    def append_many(self, batch: Mapping[str, Mapping]):
        """Append samples to several tracks with two flushes in all.

        Parameters
        ----------
        batch : mapping
            Track name -> mapping of columns, as for :meth:`append`.

        Notes
        -----
        All data are written and flushed before any track's ``n_samples`` is
        raised (then flushed again), so a kill at any moment leaves every track
        at a committed length.
        """
        pending = []
        for name, columns in batch.items():
            n_new = self._write(name, columns)
            if n_new:
                pending.append((name, n_new))
        if not pending:
            return
        self._file.flush()
        for name, n_new in pending:
            group = self._group(name)
            group.attrs["n_samples"] = int(group.attrs["n_samples"]) + n_new
        self._file.flush()

    def _write(self, name: str, columns: Mapping) -> int:
        """Write samples past the committed length; return how many."""
        group = self._group(name)
        expected = self._columns.get(name) or tuple(k for k in group.keys())
        missing = [c for c in expected if c not in columns]
        unknown = [c for c in columns if c not in expected]
        if missing or unknown:
            raise TrackFileError(f"{self.path}: track '{name}': append needs exactly the columns "
                                 f"{sorted(expected)}; missing {missing}, unknown {unknown}")
        arrays = {c: np.atleast_1d(np.asarray(v)) for c, v in columns.items()}
        lengths = {a.shape for a in arrays.values()}
        if len(lengths) != 1 or len(next(iter(lengths))) != 1:
            raise TrackFileError(f"{self.path}: track '{name}': columns must be 1-D arrays of "
                                 f"one length; got shapes { {c: a.shape for c, a in arrays.items()} }")
        t = arrays["t"].astype(float)
        n_new = t.size
        if n_new == 0:
            return 0
        n_old = _n_samples(group.attrs, f"{self.path}: track '{name}'")
        last = self._last_t.get(name)
        if last is None and n_old > 0:
            last = float(group["t"][n_old - 1])
        if np.any(~np.isfinite(t)) or np.any(np.diff(t) <= 0) or (last is not None and t[0] <= last):
            raise TrackFileError(f"{self.path}: track '{name}': 't' must be finite and strictly "
                                 f"increasing across appends")
        self._check_inside(f"track '{name}'", group, arrays, t, n_old)
        for col, arr in arrays.items():
            ds = group[col]
            ds.resize((n_old + n_new,))
            ds[n_old:] = arr.astype(ds.dtype, copy=False)
        self._last_t[name] = float(t[-1])
        return n_new

    def _check_inside(self, what, group, arrays, t, n_old, set_group=None):
        """Refuse samples beyond the tumbler radius plus the reader's margin, before writing.

        The same limit as the reader's (:data:`RADIUS_MARGIN_FRACTION`), so nothing is
        written that would be refused when read. NaN positions (lost samples) pass.
        ``what`` names the track, or the set ``set_group`` whose 2-D columns are checked.
        """
        radius = group.attrs.get("tumbler_radius_m", self._root_attrs.get("tumbler_radius_m"))
        try:
            limit = (1.0 + RADIUS_MARGIN_FRACTION) * float(radius)
        except (TypeError, ValueError):     # no radius to check against (validated elsewhere)
            return
        x, y, z = (np.asarray(arrays[c], dtype=float) for c in ("x", "y", "z"))
        with np.errstate(invalid="ignore"):
            r = np.sqrt(x * x + y * y + z * z)
            outside = r > limit
        if np.any(outside):
            idx = tuple(int(v) for v in np.argwhere(outside)[0])
            i = idx[0]
            if set_group is not None:
                what = f"{what}, track '{_set_names(set_group, what)[idx[1]]}'"
            raise TrackFileError(
                f"{self.path}: {what}: sample {n_old + i} (t = {t[i]:g} s) at "
                f"({x[idx]:.6g}, {y[idx]:.6g}, {z[idx]:.6g}) m lies {r[idx]:.6g} m from the "
                f"centre, outside the tumbler (tumbler_radius_m = {float(radius):g} m + "
                f"{RADIUS_MARGIN_FRACTION:.0%}); {int(outside.sum())} sample(s) outside, "
                f"nothing written: a wrong unit or a wrong radius")

    def _group(self, name):
        group = self._groups.get(name)
        if group is None:
            try:
                group = self._groups[name] = self._tracks[name]
            except KeyError:
                raise TrackFileError(f"{self.path}: no track '{name}'; create it first") from None
        return group


    def _override_attrs(self, metadata, where) -> dict:
        """Metadata given as a TrackMetadata (validated) or as a mapping of overrides."""
        if isinstance(metadata, TrackMetadata):
            return metadata.validate(where).to_attrs()
        return dict(metadata or {})

    def _set_members(self) -> dict:
        """Track name -> set name, over the sets in the file (read once)."""
        if self._members is None:
            self._members = {}
            for set_name, g in self._file.get("sets", {}).items():
                for n in _set_names(g, f"{self.path}: set '{set_name}'"):
                    self._members[n] = set_name
        return self._members

    # ------------------------------------------------------------ track sets
    def create_set(self, name: str, track_names, metadata: TrackMetadata | Mapping | None = None,
                   per_track: Mapping[str, np.ndarray] | None = None, columns=(),
                   shared_columns=(), column_units: Mapping[str, str] | None = None, *,
                   chunk_samples: int | None = None):
        """Create an empty set of tracks sampled at the same times.

        A set stores each column as one 2-D dataset, ``(n_samples, n_tracks)``, so a
        simulation that tracks tens of thousands of particles writes one dataset per
        column instead of a group per particle; every reader of this module returns a
        set's tracks exactly as it returns tracks stored alone.

        Parameters
        ----------
        name : str
            Set name (letters, digits, ``_ . -``).
        track_names : sequence of str
            The tracks, strictly increasing (sorted, unique), none already in the file.
        metadata : TrackMetadata or mapping, optional
            Metadata shared by the set's tracks (overrides the file's).
        per_track : mapping of str to array_like, optional
            Metadata fields that differ between tracks, one value per track in
            ``track_names`` order (e.g. ``{"tracer_diameter_m": d}``); override the
            set's. Numeric, or ``extra.<key>`` strings.
        columns : sequence of str
            Optional columns beyond t, x, y, z, as for :meth:`create_track`.
        shared_columns : sequence of str
            Those of ``columns`` that hold one value per sample for the whole set
            (e.g. ``frame``, the simulation step); stored 1-D like ``t``.
        column_units : mapping, optional
            Unit of each extra column.
        chunk_samples : int, optional
            HDF5 chunk length along time (default 4096); the chunk spans as many
            tracks as keep it near 1 MB.
        """
        _check_name(name)
        where = f"{self.path}: set '{name}'"
        sets = self._file.require_group("sets")
        if name in sets:
            raise TrackFileError(f"{where} already exists")
        names = [_check_name(n) for n in track_names]
        if not names:
            raise TrackFileError(f"{where}: a set needs at least one track")
        if any(a >= b for a, b in zip(names, names[1:])):
            raise TrackFileError(f"{where}: track names must be strictly increasing "
                                 f"(sorted and unique)")
        existing = set(self._tracks.keys())
        taken = [n for n in names if n in existing or n in self._set_members()]
        if taken:
            raise TrackFileError(f"{where}: track '{taken[0]}' already exists")
        spec = _column_spec(columns, column_units, where)
        shared = {"t", *shared_columns}
        if not shared <= set(spec) or shared & {"x", "y", "z"}:
            raise TrackFileError(f"{where}: shared columns {sorted(shared - {'t'})} must be "
                                 f"optional columns of the set")
        attrs = self._override_attrs(metadata, where)
        per_track = _per_track_columns(per_track, len(names), where)
        _validate_set_metadata({**self._root_attrs, **attrs}, per_track, names, where)
        group = sets.create_group(name)
        self._file.attrs["format_version"] = FORMAT_VERSION   # a reader without sets refuses
        for key, value in attrs.items():
            group.attrs[key] = value
        group.attrs["n_samples"] = 0
        width = max(len(n) for n in names)
        group.create_dataset("names", data=np.array(names, dtype=f"S{width}"),
                             fletcher32=True)
        meta = group.create_group("meta")
        for key, values in per_track.items():
            meta.create_dataset(key, data=values, fletcher32=True)
        c = int(chunk_samples or _CHUNK)
        c_tracks = max(1, min(len(names), _SET_CHUNK_BYTES // (8 * c)))
        for col, (dtype, unit) in spec.items():
            if col in shared:
                ds = group.create_dataset(col, shape=(0,), maxshape=(None,), dtype=dtype,
                                          chunks=(c,), fletcher32=True)
            else:
                ds = group.create_dataset(col, shape=(0, len(names)),
                                          maxshape=(None, len(names)), dtype=dtype,
                                          chunks=(c, c_tracks), fletcher32=True)
            ds.attrs["unit"] = unit
        for n in names:
            self._set_members()[n] = name
        self._file.flush()

    def append_set(self, name: str, **columns):
        """Append samples to every track of a set and commit them (two flushes).

        ``t`` and the set's shared columns are 1-D, ``(k,)``; every other column is
        ``(k, n_tracks)``, column ``j`` the samples of the set's track ``j``.
        """
        where = f"{self.path}: set '{name}'"
        try:
            group = self._file["sets"][name]
        except KeyError:
            raise TrackFileError(f"{where} does not exist; create it first") from None
        n_tracks = len(group["names"])
        expected = [c for c in group.keys() if c not in ("names", "meta")]
        missing = [c for c in expected if c not in columns]
        unknown = [c for c in columns if c not in expected]
        if missing or unknown:
            raise TrackFileError(f"{where}: append needs exactly the columns {sorted(expected)}; "
                                 f"missing {missing}, unknown {unknown}")
        arrays = {c: np.asarray(v) for c, v in columns.items()}
        t = np.atleast_1d(arrays["t"]).astype(float)
        k = t.size
        for col, a in arrays.items():
            shape = (k,) if group[col].ndim == 1 else (k, n_tracks)
            if a.shape != shape:
                raise TrackFileError(f"{where}: column '{col}' has shape {a.shape}; expected "
                                     f"{shape}")
        if k == 0:
            return
        n_old = _n_samples(group.attrs, where)
        last = float(group["t"][n_old - 1]) if n_old else None
        if np.any(~np.isfinite(t)) or np.any(np.diff(t) <= 0) or \
                (last is not None and t[0] <= last):
            raise TrackFileError(f"{where}: 't' must be finite and strictly increasing "
                                 f"across appends")
        self._check_inside(f"set '{name}'", group, arrays, t, n_old, set_group=group)
        for col, a in arrays.items():
            ds = group[col]
            ds.resize((n_old + k,) + ds.shape[1:])
            ds[n_old:] = a.astype(ds.dtype, copy=False)
        self._file.flush()
        group.attrs["n_samples"] = n_old + k
        self._file.flush()

    def set_names(self) -> list[str]:
        """Names of the track sets in the file."""
        return sorted(self._file.get("sets", {}).keys())

    def truncate(self, counts: Mapping):
        """Cut the file back to committed counts (:func:`committed_counts`).

        Tracks and sets absent from ``counts`` are deleted; the others keep their first
        ``n`` samples. Used by a simulation resumed from a checkpoint.
        """
        keep_tracks = dict(counts.get("tracks", {}))
        keep_sets = dict(counts.get("sets", {}))
        for name in list(self._tracks.keys()):
            if name not in keep_tracks:
                del self._tracks[name]
                continue
            group, n = self._tracks[name], int(keep_tracks[name])
            for col in group.keys():
                group[col].resize((n,))
            group.attrs["n_samples"] = n
        sets = self._file.get("sets", {})
        for name in list(sets.keys()):
            if name not in keep_sets:
                del sets[name]
                continue
            group, n = sets[name], int(keep_sets[name])
            for col in group.keys():
                if col not in ("names", "meta"):
                    group[col].resize((n,) + group[col].shape[1:])
            group.attrs["n_samples"] = n
        self._groups, self._last_t, self._columns, self._members = {}, {}, {}, None
        self._file.flush()


def _column_spec(columns, column_units, where) -> dict:
    """Dtype and unit of t, x, y, z and each optional column."""
    column_units = dict(column_units or {})
    spec = {col: (np.float64, _REQUIRED_UNITS[col]) for col in REQUIRED_COLUMNS}
    for col in columns:
        if col in REQUIRED_COLUMNS:
            continue
        if col in OPTIONAL_COLUMNS:
            spec[col] = OPTIONAL_COLUMNS[col]
        elif col in column_units:
            _check_name(col)
            spec[col] = (np.float64, column_units[col])
        else:
            raise TrackFileError(f"{where}: column '{col}' is not a known optional column "
                                 f"and has no unit in column_units")
    return spec


def _per_track_columns(per_track, n_tracks, where) -> dict:
    """Per-track metadata as 1-D arrays of length ``n_tracks``, checked."""
    out = {}
    for key, values in (per_track or {}).items():
        a = np.asarray(values)
        if a.shape != (n_tracks,):
            raise TrackFileError(f"{where}: per-track metadata '{key}' has shape {a.shape}; "
                                 f"expected ({n_tracks},), one value per track")
        if a.dtype.kind == "U":
            a = a.astype("S")
        if a.dtype.kind not in "biufS":
            raise TrackFileError(f"{where}: per-track metadata '{key}' has dtype {a.dtype}; "
                                 f"expected numbers or strings")
        out[key] = a
    return out


def _validate_set_metadata(attrs, per_track, names, where):
    """Every track's effective metadata must validate.

    The rules are bounds and equalities on each field, so the tracks holding each
    per-track field's smallest and largest value (a NaN is the smallest: ``argmin``
    finds it) and each distinct string decide them all; those are validated in full.
    """
    rows = {0}
    for values in per_track.values():
        if values.dtype.kind == "S":
            rows.update(np.unique(values, return_index=True)[1].tolist())
        else:
            rows.update((int(np.argmin(values)), int(np.argmax(values))))
    for j in sorted(rows):
        row = {k: _scalar(v[j]) for k, v in per_track.items()}
        TrackMetadata.from_attrs({**attrs, **row}, f"{where}: track '{names[j]}'")


def _set_names(group, where) -> list[str]:
    """The track names of a set, checked."""
    if "names" not in group:
        raise TrackFileError(f"{where}: dataset 'names' is missing")
    try:
        raw = group["names"][()]
    except OSError as exc:
        raise TrackFileError(f"{where}: dataset 'names' cannot be read (file damaged: "
                             f"{_reason(exc)})") from None
    return [n.decode() if isinstance(n, bytes) else str(n) for n in np.atleast_1d(raw)]


def write_track(path, name: str, data, metadata: TrackMetadata, mode: str = "w",
                column_units: Mapping[str, str] | None = None):
    """Write one whole track (a DataFrame or a mapping of columns) to ``path``."""
    pd = sys.modules.get("pandas")    # a DataFrame needs pandas imported: not imported for it
    if pd is not None and isinstance(data, pd.DataFrame):
        cols = {c: data[c].to_numpy() for c in data.columns}
    else:
        cols = {c: np.asarray(v) for c, v in data.items()}
    with TrackWriter(path, mode=mode) as w:
        w.create_track(name, metadata, columns=[c for c in cols if c not in REQUIRED_COLUMNS],
                       column_units=column_units)
        w.append(name, **cols)


# ---------------------------------------------------------------- reading

def _check_format(f, path):
    fmt = f.attrs.get("format")
    if isinstance(fmt, bytes):
        fmt = fmt.decode()
    if fmt != FORMAT_NAME:
        raise TrackFileError(f"{path}: not a tumblerlab track file (attribute 'format' is {fmt!r}, "
                             f"expected {FORMAT_NAME!r})")
    version = f.attrs.get("format_version")
    if isinstance(version, np.generic):
        version = version.item()
    if version is None or isinstance(version, bool) or version not in READABLE_VERSIONS:
        raise TrackFileError(f"{path}: track format version {version} is not supported "
                             f"(this tumblerlab {__version__} reads versions "
                             f"{', '.join(map(str, READABLE_VERSIONS))})")
    if "tracks" not in f:
        raise TrackFileError(f"{path}: group '/tracks' is missing")


def _catalog(f, path) -> dict:
    """Track name -> the name of the set holding it (None for a track stored alone)."""
    catalog = {name: None for name in f["tracks"].keys()}
    for set_name, group in f.get("sets", {}).items():
        for name in _set_names(group, f"{path}: set '{set_name}'"):
            if name in catalog:
                other = "a track group" if catalog[name] is None else f"set '{catalog[name]}'"
                raise TrackFileError(f"{path}: track '{name}' is stored twice, in set "
                                     f"'{set_name}' and in {other} (file damaged)")
            catalog[name] = set_name
    return catalog


def list_tracks(path) -> list[str]:
    """Names of the tracks in a file (alone or in sets), in sorted order."""
    with _open(path, "r") as f, _damage_as_error(path):
        _check_format(f, path)
        return sorted(_catalog(f, path))


def list_sets(path) -> dict[str, list[str]]:
    """The file's track sets: set name -> its track names (empty for a file without)."""
    with _open(path, "r") as f, _damage_as_error(path):
        _check_format(f, path)
        return {name: _set_names(g, f"{path}: set '{name}'")
                for name, g in sorted(f.get("sets", {}).items())}


def read_metadata(path, name: str | None = None) -> TrackMetadata:
    """Metadata of one track (default: the only or first track)."""
    with _open(path, "r") as f, _damage_as_error(path):
        _check_format(f, path)
        catalog = _catalog(f, path)
        name = _pick(catalog, path, name)
        if catalog[name] is not None:
            return _SetReader(f, path, catalog[name], dict(f.attrs)).metadata(name)
        attrs = dict(f.attrs)
        attrs.update(f["tracks"][name].attrs)
        attrs.pop("n_samples", None)
        return TrackMetadata.from_attrs(attrs, f"{path}: track '{name}'")


def _pick(catalog, path, name):
    names = sorted(catalog)
    if not names:
        raise TrackFileError(f"{path}: the file holds no tracks")
    if name is None:
        return names[0]
    if name not in catalog:
        raise TrackFileError(f"{path}: no track '{name}' (tracks: {', '.join(names[:10])}"
                             f"{', ...' if len(names) > 10 else ''})")
    return name


def _n_samples(group_attrs, where) -> int:
    """The committed length, checked: a non-negative integer."""
    if "n_samples" not in group_attrs:
        raise TrackFileError(f"{where}: attribute 'n_samples' is missing")
    n = group_attrs["n_samples"]
    if isinstance(n, bytes):
        n = n.decode(errors="replace")
    if isinstance(n, np.ndarray) and n.shape == ():
        n = n[()]
    if isinstance(n, np.generic):
        n = n.item()
    if isinstance(n, bool) or not isinstance(n, int):
        raise TrackFileError(f"{where}: attribute 'n_samples' is {n!r}; expected a "
                             f"non-negative integer (file damaged)")
    if n < 0:
        raise TrackFileError(f"{where}: attribute 'n_samples' is {int(n)}; expected a "
                             f"non-negative integer (file damaged)")
    return int(n)


def _read_column(ds, n, where, col):
    """The first ``n`` values; a checksum failure names the samples it spoils."""
    try:
        return ds[:n]
    except OSError as exc:
        chunk = (ds.chunks or (max(n, 1),))[0]
        for start in range(0, n, chunk):
            try:
                ds[start:min(start + chunk, n)]
            except OSError:
                raise TrackFileError(f"{where}: column '{col}', samples {start}.."
                                     f"{min(start + chunk, n) - 1} cannot be read (file "
                                     f"damaged: {_reason(exc)})") from None
        raise TrackFileError(f"{where}: column '{col}' cannot be read ({_reason(exc)})") from None


def _check_column(group, col, n, where, ndim=(1,)):
    """The dataset of column ``col``: present, of an allowed rank, long enough, right dtype."""
    if col not in group:
        raise TrackFileError(f"{where}: required column '{col}' is missing")
    ds = group[col]
    if not hasattr(ds, "dtype"):
        raise TrackFileError(f"{where}: '{col}' is a group, expected a column")
    if ds.ndim not in ndim:
        raise TrackFileError(f"{where}: column '{col}' must be {' or '.join(f'{d}-D' for d in ndim)}; "
                             f"has shape {ds.shape}")
    if ds.shape[0] < n:
        raise TrackFileError(f"{where}: column '{col}' holds {ds.shape[0]} samples but "
                             f"n_samples says {n} (file damaged)")
    expected_dtype = OPTIONAL_COLUMNS.get(col, (np.float64, None))[0]
    kind = np.dtype(expected_dtype).kind
    if ds.dtype.kind != kind and not (kind in "iu" and ds.dtype.kind in "iu"):
        raise TrackFileError(f"{where}: column '{col}' has dtype {ds.dtype}, expected "
                             f"{np.dtype(expected_dtype)}")
    return ds


def _unit(ds) -> str:
    unit = ds.attrs.get("unit", "")
    return unit.decode() if isinstance(unit, bytes) else str(unit)


def _read_group(f, path, name, file_attrs=None) -> Track:
    group = f["tracks"][name]
    where = f"{path}: track '{name}'"
    attrs = dict(f.attrs) if file_attrs is None else dict(file_attrs)
    group_attrs = dict(group.attrs)
    attrs.update(group_attrs)
    n = _n_samples(group_attrs, where)
    meta = TrackMetadata.from_attrs({k: v for k, v in attrs.items() if k != "n_samples"}, where)
    data, units = {}, {}
    for col in list(REQUIRED_COLUMNS) + sorted(set(group.keys()) - set(REQUIRED_COLUMNS)):
        ds = _check_column(group, col, n, where)
        data[col] = _read_column(ds, n, where, col)
        units[col] = _unit(ds)
    _validate_samples(data, where, meta)
    import pandas as pd

    return Track(name=name, data=pd.DataFrame(data), meta=meta, units=units)


class _SetReader:
    """Reads the tracks of one set, a block of tracks at a time.

    The shared columns (``t`` and e.g. ``frame``) are read once; the 2-D columns in
    blocks of whole chunks across tracks, so iterating over a set of tens of thousands of
    tracks reads each chunk once.
    """

    #: A block's size: about this many values per 2-D column.
    BLOCK_VALUES = 1 << 20

    def __init__(self, f, path, set_name, file_attrs):
        group = f["sets"][set_name]
        self.path, self.where = path, f"{path}: set '{set_name}'"
        self.names = _set_names(group, self.where)
        self.index = {name: j for j, name in enumerate(self.names)}
        set_attrs = dict(group.attrs)
        self.n = _n_samples(set_attrs, self.where)
        set_attrs.pop("n_samples")
        self.attrs = {**dict(file_attrs), **set_attrs}
        m = len(self.names)
        self.per_track = {}
        for key, ds in group.get("meta", {}).items():
            if ds.shape != (m,):
                raise TrackFileError(f"{self.where}: per-track metadata '{key}' has shape "
                                     f"{ds.shape}; expected ({m},) (file damaged)")
            self.per_track[key] = _read_column(ds, m, self.where, f"meta/{key}")
        cols = [c for c in group.keys() if c not in ("names", "meta")]
        self.shared, self.wide, self.units = {}, {}, {}
        for col in list(REQUIRED_COLUMNS) + sorted(set(cols) - set(REQUIRED_COLUMNS)):
            ndim = (1,) if col == "t" else (2,) if col in ("x", "y", "z") else (1, 2)
            ds = _check_column(group, col, self.n, self.where, ndim)
            if ds.ndim == 2 and ds.shape[1] != m:
                raise TrackFileError(f"{self.where}: column '{col}' has {ds.shape[1]} tracks; "
                                     f"expected {m} (file damaged)")
            self.units[col] = _unit(ds)
            if ds.ndim == 1:
                self.shared[col] = _read_column(ds, self.n, self.where, col)
            else:
                self.wide[col] = ds
        width = next(iter(self.wide.values())).chunks[1] if self.wide else 1
        self.block_tracks = max(width, self.BLOCK_VALUES // max(self.n, 1) // width * width)
        self._block = (0, 0, {})
        row0 = {key: _scalar(values[0]) for key, values in self.per_track.items()}
        self.base = TrackMetadata.from_attrs({**self.attrs, **row0},
                                             f"{path}: track '{self.names[0]}'")
        _validate_times(self.shared["t"], self.where)

    def metadata(self, name) -> TrackMetadata:
        """The track's metadata: the set's, updated with its per-track fields."""
        j = self.index[name]
        changes, extra = {}, None
        for key, values in self.per_track.items():
            if key.startswith("extra."):
                extra = dict(self.base.extra) if extra is None else extra
                extra[key[6:]] = _scalar(values[j])
            elif key in _METADATA_FIELDS:
                changes[key] = _scalar(values[j])
        if extra is not None:
            changes["extra"] = extra
        meta = dataclasses.replace(self.base, **changes)
        return meta.validate(f"{self.path}: track '{name}'") if changes else meta

    def track(self, name, whole_block=True) -> Track:
        """One track, validated; its block of tracks read (and kept) if not yet."""
        j = self.index[name]
        j0, j1, block = self._block
        if not j0 <= j < j1:
            j0 = j - j % self.block_tracks if whole_block else j
            j1 = min(len(self.names), j0 + self.block_tracks) if whole_block else j + 1
            block = {col: self._read_block(ds, col, j0, j1) for col, ds in self.wide.items()}
            self._validate_block(block, j0)
            self._block = (j0, j1, block)
        data = {col: self.shared[col] if col in self.shared
                else np.ascontiguousarray(block[col][:, j - j0]) for col in self.units}
        import pandas as pd

        return Track(name=name, data=pd.DataFrame(data, copy=False),
                     meta=self.metadata(name), units=dict(self.units))

    def _read_block(self, ds, col, j0, j1):
        try:
            return ds[:self.n, j0:j1]
        except OSError as exc:
            raise TrackFileError(f"{self.where}: column '{col}', tracks {self.names[j0]}.."
                                 f"{self.names[j1 - 1]} cannot be read (file damaged: "
                                 f"{_reason(exc)})") from None

    def _validate_block(self, block, j0):
        """Positions of a block of tracks: NaN only where lost, inside the tumbler."""
        t = self.shared["t"]
        flags = block.get("flags", self.shared.get("flags"))
        lost = np.zeros((self.n, 1), bool) if flags is None else \
            (np.asarray(flags).astype(np.int64) & FLAG_LOST) != 0
        if lost.ndim == 1:
            lost = lost[:, None]
        for col in ("x", "y", "z"):
            bad = ~np.isfinite(block[col]) & ~lost
            if np.any(bad):
                i, k = (int(v) for v in np.argwhere(bad)[0])
                raise TrackFileError(f"{self.path}: track '{self.names[j0 + k]}': column "
                                     f"'{col}' is NaN at sample {i} (t = {t[i]:g} s) without "
                                     f"the 'lost' flag")
        limit = (1.0 + RADIUS_MARGIN_FRACTION) * self.base.tumbler_radius_m
        x, y, z = block["x"], block["y"], block["z"]
        with np.errstate(invalid="ignore"):
            r = np.sqrt(x * x + y * y + z * z)
            outside = r > limit
        if np.any(outside):
            i, k = (int(v) for v in np.argwhere(outside)[0])
            raise TrackFileError(
                f"{self.path}: track '{self.names[j0 + k]}': sample {i} (t = {t[i]:g} s): "
                f"the position ({x[i, k]:.6g}, {y[i, k]:.6g}, {z[i, k]:.6g}) m lies "
                f"{r[i, k]:.6g} m from the centre, outside the tumbler (tumbler_radius_m = "
                f"{self.base.tumbler_radius_m:g} m + {RADIUS_MARGIN_FRACTION:.0%}); "
                f"{int(outside.sum())} sample(s) outside: a damaged sample, a wrong unit "
                f"or a wrong radius")


_METADATA_FIELDS = {f.name for f in dataclasses.fields(TrackMetadata)} - {"extra"}


def _scalar(value):
    """A stored value as a Python scalar (bytes decoded)."""
    if isinstance(value, bytes):
        return value.decode()
    return value.item() if isinstance(value, np.generic) else value


def _validate_times(t, where):
    """Times must be finite and strictly increasing."""
    if np.any(~np.isfinite(t)):
        i = int(np.argmax(~np.isfinite(t)))
        raise TrackFileError(f"{where}: column 't' is {t[i]} at sample {i}; expected finite "
                             f"times")
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0))
        raise TrackFileError(f"{where}: column 't' is not strictly increasing at sample {i + 1} "
                             f"({t[i]:.9g} s, then {t[i + 1]:.9g} s)")


def _validate_samples(data, where, meta=None):
    t = data["t"]
    _validate_times(t, where)
    lost = np.zeros(t.shape, bool)
    if "flags" in data:
        lost = (data["flags"].astype(np.int64) & FLAG_LOST) != 0
    for col in ("x", "y", "z"):
        bad = ~np.isfinite(data[col]) & ~lost
        if np.any(bad):
            i = int(np.argmax(bad))
            raise TrackFileError(f"{where}: column '{col}' is NaN at sample {i} "
                                 f"(t = {t[i]:g} s) without the 'lost' flag")
    if meta is not None and len(t):
        limit = (1.0 + RADIUS_MARGIN_FRACTION) * meta.tumbler_radius_m
        with np.errstate(invalid="ignore"):
            r = np.sqrt(data["x"] ** 2 + data["y"] ** 2 + data["z"] ** 2)
            outside = r > limit
        if np.any(outside):
            i = int(np.argmax(outside))
            col = max(("x", "y", "z"), key=lambda c: abs(data[c][i]))
            raise TrackFileError(
                f"{where}: column '{col}' at sample {i} (t = {t[i]:g} s): the position "
                f"({data['x'][i]:.6g}, {data['y'][i]:.6g}, {data['z'][i]:.6g}) m lies "
                f"{r[i]:.6g} m from the centre, outside the tumbler (tumbler_radius_m = "
                f"{meta.tumbler_radius_m:g} m + {RADIUS_MARGIN_FRACTION:.0%}); "
                f"{int(outside.sum())} sample(s) outside: a damaged sample, a wrong unit "
                f"or a wrong radius")


def read_track(path, name: str | None = None) -> Track:
    """Read and validate one track (default: the first by name).

    Raises
    ------
    TrackFileError
        Naming the file, the track and the field, if anything is missing,
        malformed, damaged (a checksum fails), of an unknown version, NaN
        without the lost flag, or outside the tumbler.
    """
    with _open(path, "r") as f, _damage_as_error(path):
        _check_format(f, path)
        catalog = _catalog(f, path)
        name = _pick(catalog, path, name)
        if catalog[name] is not None:
            reader = _SetReader(f, path, catalog[name], dict(f.attrs))
            return reader.track(name, whole_block=False)
        return _read_group(f, path, name)


def iter_tracks(path) -> Iterator[Track]:
    """Yield every track of a file in name order, one at a time.

    Tracks stored in sets are read a block of tracks at a time (a few tens of MB), so
    a file of tens of thousands of tracks streams without holding them all.
    """
    with _open(path, "r") as f:
        with _damage_as_error(path):
            _check_format(f, path)
            file_attrs = dict(f.attrs)          # read once, not once per track
            catalog = _catalog(f, path)
        readers = {}
        for name in sorted(catalog):
            set_name = catalog[name]
            with _damage_as_error(path, f"{path}: track '{name}'"):
                if set_name is None:
                    track = _read_group(f, path, name, file_attrs)
                else:
                    if set_name not in readers:
                        readers[set_name] = _SetReader(f, path, set_name, file_attrs)
                    track = readers[set_name].track(name)
            yield track


def read_tracks(path) -> dict[str, Track]:
    """Read every track of a file into a dict keyed by name."""
    return {tr.name: tr for tr in iter_tracks(path)}


def _span(ds, n, where):
    first, last = (float(ds[0]), float(ds[n - 1])) if n else (math.nan, math.nan)
    if n and not (math.isfinite(first) and math.isfinite(last) and first <= last):
        raise TrackFileError(f"{where}: column 't' runs from {first} to {last} s")
    return first, last, n


def time_spans(path) -> dict[str, tuple[float, float, int]]:
    """First and last time [s] and sample count of every track, without reading the tracks.

    Reads two values per track (per set for the tracks of a set), so it answers "how far
    did this run get" without reading the samples (4.5 s for a file of 7,698 tracks of 81
    samples stored alone, where reading them all takes about 40 s); the samples themselves
    are not validated (use :func:`read_track` for that).

    Returns
    -------
    dict
        ``{name: (t_first_s, t_last_s, n_samples)}`` in name order; a track with no
        samples has NaN times.
    """
    spans = {}
    with _open(path, "r") as f, _damage_as_error(path):
        _check_format(f, path)
        for name, group in f["tracks"].items():
            where = f"{path}: track '{name}'"
            n = _n_samples(group.attrs, where)
            spans[name] = _span(_check_column(group, "t", n, where), n, where)
        for set_name, group in f.get("sets", {}).items():
            where = f"{path}: set '{set_name}'"
            n = _n_samples(group.attrs, where)
            span = _span(_check_column(group, "t", n, where), n, where)
            for name in _set_names(group, where):
                spans[name] = span
    return dict(sorted(spans.items()))


@dataclass
class TrackSet:
    """A set's tracks as arrays (for programs that handle them together).

    Attributes
    ----------
    name : str
    names : list of str
        The tracks, in column order.
    metadata : dict
        The set's metadata attributes (overrides of the file's).
    per_track : dict of str to ndarray
        Metadata that differs between tracks, ``(m,)`` each.
    shared : dict of str to ndarray
        ``t`` [s] and the shared optional columns, ``(n,)`` each.
    columns : dict of str to ndarray
        ``x``, ``y``, ``z`` [m] and the other columns, ``(n, m)`` each.
    units : dict
        Unit of every column.
    """

    name: str
    names: list
    metadata: dict
    per_track: dict
    shared: dict
    columns: dict
    units: dict


def read_set(path, name: str) -> TrackSet:
    """Read and validate one track set whole (see :func:`list_sets`)."""
    with _open(path, "r") as f, _damage_as_error(path):
        _check_format(f, path)
        if name not in f.get("sets", {}):
            raise TrackFileError(f"{path}: no track set '{name}' (sets: "
                                 f"{', '.join(sorted(f.get('sets', {}).keys())) or 'none'})")
        reader = _SetReader(f, path, name, dict(f.attrs))
        columns = {col: reader._read_block(ds, col, 0, len(reader.names))
                   for col, ds in reader.wide.items()}
        reader._validate_block(columns, 0)
        metadata = {k: v for k, v in f["sets"][name].attrs.items() if k != "n_samples"}
        return TrackSet(name=name, names=reader.names, metadata=metadata,
                        per_track=reader.per_track, shared=reader.shared, columns=columns,
                        units=reader.units)


def committed_counts(path) -> dict:
    """Samples committed per track stored alone and per set.

    Returns
    -------
    dict
        ``{"tracks": {name: n}, "sets": {set name: n}}``: what
        :meth:`TrackWriter.truncate` cuts a file back to.
    """
    with _open(path, "r") as f, _damage_as_error(path):
        _check_format(f, path)
        return {"tracks": {name: _n_samples(g.attrs, f"{path}: track '{name}'")
                           for name, g in f["tracks"].items()},
                "sets": {name: _n_samples(g.attrs, f"{path}: set '{name}'")
                         for name, g in f.get("sets", {}).items()}}


def metadata_to_json(meta: TrackMetadata) -> str:
    """Metadata as pretty JSON (used by ``tumbler export``); array attributes (e.g.
    tracking's per-segment ``extra.segment_omega_rad_s``) as lists."""
    return json.dumps(dataclasses.asdict(meta), indent=2,
                      default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v))
