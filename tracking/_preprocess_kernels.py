"""Numba kernels of the frame preprocessing (private; see :mod:`tracking.preprocess`).

One pass over a raw frame: ``b x b`` binning by the mean and, fused with it, flat/dark
correction of the binned frame, in float32 (the ``-ln`` after it by numpy). The slow references are the
numpy expressions of :mod:`tracking.preprocess` (``Corrector(..., dtype=np.float64)`` and
:func:`tracking.preprocess.bin_mean_reference`), which the tests compare against.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _bin2(frame, out):
    """2 x 2 binning, unrolled (the common case: 6-12 times faster than the general loop)."""
    rb, cb = out.shape
    q = np.float32(0.25)
    for i in range(rb):
        r0 = frame[2 * i]
        r1 = frame[2 * i + 1]
        for j in range(cb):
            out[i, j] = (np.float32(r0[2 * j]) + np.float32(r0[2 * j + 1])
                         + np.float32(r1[2 * j]) + np.float32(r1[2 * j + 1])) * q


@njit(cache=True)
def bin_mean(frame, b, out):
    """``out[i, j]`` = mean of ``frame[i b:(i + 1) b, j b:(j + 1) b]`` (float32).

    ``out`` has shape ``(rows // b, cols // b)``; rows and columns beyond a
    multiple of ``b`` are dropped. Integer samples sum exactly in float32 (up
    to ``b = 8`` for 16 bits), so the result equals the strided-sum reference.
    """
    if b == 2:
        _bin2(frame, out)
        return
    rb, cb = out.shape
    scale = np.float32(1.0 / (b * b))
    for i in range(rb):
        for j in range(cb):
            out[i, j] = 0.0
        for k in range(b):
            row = frame[i * b + k]
            for j in range(cb):
                acc = np.float32(0.0)
                c0 = j * b
                for m in range(b):
                    acc += np.float32(row[c0 + m])
                out[i, j] += acc
        for j in range(cb):
            out[i, j] *= scale


@njit(cache=True)
def binned_transmission(frame, b, dark, inv_span, polarity, full_scale, floor, out):
    """``max((mean_b(raw') - dark) inv_span, floor)`` of a whole frame, binned, in place.

    ``raw' = full_scale - raw`` for ``polarity < 0``, else ``raw``. ``dark`` and
    ``inv_span`` are the binned dark frame and ``1 / (flat - dark)`` (or ``1 / i0``
    everywhere), shape ``out.shape``. All float32; the ``-ln`` is left to numpy's
    vectorised float32 log.
    """
    bin_mean(frame, b, out)
    rb, cb = out.shape
    fs = np.float32(full_scale)
    fl = np.float32(floor)
    for i in range(rb):
        for j in range(cb):
            v = out[i, j]
            if polarity < 0:
                v = fs - v
            t = (v - dark[i, j]) * inv_span[i, j]
            out[i, j] = t if t > fl else fl
