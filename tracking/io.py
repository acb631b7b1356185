"""Lazy readers of X-ray recordings: memory stays bounded by a few frames.

Every reader is a :class:`FrameSource`: ``len(src)`` frames of one
``src.shape`` (rows, cols) and ``src.dtype``, read one at a time by
``src.read(i)`` or as a window by ``src.read_window(i, r0, r1, c0, c1)``.
A frame that cannot be decoded raises :class:`FrameReadError` (the pipeline
flags that frame lost and goes on); a frame of another shape or dtype raises
:class:`~tumblerlab.errors.TumblerError` naming the frame.

Supported inputs
----------------
- multi-page TIFF (8, 12 or 16 bit; memory-mapped when uncompressed and
  contiguous, page by page otherwise);
- a folder of TIFF or PNG frames (sorted by name);
- AVI/MP4 and other videos through OpenCV (converted to grey);
- an HDF5 dataset ``file.h5`` (the only 3-D dataset) or ``file.h5:/path``.

Per-frame timestamps (``src.timestamps_s``, the start of each frame's exposure,
seconds from any origin) come from, first found: a CSV named by the caller, a CSV
beside the recording (``<recording>.timestamps.csv``: one column of seconds), the
TIFF's own metadata (OME-XML ``Plane DeltaT``, Micro-Manager's per-page
``ElapsedTime-ms``, or a per-page ``DateTime`` tag with a sub-second fraction),
or a video's presentation times (OpenCV ``CAP_PROP_POS_MSEC``).
:func:`dropped_frames` finds the frames a recording lost against its nominal
period. A truncated TIFF whose index of pages (written after the data by
tifffile and ImageJ) is gone is read by scanning its pixel data.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tumblerlab.errors import TumblerError

__all__ = ["FrameSource", "FrameReadError", "open_stack", "read_image", "read_timestamps_csv",
           "attach_timestamps", "dropped_frames", "DroppedFrames"]

_VIDEO = {".avi", ".mp4", ".mov", ".mkv", ".m4v"}
_IMAGE = {".tif", ".tiff", ".png"}
_HDF5 = {".h5", ".hdf5", ".hdf"}


class FrameReadError(TumblerError):
    """One frame could not be decoded (corrupt or truncated)."""


class FrameSource:
    """Base class: a sequence of 2-D frames read lazily.

    Attributes
    ----------
    path : Path
    shape : tuple of int
        ``(rows, cols)`` of every frame.
    dtype : numpy.dtype
    frame_rate_hz : float or None
        From the file when it says.
    exposure_s : float or None
        Exposure per frame [s] when the file says (TIFF description
        ``exposure_s``).
    """

    path: Path
    shape: tuple
    dtype: np.dtype
    frame_rate_hz: float | None = None
    exposure_s: float | None = None
    #: set when the file ends early (truncated): what is wrong, else None
    damaged: str | None = None
    #: start of each frame's exposure [s] (any origin) when known, else None
    timestamps_s: np.ndarray | None = None
    #: where :attr:`timestamps_s` came from (a file, a tag), else None
    timestamps_from: str | None = None

    def __len__(self) -> int:
        raise TypeError("abstract")

    def _read(self, i):
        raise TypeError("abstract")

    def read(self, i: int) -> np.ndarray:
        """Frame ``i`` as a (rows, cols) array of :attr:`dtype`."""
        if not 0 <= i < len(self):
            raise IndexError(f"{self.path}: frame {i} out of range (0..{len(self) - 1})")
        try:
            img = self._read(i)
        except FrameReadError as exc:
            self.unreadable_frames[i] = str(exc)
            raise
        except TumblerError:
            raise
        except Exception as exc:  # a decoder's error on a damaged frame
            msg = f"{self.path}: frame {i} cannot be read ({type(exc).__name__}: {exc})"
            self.unreadable_frames[i] = msg
            raise FrameReadError(msg) from None
        return self._check(i, img)

    @property
    def unreadable_frames(self) -> dict:
        """Frame index -> why it could not be read (naming the file), for every failed read."""
        return self.__dict__.setdefault("_unreadable_frames", {})

    _cached_index = -1
    _cached_frame = None

    def read_window(self, i: int, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """Rows ``r0:r1`` and columns ``c0:c1`` of frame ``i`` (inside the frame).

        Readers that must decode a whole frame keep the last one, so several
        windows of one frame decode it once.
        """
        if self._cached_index != i:
            self._cached_frame = None
            self._cached_frame = self.read(i)
            self._cached_index = i
        return self._cached_frame[r0:r1, c0:c1]

    def _check(self, i, img):
        img = np.asarray(img)
        if img.shape != tuple(self.shape):
            raise TumblerError(f"{self.path}: frame {i} has shape {img.shape}, expected "
                               f"{tuple(self.shape)} like frame 0 (a frame of another recording?)")
        if img.dtype != self.dtype:
            raise TumblerError(f"{self.path}: frame {i} has dtype {img.dtype}, expected "
                               f"{self.dtype} like frame 0")
        return img

    def close(self):
        """Release the file."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self):
        return (f"{type(self).__name__}({str(self.path)!r}, frames={len(self)}, "
                f"shape={self.shape}, dtype={self.dtype})")


