"""The track file: tracer paths in the tumbler frame, in HDF5.

This is the one data contract between the packages: :mod:`tracking` and
:mod:`sim` write it, :mod:`compare` reads it, and ``tumbler import`` brings
other engines' output into it. The layout is documented in
``docs/trackfile.md`` and versioned by :data:`FORMAT_VERSION`.

Layout (version 2)
------------------
::

    /                          attrs: format = "tumblerlab-track",
                                      format_version = 2,
                                      + file-level metadata (defaults for every track)
    /tracks/<name>/            group, attrs: per-track metadata (overrides the file's),
                                      n_samples = samples committed so far
    /tracks/<name>/t           float64 (n,)  time [s], strictly increasing
    /tracks/<name>/x, y, z     float64 (n,)  position [m], tumbler frame
    /tracks/<name>/<optional>  see OPTIONAL_COLUMNS, or a float column with a
                                      ``unit`` attribute

Datasets are chunked and resizable; :class:`TrackWriter` appends in chunks
and flushes after each append, then raises ``n_samples``. A reader trusts
only the first ``n_samples`` rows, so a producer killed between two appends
leaves a readable file holding every committed sample.

Version 2 adds integrity: every dataset carries an HDF5 fletcher32 checksum and
the file is written with HDF5 1.8+ object headers, which checksum the metadata
(attributes) too, so a flipped bit anywhere is an error on reading, not a
silently different number. Version 1 files (no checksums) are still read.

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
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np
import pandas as pd

from ._version import __version__
from .errors import TrackFileError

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
]

FORMAT_NAME = "tumblerlab-track"
FORMAT_VERSION = 2
#: Versions this module reads: 1 (no checksums) and 2 (fletcher32 on every dataset).
READABLE_VERSIONS = (1, 2)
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
        if name in tracks:
            raise TrackFileError(f"{self.path}: track '{name}' already exists")
        column_units = dict(column_units or {})
        spec = {}
        for col in REQUIRED_COLUMNS:
            spec[col] = (np.float64, _REQUIRED_UNITS[col])
        for col in columns:
            if col in REQUIRED_COLUMNS:
                continue
            if col in OPTIONAL_COLUMNS:
                spec[col] = OPTIONAL_COLUMNS[col]
            elif col in column_units:
                _check_name(col)
                spec[col] = (np.float64, column_units[col])
            else:
                raise TrackFileError(f"{self.path}: track '{name}': column '{col}' is not a "
                                     f"known optional column and has no unit in column_units")
        group = tracks.create_group(name)
        if isinstance(metadata, TrackMetadata):
            attrs = metadata.validate(f"{self.path}: track '{name}'").to_attrs()
        else:
            attrs = dict(metadata or {})
        effective = dict(self._root_attrs)
        effective.update(attrs)
        TrackMetadata.from_attrs(effective, f"{self.path}: track '{name}'")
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
        self._check_inside(name, group, arrays, t, n_old)
        for col, arr in arrays.items():
            ds = group[col]
            ds.resize((n_old + n_new,))
            ds[n_old:] = arr.astype(ds.dtype, copy=False)
        self._last_t[name] = float(t[-1])
        return n_new

    def _check_inside(self, name, group, arrays, t, n_old):
        """Refuse samples beyond the tumbler radius plus the reader's margin, before writing.

        The same limit as the reader's (:data:`RADIUS_MARGIN_FRACTION`), so nothing is
        written that would be refused when read. NaN positions (lost samples) pass.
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
            i = int(np.argmax(outside))
            raise TrackFileError(
                f"{self.path}: track '{name}': sample {n_old + i} (t = {t[i]:g} s) at "
                f"({x[i]:.6g}, {y[i]:.6g}, {z[i]:.6g}) m lies {r[i]:.6g} m from the centre, "
                f"outside the tumbler (tumbler_radius_m = {float(radius):g} m + "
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


def write_track(path, name: str, data, metadata: TrackMetadata, mode: str = "w",
                column_units: Mapping[str, str] | None = None):
    """Write one whole track (a DataFrame or a mapping of columns) to ``path``."""
    if isinstance(data, pd.DataFrame):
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


def list_tracks(path) -> list[str]:
    """Names of the tracks in a file, in creation-independent sorted order."""
    with _open(path, "r") as f, _damage_as_error(path):
        _check_format(f, path)
        return sorted(f["tracks"].keys())


def read_metadata(path, name: str | None = None) -> TrackMetadata:
    """Metadata of one track (default: the only or first track)."""
    with _open(path, "r") as f, _damage_as_error(path):
        _check_format(f, path)
        name = _pick(f, path, name)
        attrs = dict(f.attrs)
        attrs.update(f["tracks"][name].attrs)
        return TrackMetadata.from_attrs(attrs, f"{path}: track '{name}'")


def _pick(f, path, name):
    names = sorted(f["tracks"].keys())
    if not names:
        raise TrackFileError(f"{path}: the file holds no tracks")
    if name is None:
        return names[0]
    if name not in f["tracks"]:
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
        if col not in group:
            raise TrackFileError(f"{where}: required column '{col}' is missing")
        ds = group[col]
        if not hasattr(ds, "dtype"):
            raise TrackFileError(f"{where}: '{col}' is a group, expected a column")
        if ds.ndim != 1:
            raise TrackFileError(f"{where}: column '{col}' must be 1-D; has shape {ds.shape}")
        if ds.shape[0] < n:
            raise TrackFileError(f"{where}: column '{col}' holds {ds.shape[0]} samples but "
                                 f"n_samples says {n} (file damaged)")
        expected_dtype = OPTIONAL_COLUMNS.get(col, (np.float64, None))[0]
        kind = np.dtype(expected_dtype).kind
        if ds.dtype.kind != kind and not (kind in "iu" and ds.dtype.kind in "iu"):
            raise TrackFileError(f"{where}: column '{col}' has dtype {ds.dtype}, expected "
                                 f"{np.dtype(expected_dtype)}")
        data[col] = _read_column(ds, n, where, col)
        unit = ds.attrs.get("unit", "")
        units[col] = unit.decode() if isinstance(unit, bytes) else str(unit)
    _validate_samples(data, where, meta)
    return Track(name=name, data=pd.DataFrame(data), meta=meta, units=units)


def _validate_samples(data, where, meta=None):
    t = data["t"]
    if np.any(~np.isfinite(t)):
        i = int(np.argmax(~np.isfinite(t)))
        raise TrackFileError(f"{where}: column 't' is {t[i]} at sample {i}; expected finite "
                             f"times")
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0))
        raise TrackFileError(f"{where}: column 't' is not strictly increasing at sample {i + 1} "
                             f"({t[i]:.9g} s, then {t[i + 1]:.9g} s)")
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
        return _read_group(f, path, _pick(f, path, name))


