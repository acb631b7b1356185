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
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from tumblerlab.errors import TumblerError

__all__ = ["FrameSource", "FrameReadError", "open_stack", "read_image"]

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
            raise
        except Exception as exc:
            raise TumblerError(f"{self.path}: not a readable TIFF ({exc})") from None
        finally:
            logger.removeHandler(handler)
        problems = [r.getMessage() for r in records if r.levelno >= logging.WARNING]
        #: why the chain of pages ended early (a truncated or damaged file), or None
        self.damaged = (f"the TIFF is damaged after page {self._n - 1} ({problems[0]})"
                        if problems else None)
        self.frame_rate_hz = _tiff_frame_rate(self._tif)
        self.exposure_s = _tiff_field(self._tif, "exposure_s")
        self._memmap = None
        try:
            if first.is_contiguous and first.compression == 1:
                mm = self._tif.asarray(out="memmap")
                if mm.ndim == 2:
                    mm = mm[None]
                if mm.shape[0] == self._n and mm.shape[1:] == self.shape:
                    self._memmap = mm
        except Exception:  # truncated or irregular: fall back to page by page
            self._memmap = None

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


def open_stack(spec) -> FrameSource:
    """Open a recording for lazy reading.

    Parameters
    ----------
    spec : str or Path
        A multi-page TIFF, a folder of frames, a video, or ``file.h5`` /
        ``file.h5:/dataset``.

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