def _check_dtype(path, dtype):
    dtype = np.dtype(dtype)
    if dtype.kind not in "uif" or dtype.itemsize > 8:
        raise TumblerError(f"{path}: frames of dtype {dtype} are not supported; expected "
                           f"8, 12 or 16 bit integers (or float)")
    return dtype


class TiffStack(FrameSource):
    """Multi-page TIFF; memory-mapped when the pages are uncompressed and contiguous."""

    def __init__(self, path):
        import tifffile

        import logging

        self.path = Path(path)
        records = []
        handler = logging.Handler()
        handler.emit = records.append
        logger = logging.getLogger("tifffile")
        logger.addHandler(handler)
        try:
            self._tif = tifffile.TiffFile(self.path)
            pages = self._tif.pages
            self._n = len(pages)   # walks the whole chain of pages
            first = pages.first
            self.shape = tuple(first.shape[-2:])
            if len(first.shape) != 2:
                raise TumblerError(f"{self.path}: frame 0 has shape {first.shape}; expected "
                                   f"grey frames (rows, cols)")
            self.dtype = _check_dtype(self.path, first.dtype)
        except TumblerError:
            logger.removeHandler(handler)
            raise
        except Exception as exc:
            logger.removeHandler(handler)
            raise TumblerError(f"{self.path}: not a readable TIFF ({exc})") from None
        problems = [r.getMessage() for r in records if r.levelno >= logging.WARNING]
        try:   # tifffile's own complaints about a damaged file stay in self.damaged
            self._inspect(first, problems)
        finally:
            logger.removeHandler(handler)

    def _inspect(self, first, problems):
        """Frame rate, exposure, timestamps; complete pages of a damaged file."""
        self.frame_rate_hz = _tiff_frame_rate(self._tif)
        self.exposure_s = _tiff_field(self._tif, "exposure_s")
        self._memmap = None
        self._scanned = 0
        n_chain = self._n
        self._n = _complete_pages(self._tif, self._n, self.path.stat().st_size)
        if problems or self._n < n_chain:
            self._scan_pages()
        if problems or self._n < n_chain or self._scanned:
            why = (re.sub(r"^<[^>]*>\s*", "", problems[0]) if problems else
                   "the last page's data ends past the file's end")
            announced = _announced_frames(self._tif)
            of = f" of the {announced} it announces" if announced else ""
            how = (f"its {self._n} complete pages{of} were read by scanning the pixel data "
                   f"(the index of pages is missing or broken)" if self._scanned else
                   f"{self._n} readable pages{of} were read")
            #: why the file ended early (a truncated or damaged file), or None
            self.damaged = f"the TIFF is truncated or damaged ({why}); {how}"
        if self._memmap is None:
            try:
                if first.is_contiguous and first.compression == 1:
                    mm = self._tif.asarray(out="memmap")
                    if mm.ndim == 2:
                        mm = mm[None]
                    if mm.shape[0] == self._n and mm.shape[1:] == self.shape:
                        self._memmap = mm
            except Exception:  # truncated or irregular: fall back to page by page
                self._memmap = None
        ts = _tiff_timestamps(self._tif, self._n) if not self._scanned else None
        if ts is not None:
            self.timestamps_s, self.timestamps_from = ts

    def _scan_pages(self):
        """Memory-map every complete frame of an uncompressed stack whose pixel data
        come before its index of pages (tifffile and ImageJ write them so): when the
        file is cut, the index is lost but the frames before the cut are intact."""
        first = self._tif.pages.first
        if not (first.compression == 1 and first.is_contiguous and not first.is_tiled
                and first.samplesperpixel == 1 and first.bitspersample in (8, 16, 32, 64)
                and first.planarconfig == 1 and first.fillorder == 1 and first.predictor == 1):
            return
        frame_bytes = int(np.prod(self.shape)) * self.dtype.itemsize
        d0 = int(first.dataoffsets[0])
        size = self.path.stat().st_size
        nxt = _next_ifd_offset(self._tif, first)
        if nxt is not None and nxt >= d0 + 2 * frame_bytes:
            end = min(nxt, size)          # the data run up to the second page's index
        elif self._n >= 2 and int(self._tif.pages[1].dataoffsets[0]) == d0 + frame_bytes:
            end = size                    # pages known to follow each other back to back
        else:
            return
        n = (end - d0) // frame_bytes
        if n <= self._n:
            return
        dtype = self.dtype.newbyteorder(self._tif.byteorder)
        self._memmap = np.memmap(self.path, dtype=dtype, mode="r", offset=d0,
                                 shape=(int(n), *self.shape))
        self._scanned = int(n)
        self._n = int(n)

    def __len__(self):
        return self._n

    def _read(self, i):
        if self._memmap is not None:
            return self._memmap[i]
        return self._tif.pages[i].asarray()

    def read_window(self, i, r0, r1, c0, c1):
        if self._memmap is not None and 0 <= i < self._n:
            return self._memmap[i, r0:r1, c0:c1]
        return super().read_window(i, r0, r1, c0, c1)

    def close(self):
        self._memmap = None
        self._tif.close()