def iter_tracks(path) -> Iterator[Track]:
    """Yield every track of a file in name order, one at a time."""
    with _open(path, "r") as f:
        with _damage_as_error(path):
            _check_format(f, path)
            file_attrs = dict(f.attrs)          # read once, not once per track
            names = sorted(f["tracks"].keys())
        for name in names:
            with _damage_as_error(path, f"{path}: track '{name}'"):
                track = _read_group(f, path, name, file_attrs)
            yield track


def read_tracks(path) -> dict[str, Track]:
    """Read every track of a file into a dict keyed by name."""
    return {tr.name: tr for tr in iter_tracks(path)}


def time_spans(path) -> dict[str, tuple[float, float, int]]:
    """First and last time [s] and sample count of every track, without reading the tracks.

    Reads two values per track, so it answers "how far did this run get" without reading
    the samples (4.5 s for a file of 7,698 tracks of 81 samples, where reading them all
    takes about 40 s); the samples themselves are not validated (use :func:`read_track`
    for that).

    Returns
    -------
    dict
        ``{name: (t_first_s, t_last_s, n_samples)}`` in name order; a track with no
        samples has NaN times.
    """
    spans = {}
    with _open(path, "r") as f, _damage_as_error(path):
        _check_format(f, path)
        for name in sorted(f["tracks"].keys()):
            group = f["tracks"][name]
            where = f"{path}: track '{name}'"
            n = _n_samples(group.attrs, where)
            if "t" not in group:
                raise TrackFileError(f"{where}: required column 't' is missing")
            ds = group["t"]
            if ds.ndim != 1 or ds.shape[0] < n:
                raise TrackFileError(f"{where}: column 't' holds {ds.shape} samples but "
                                     f"n_samples says {n} (file damaged)")
            first, last = (float(ds[0]), float(ds[n - 1])) if n else (math.nan, math.nan)
            if n and not (math.isfinite(first) and math.isfinite(last) and first <= last):
                raise TrackFileError(f"{where}: column 't' runs from {first} to {last} s")
            spans[name] = (first, last, n)
    return spans


def metadata_to_json(meta: TrackMetadata) -> str:
    """Metadata as pretty JSON (used by ``tumbler export``); array attributes (e.g.
    tracking's per-segment ``extra.segment_omega_rad_s``) as lists."""
    return json.dumps(dataclasses.asdict(meta), indent=2,
                      default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v))
