"""Flat/dark correction and conversion to attenuation ``-ln(I / I0)``.

``transmission = (raw - dark) / (flat - dark)`` (the fraction of the open
beam that reaches each pixel) and ``attenuation = -ln(transmission)``. Without
a flat, ``I0`` is one number: a high percentile of the first frame (the open
beam around the container) -- then detector non-uniformity stays in the
images and only the local background plane of the fit absorbs it. An
inverted recording (polarity -1, attenuating objects bright) is turned back
with ``raw -> full_scale - raw`` first.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tumblerlab.errors import TumblerError

__all__ = ["Corrector", "load_reference_frame", "bin_mean", "bin_mean_reference"]


def load_reference_frame(path, shape, what: str) -> np.ndarray:
    """Read a flat or dark frame (any single image, or the mean of a stack).

    Raises
    ------
    TumblerError
        When it cannot be read or its shape differs from the recording's.
    """
    from .io import open_stack, read_image

    path = Path(path)
    if not path.exists():
        raise TumblerError(f"{path}: {what} frame not found")
    try:
        img = read_image(path) if path.is_file() and path.suffix.lower() == ".png" else None
        if img is None:
            with open_stack(path) as src:
                acc = np.zeros(src.shape)
                for i in range(len(src)):
                    acc += src.read(i)
                img = acc / len(src)
    except TumblerError as exc:
        raise TumblerError(f"{what} frame: {exc}") from None
    img = np.asarray(img, np.float64)
    if img.shape != tuple(shape):
        raise TumblerError(f"{path}: the {what} frame has shape {img.shape}, the recording's "
                           f"frames {tuple(shape)}")
    return img


class Corrector:
    """Turns raw windows into transmission and attenuation.

    Parameters
    ----------
    shape : (int, int)
        Frame shape (rows, cols).
    flat, dark : ndarray (rows, cols) or None
        Open-beam and dark frames [ADU].
    i0 : float or None
        Open-beam level when there is no flat (see module notes).
    polarity : {+1, -1}
        -1 for a recording in which attenuating objects are bright.
    full_scale : float
        The largest sample value (for polarity -1).
    dtype : numpy dtype, optional
        Precision of the corrected windows: default :attr:`default_dtype`,
        float32 (16-bit samples need no more); float64 with the strided-sum
        binning is the slow reference the tests compare against.

    Notes
    -----
    ``1 / (flat - dark)`` and ``dark`` are kept in ``dtype`` once, so a window
    costs one subtraction and one multiplication of its own pixels.
    """

    #: precision when ``dtype`` is not given (a test sets float64 to run the reference)
    default_dtype = np.float32

    def __init__(self, shape, flat=None, dark=None, i0=None, polarity=1, full_scale=65535.0,
                 dtype=None):
        self.shape = tuple(shape)
        self.polarity = int(polarity)
        self.full_scale = float(full_scale)
        self.dtype = np.dtype(self.default_dtype if dtype is None else dtype)
        self.dark = np.zeros(self.shape) if dark is None else np.asarray(dark, np.float64)
        if flat is not None:
            span = np.asarray(flat, np.float64) - self.dark
            if np.any(span <= 0):
                n = int(np.sum(span <= 0))
                raise TumblerError(f"flat frame: {n} pixels are not brighter than the dark "
                                   f"frame; expected flat > dark everywhere")
            self.span = span
            self.has_flat = True
        else:
            if i0 is None or not np.isfinite(i0) or i0 <= 0:
                raise TumblerError("flat/dark correction: give a flat frame or an open-beam "
                                   "level i0 > 0")
            self.span = None
            self.i0 = float(i0)
            self.has_flat = False
        span = self.span if self.has_flat else np.full(self.shape, self.i0)
        self._dark_t = np.ascontiguousarray(self.dark, self.dtype)
        self._span_t = np.ascontiguousarray(span, self.dtype)
        self._inv_span_t = np.ascontiguousarray(1.0 / span, self.dtype)
        self._binned_cache = {}

    def binned(self, b: int) -> "Corrector":
        """The corrector of frames binned ``b x b`` (by the mean; rows and columns
        beyond a multiple of ``b`` dropped)."""
        if b == 1:
            return self
        rows, cols = self.shape[0] // b, self.shape[1] // b

        def down(a):
            return a[:rows * b, :cols * b].reshape(rows, b, cols, b).mean(axis=(1, 3))
        dark = down(self.dark)
        if self.has_flat:
            return Corrector((rows, cols), down(self.span) + dark, dark, None, self.polarity,
                             self.full_scale, self.dtype)
        return Corrector((rows, cols), None, dark, self.i0, self.polarity, self.full_scale,
                         self.dtype)

    @staticmethod
    def estimate_i0(frame, dark=None, polarity=1, full_scale=65535.0) -> float:
        """Open-beam level of a frame without flat: its 99.5th percentile above dark."""
        f = np.asarray(frame, np.float64)
        if polarity < 0:
            f = full_scale - f
        if dark is not None:
            f = f - dark
        return float(np.percentile(f, 99.5))

    def _signal(self, raw, sl):
        r = np.asarray(raw).astype(self.dtype)
        if self.polarity < 0:
            np.subtract(self.dtype.type(self.full_scale), r, out=r)
        r -= self._dark_t[sl]
        return r

    def transmission(self, raw, r0=0, c0=0):
        """Transmission and base weights of a window whose corner is ``[r0, c0]``.

        Returns
        -------
        t : ndarray of ``dtype``
            ``(raw - dark) / (flat - dark)``.
        wbase : ndarray of ``dtype``
            ``flat - dark`` [ADU] (or ``i0``): the inverse variance of ``t`` is
            ``wbase / (gain t)`` for Poisson noise. A read-only view.
        """
        h, w = np.shape(raw)
        sl = (slice(r0, r0 + h), slice(c0, c0 + w))
        sig = self._signal(raw, sl)
        sig *= self._inv_span_t[sl]
        span = self._span_t[sl]
        span.flags.writeable = False
        return sig, span

    def attenuation(self, raw, r0=0, c0=0, floor=1e-4):
        """``-ln(transmission)`` of a window, the transmission clipped at ``floor``."""
        t, _ = self.transmission(raw, r0, c0)
        np.maximum(t, self.dtype.type(floor), out=t)
        np.log(t, out=t)
        np.negative(t, out=t)
        return t

    def binned_attenuation(self, frame, b: int, floor=1e-4) -> np.ndarray:
        """Attenuation of a whole frame binned ``b x b``, in one pass (float32).

        The same as ``self.binned(b).attenuation(bin_mean(frame, b))``, fused
        (:func:`tracking._preprocess_kernels.binned_transmission`, then numpy's log); with a
        float64 corrector, that slow reference itself (by :func:`bin_mean_reference`).
        """
        cb = self._binned_cache.get(b)
        if cb is None:
            cb = self._binned_cache[b] = self.binned(b)
        if self.dtype != np.float32 or b == 1:
            return cb.attenuation(bin_mean_reference(frame, b) if b > 1 else frame, floor=floor)
        from . import _preprocess_kernels as pk

        out = np.empty((frame.shape[0] // b, frame.shape[1] // b), np.float32)
        pk.binned_transmission(_kernel_input(frame), int(b), cb._dark_t, cb._inv_span_t,
                               self.polarity, self.full_scale, float(floor), out)
        np.log(out, out=out)
        np.negative(out, out=out)
        return out


def _kernel_input(frame):
    """A C-contiguous frame of a dtype the kernels are compiled for (no copy when it is)."""
    a = np.asarray(frame)
    if a.dtype not in (np.uint16, np.uint8, np.float32):
        a = a.astype(np.float32)
    if not a.dtype.isnative:
        a = a.astype(a.dtype.newbyteorder("="))
    return np.ascontiguousarray(a)


def bin_mean(frame, b: int) -> np.ndarray:
    """``b x b`` binned frame (the mean, float32; rows and columns beyond a multiple of ``b``
    dropped), by one numba pass (:func:`bin_mean_reference` is the slow reference)."""
    if b == 1:
        return np.asarray(frame, np.float32)
    from . import _preprocess_kernels as pk

    out = np.empty((frame.shape[0] // b, frame.shape[1] // b), np.float32)
    pk.bin_mean(_kernel_input(frame), int(b), out)
    return out


def bin_mean_reference(frame, b: int) -> np.ndarray:
    """:func:`bin_mean` by sums of strided views in float32 (the reference)."""
    rb, cb = frame.shape[0] // b, frame.shape[1] // b
    out = np.zeros((rb, cb), np.float32)
    for i in range(b):
        for j in range(b):
            out += frame[i:rb * b:b, j:cb * b:b]
    out *= 1.0 / (b * b)
    return out