def _tiff_field(tif, key):
    """A number ``key`` of the TIFF's JSON description (tifffile's shaped metadata)."""
    import json

    try:
        meta = tif.shaped_metadata
        if meta and key in meta[0]:
            return float(meta[0][key])
    except Exception:
        pass
    try:
        d = json.loads(tif.pages.first.description)
        if key in d:
            return float(d[key])
    except Exception:
        pass
    return None


def _complete_pages(tif, n, file_size):
    """How many of the first ``n`` pages have all their pixel data inside the file."""
    k = 0
    try:
        p = tif.pages[n - 1]
        ends = np.asarray(p.dataoffsets, np.int64) + np.asarray(p.databytecounts, np.int64)
        if len(ends) and ends.max() <= file_size:
            return n                       # the last page is whole: so are the others
        for k in range(n):
            p = tif.pages[k]
            ends = np.asarray(p.dataoffsets, np.int64) + np.asarray(p.databytecounts, np.int64)
            if len(ends) == 0 or ends.max() > file_size:
                return k
        return n
    except Exception:
        return k


def _next_ifd_offset(tif, page):
    """The offset of the page's successor as its index (IFD) states it, or None."""
    import struct

    t = tif.tiff
    fh = tif.filehandle
    try:
        fh.seek(page.offset)
        ntags = struct.unpack(t.tagnoformat, fh.read(t.tagnosize))[0]
        fh.seek(page.offset + t.tagnosize + ntags * t.tagsize)
        return int(struct.unpack(t.offsetformat, fh.read(t.offsetsize))[0])
    except Exception:
        return None


def _announced_frames(tif):
    """Frames the file says it holds (ImageJ ``images``, tifffile's shape), or None."""
    import json

    try:
        ij = tif.imagej_metadata
        if ij and ij.get("images"):
            return int(ij["images"])
    except Exception:
        pass
    try:
        d = json.loads(tif.pages.first.description)
        if isinstance(d.get("shape"), list) and len(d["shape"]) == 3:
            return int(d["shape"][0])
    except Exception:
        pass
    return None


_OME_UNITS = {"s": 1.0, "ms": 1e-3, "\u00b5s": 1e-6, "us": 1e-6, "ns": 1e-9, "min": 60.0,
              "h": 3600.0}


def _tiff_timestamps(tif, n):
    """Per-frame times [s] from a TIFF's metadata and where they came from, or None.

    Read, first found: OME-XML ``Plane DeltaT`` (with ``DeltaTUnit``), Micro-Manager's
    per-page ``ElapsedTime-ms`` (tag 51123), a per-page ``DateTime`` tag (306) with a
    sub-second fraction (``YYYY:MM:DD HH:MM:SS.ffffff``; whole seconds tell nothing
    at frame rates and are ignored).
    """
    for reader in (_ome_times, _micromanager_times, _datetime_times):
        try:
            out = reader(tif, n)
        except Exception:
            out = None
        if out is not None and len(out[0]) == n:
            return np.asarray(out[0], float), out[1]
    return None


def _ome_times(tif, n):
    import xml.etree.ElementTree as ET

    if not tif.is_ome:
        return None
    root = ET.fromstring(tif.ome_metadata)
    planes = [e for e in root.iter() if e.tag.endswith("}Plane") or e.tag == "Plane"]
    planes = [p for p in planes if p.get("DeltaT") is not None]
    if len(planes) != n:
        return None
    planes.sort(key=lambda p: int(p.get("TheT", 0)))
    t = [float(p.get("DeltaT")) * _OME_UNITS.get(p.get("DeltaTUnit", "s"), 1.0) for p in planes]
    return t, f"{tif.filename}: OME-XML Plane DeltaT"


def _micromanager_times(tif, n):
    tag = tif.pages[0].tags.get(51123)
    if tag is None or not isinstance(tag.value, dict) or "ElapsedTime-ms" not in tag.value:
        return None
    t = [float(tif.pages[k].tags.get(51123).value["ElapsedTime-ms"]) * 1e-3 for k in range(n)]
    return t, f"{tif.filename}: Micro-Manager ElapsedTime-ms (tag 51123)"


def _datetime_times(tif, n):
    from datetime import datetime

    tag = tif.pages[0].tags.get(306)
    if tag is None or "." not in str(tag.value):
        return None
    stamps = [datetime.strptime(str(tif.pages[k].tags.get(306).value).strip(),
                                "%Y:%m:%d %H:%M:%S.%f") for k in range(n)]
    return ([(d - stamps[0]).total_seconds() for d in stamps],
            f"{tif.filename}: per-page DateTime tags (sub-second)")


def _tiff_frame_rate(tif):
    import json

    try:
        meta = tif.shaped_metadata
        if meta and "frame_rate_hz" in meta[0]:
            return float(meta[0]["frame_rate_hz"])
    except Exception:
        pass
    try:
        ij = tif.imagej_metadata
        if ij and ij.get("finterval"):
            return 1.0 / float(ij["finterval"])
        if ij and ij.get("fps"):
            return float(ij["fps"])
    except Exception:
        pass
    try:
        desc = tif.pages.first.description
        d = json.loads(desc)
        if "frame_rate_hz" in d:
            return float(d["frame_rate_hz"])
    except Exception:
        pass
    return None


def _natural_key(p: Path):
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]


class FolderStack(FrameSource):
    """A folder of single-frame TIFF or PNG files, in natural name order."""

    def __init__(self, path):
        self.path = Path(path)
        files = [p for p in self.path.iterdir() if p.suffix.lower() in _IMAGE
                 and not p.stem.lower().endswith(("_flat", "_dark"))]
        if not files:
            raise TumblerError(f"{self.path}: the folder holds no .tif/.tiff/.png frames")
        self.files = sorted(files, key=_natural_key)
        img = read_image(self.files[0])
        if img.ndim != 2:
            raise TumblerError(f"{self.files[0]}: frame 0 has shape {img.shape}; expected grey")
        self.shape, self.dtype = img.shape, _check_dtype(self.files[0], img.dtype)

    def __len__(self):
        return len(self.files)

    def _read(self, i):
        return read_image(self.files[i], frame_error=True, index=i)


def read_image(path, frame_error=False, index=0):
    """One grey image (TIFF, PNG) as an array, unchanged bit depth."""
    path = Path(path)
    if path.suffix.lower() in (".tif", ".tiff"):
        import tifffile

        try:
            img = tifffile.imread(path)
        except Exception as exc:
            err = FrameReadError if frame_error else TumblerError
            raise err(f"{path}: frame {index} cannot be read ({exc})") from None
    else:
        import cv2

        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            err = FrameReadError if frame_error else TumblerError
            raise err(f"{path}: frame {index} cannot be read (not a valid image)")
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else
                               cv2.COLOR_BGRA2GRAY)
    return img


class VideoStack(FrameSource):
    """AVI/MP4 (any OpenCV-readable video), decoded sequentially, converted to grey."""

    def __init__(self, path):
        import cv2

        self.path = Path(path)
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise TumblerError(f"{self.path}: OpenCV cannot open this video")
        self._n = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = float(self._cap.get(cv2.CAP_PROP_FPS))
        self.frame_rate_hz = fps if fps > 0 else None
        self._next = 0
        self._last = None
        ok, img = self._cap.read()
        if not ok:
            raise TumblerError(f"{self.path}: the video has no readable frame")
        img = self._grey(img)
        self.shape, self.dtype = img.shape, img.dtype
        self._cached = (0, img)
        self._next = 1
        if self._n <= 0:
            raise TumblerError(f"{self.path}: the video does not tell its frame count")
        self._pts = None

    @property
    def timestamps_s(self):
        """Presentation time [s] of every frame (``CAP_PROP_POS_MSEC`` after each grab,
        one pass over the video on first use), or None when the video has none (AVI)."""
        if self._pts is None:
            self._pts = self._read_pts()
        return self._pts[0]

    @timestamps_s.setter
    def timestamps_s(self, value):
        self._pts = (value, self._pts[1] if self._pts else None) if value is None else \
            (np.asarray(value, float), self._pts[1] if self._pts else None)

    @property
    def timestamps_from(self):
        if self._pts is None:
            self._pts = self._read_pts()
        return self._pts[1]

    @timestamps_from.setter
    def timestamps_from(self, value):
        if self._pts is None:
            self._pts = (None, None)
        self._pts = (self._pts[0], value)

    def _read_pts(self):
        import cv2

        if self.path.suffix.lower() == ".avi":
            # AVI has no per-frame times (its PTS is i / FPS by construction): skip the pass,
            # which costs about as much as decoding the video
            return None, None
        cap = cv2.VideoCapture(str(self.path))
        pts = []
        try:
            for _ in range(self._n):
                if not cap.grab():
                    break
                pts.append(cap.get(cv2.CAP_PROP_POS_MSEC) * 1e-3)
        finally:
            cap.release()
        if len(pts) != self._n or not np.all(np.isfinite(pts)) or \
                (self._n > 1 and not np.any(np.diff(pts) > 0)):
            return None, None
        return np.asarray(pts, float), f"{self.path}: video presentation times (PTS)"

    @staticmethod
    def _grey(img):
        import cv2

        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img

    def __len__(self):
        return self._n

    def _read(self, i):
        import cv2

        if self._cached[0] == i:
            return self._cached[1]
        if i != self._next:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, i)
        ok, img = self._cap.read()
        self._next = i + 1
        if not ok:
            raise FrameReadError(f"{self.path}: frame {i} cannot be decoded")
        img = self._grey(img)
        self._cached = (i, img)
        return img

    def close(self):
        self._cap.release()


class HDF5Stack(FrameSource):
    """A 3-D HDF5 dataset (frames, rows, cols); ``frame_rate_hz`` from its attributes."""

    def __init__(self, path, dataset=None):
        import h5py

        self.path = Path(path)
        try:
            self._f = h5py.File(self.path, "r")
        except OSError as exc:
            raise TumblerError(f"{self.path}: not a readable HDF5 file ({exc})") from None
        if dataset is None:
            found = []
            self._f.visititems(lambda n, o: found.append(n)
                               if isinstance(o, h5py.Dataset) and o.ndim == 3 else None)
            if len(found) != 1:
                self._f.close()
                raise TumblerError(f"{self.path}: expected exactly one 3-D dataset, found "
                                   f"{found[:5]}; name it as FILE.h5:/path/to/dataset")
            dataset = found[0]
        if dataset not in self._f or self._f[dataset].ndim != 3:
            self._f.close()
            raise TumblerError(f"{self.path}: '{dataset}' is not a 3-D dataset "
                               f"(frames, rows, cols)")
        self._ds = self._f[dataset]
        self.shape = tuple(self._ds.shape[1:])
        self.dtype = _check_dtype(self.path, self._ds.dtype)
        rate = self._ds.attrs.get("frame_rate_hz", self._f.attrs.get("frame_rate_hz"))
        self.frame_rate_hz = float(rate) if rate is not None else None

    def __len__(self):
        return self._ds.shape[0]

    def _read(self, i):
        return self._ds[i]

    def read_window(self, i, r0, r1, c0, c1):
        try:
            return self._ds[i, r0:r1, c0:c1]
        except Exception as exc:
            raise FrameReadError(f"{self.path}: frame {i} cannot be read ({exc})") from None

    def close(self):
        self._f.close()


def read_timestamps_csv(path, n_frames=None) -> np.ndarray:
    """Per-frame times [s] from a CSV of one column of seconds, one row per frame.

    Blank lines and lines starting with ``#`` are skipped, and so is a first line
    that is not a number (a header such as ``t_s``).

    Raises
    ------
    TumblerError
        Naming the file and line for anything else, and for a row count other
        than ``n_frames`` when it is given.
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise TumblerError(f"{path}: cannot read the timestamps ({exc})") from None
    values, header = [], None
    for k, line in enumerate(lines, 1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        if "," in text or ";" in text or "\t" in text:
            raise TumblerError(f"{path}: line {k}: expected one column of seconds; got {text!r}")
        try:
            value = float(text)
        except ValueError:
            if not values and not header:
                header = text                  # a header line such as "t_s"
                continue
            raise TumblerError(f"{path}: line {k}: {text!r} is not a time in seconds") from None
        if not np.isfinite(value):
            raise TumblerError(f"{path}: line {k}: the time must be finite; got {text!r}")
        values.append(value)
    if not values:
        raise TumblerError(f"{path}: no timestamps (expected one column of seconds, "
                           f"one row per frame)")
    if n_frames is not None and len(values) != n_frames:
        raise TumblerError(f"{path}: {len(values)} timestamps but the recording has "
                           f"{n_frames} frames; expected one row per frame")
    return np.asarray(values, float)


def _beside(path: Path) -> Path:
    return path.with_name(path.name + ".timestamps.csv")


def attach_timestamps(src: FrameSource, csv=None) -> FrameSource:
    """Give ``src`` the per-frame timestamps of a CSV (named, else beside it).

    ``csv`` (a path) wins; else ``<recording>.timestamps.csv`` beside the
    recording when it exists; else the file's own times stay (TIFF tags, video
    PTS). A truncated recording may have more rows than readable frames: the
    first ones are used. The times must increase from frame to frame.

    Raises
    ------
    TumblerError
        Naming the file and the frame for a count or an order that does not fit.
    """
    path = Path(csv) if csv is not None else _beside(Path(src.path))
    if csv is not None and not path.exists():
        raise TumblerError(f"{path}: no such timestamps file")
    if path.exists():
        t = read_timestamps_csv(path)
        n = len(src)
        if len(t) > n and src.damaged:
            t = t[:n]
        elif len(t) != n:
            raise TumblerError(f"{path}: {len(t)} timestamps but {src.path} has {n} frames; "
                               f"expected one row per frame")
        src.timestamps_s, src.timestamps_from = t, str(path)
    t = src.timestamps_s
    if t is not None:
        steps = np.diff(t)
        if len(steps) and not np.all(steps > 0):
            k = int(np.argmax(~(steps > 0))) + 1
            raise TumblerError(f"{src.timestamps_from}: the timestamp of frame {k} "
                               f"({t[k]:.6g} s) is not after frame {k - 1}'s ({t[k - 1]:.6g} s); "
                               f"expected increasing times")
    return src


@dataclass
class DroppedFrames:
    """Frames missing from a recording, found from its timestamps.

    Attributes
    ----------
    period_s : float
        The nominal frame period.
    gaps : list of (int, int, float)
        ``(after_frame, n_missing, t_s)``: ``n_missing`` frames are missing after
        frame ``after_frame`` (recorded at ``t_s``, from frame 0).
    """

    period_s: float
    gaps: list

    @property
    def n_dropped(self) -> int:
        return int(sum(g[1] for g in self.gaps))

    def summary(self, where, limit=5) -> str:
        """One line: how many, where, against which period."""
        if not self.gaps:
            return f"{where}: no dropped frames (nominal period {self.period_s * 1e3:.4g} ms)"
        parts = [f"{m} after frame {i} (t = {t:.4g} s)" for i, m, t in self.gaps[:limit]]
        more = f", and {len(self.gaps) - limit} more gaps" if len(self.gaps) > limit else ""
        return (f"{where}: {self.n_dropped} dropped frames in {len(self.gaps)} gaps against the "
                f"nominal period {self.period_s * 1e3:.4g} ms: {', '.join(parts)}{more}; the "
                f"track's times follow the timestamps")


def dropped_frames(timestamps_s, period_s=None) -> DroppedFrames:
    """Gaps in per-frame timestamps longer than 1.5 nominal periods.

    Parameters
    ----------
    timestamps_s : array of float
        Increasing per-frame times [s].
    period_s : float, optional
        The nominal period (from the frame rate); default the median interval.
    """
    t = np.asarray(timestamps_s, float)
    steps = np.diff(t)
    if period_s is None:
        period_s = float(np.median(steps)) if len(steps) else float("nan")
    gaps = []
    if len(steps) and np.isfinite(period_s) and period_s > 0:
        for k in np.flatnonzero(steps > 1.5 * period_s):
            gaps.append((int(k), int(round(steps[k] / period_s)) - 1, float(t[k] - t[0])))
    return DroppedFrames(float(period_s), gaps)


def open_stack(spec, timestamps=None) -> FrameSource:
    """Open a recording for lazy reading.

    Parameters
    ----------
    spec : str or Path
        A multi-page TIFF, a folder of frames, a video, or ``file.h5`` /
        ``file.h5:/dataset``.
    timestamps : str or Path, optional
        A CSV of per-frame times (see :func:`attach_timestamps`); default the
        ``<recording>.timestamps.csv`` beside it, else the file's own.

    Raises
    ------
    TumblerError
        For a missing path or an unsupported or unreadable file.
    """
    text = str(spec)
    dataset = None
    m = re.match(r"^(.*\.(?:h5|hdf5|hdf)):(/?.+)$", text, re.IGNORECASE)
    if m:
        text, dataset = m.group(1), m.group(2).lstrip("/")
    path = Path(text)
    if not path.exists():
        raise TumblerError(f"{path}: no such file or folder")
    src = _open(path, dataset)
    try:
        return attach_timestamps(src, timestamps)
    except Exception:
        src.close()
        raise


def _open(path, dataset):
    if path.is_dir():
        return FolderStack(path)
    suffix = path.suffix.lower()
    if suffix in (".tif", ".tiff"):
        return TiffStack(path)
    if suffix in _HDF5:
        return HDF5Stack(path, dataset)
    if suffix in _VIDEO:
        return VideoStack(path)
    if suffix == ".png":
        raise TumblerError(f"{path}: a single PNG is one frame; give the folder of frames")
    raise TumblerError(f"{path}: unknown recording type '{suffix}'; expected a TIFF stack, "
                       f"a folder of TIFF/PNG frames, AVI/MP4 or HDF5")
