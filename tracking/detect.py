"""Detection of the tracer with a filter matched to its expected shadow.

The template is the tracer's expected attenuation profile (a disk of the
expected apparent diameter, anti-aliased) minus its mean over a square
1.6 times as wide, so a smooth background gives no response; it is normalised
to unit L2 norm, so the response divided by the noise of the response map
is a signal-to-noise ratio. The whole frame is searched for the first frame
and after a loss; otherwise a small window around the predicted position.

Pure noise has peaks too: over ``N`` independent positions the largest SNR of
noise alone is about ``sqrt(2 ln N)`` (:func:`noise_floor_snr`; a position is
independent of the next over the template's area). Every candidate carries the
noise floor of the area it was found in, measured against that image's own
noise, and :meth:`Candidate.above_floor` tells a detection from that floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MatchedFilter", "Candidate", "noise_floor_snr", "NOISE_FLOOR_MARGIN"]

#: SNR a detection needs above the noise floor of its search area (1.5: for a floor of
#: 4, pure noise reaches it in well under 1 % of searches)
NOISE_FLOOR_MARGIN = 1.5

#: positions of a response map the noise estimate looks at, at most (see MatchedFilter.noise)
NOISE_MAX_SAMPLES = 4096


def noise_floor_snr(n_positions: float, template_area_px: float) -> float:
    """The SNR the largest peak of pure noise reaches over a search area.

    ``sqrt(2 ln N)`` for ``N = n_positions / template_area_px`` independent
    positions (at least 1), the expected maximum of ``N`` unit Gaussians.
    """
    n_eff = max(float(n_positions) / max(float(template_area_px), 1.0), 1.0)
    return math.sqrt(2.0 * math.log(n_eff)) if n_eff > 1.0 else 0.0


@dataclass
class Candidate:
    """A detection: position ``(u, v)`` [px] in frame coordinates, its SNR and the noise
    floor of the area searched (:func:`noise_floor_snr`)."""

    u: float
    v: float
    snr: float
    floor: float = 0.0

    def above_floor(self, margin: float = NOISE_FLOOR_MARGIN) -> bool:
        """True when the SNR stands ``margin`` above the noise floor of its search."""
        return self.snr >= self.floor + margin


class MatchedFilter:
    """Matched filter for a tracer shadow of diameter ``diameter_px``.

    Parameters
    ----------
    diameter_px : float
        Expected apparent diameter [px].
    """

    #: the response's noise by :meth:`noise_reference` (the slow reference, for the tests'
    #: and the bench's A/B runs)
    reference = False

    def __init__(self, diameter_px: float):
        self.diameter_px = float(diameter_px)
        half = int(math.ceil(0.8 * self.diameter_px)) + 1
        y, x = np.mgrid[-half:half + 1, -half:half + 1].astype(float)
        rho = np.hypot(x, y)
        r = 0.5 * self.diameter_px
        disk = np.clip(r + 0.5 - rho, 0.0, 1.0)  # anti-aliased disk
        k = disk - disk.mean()
        self.kernel = (k / np.linalg.norm(k)).astype(np.float32)
        self.half = half

    def response(self, attenuation) -> np.ndarray:
        """Correlation with the template where it fits inside the image.

        Returns an array of shape ``(rows - 2 half, cols - 2 half)``; element
        ``[i, j]`` belongs to pixel ``[i + half, j + half]``. By ``cv2.matchTemplate``
        (``TM_CCORR``, float32): single-threaded on this machine 1.5-3.5 times less CPU
        than ``cv2.filter2D`` (used before) for the 13-19 px templates of a window search
        of 100-200 px, within 10 % either way for the 11 px template of a binned
        whole-frame search (``bench/bench_tracking_speed.py``, BENCHMARKS.md).
        """
        import cv2

        img = np.ascontiguousarray(attenuation, dtype=np.float32)
        return cv2.matchTemplate(img, self.kernel, cv2.TM_CCORR)

    @staticmethod
    def noise(resp, max_samples: int = NOISE_MAX_SAMPLES) -> float:
        """Robust standard deviation of a response map (median absolute deviation).

        Taken on a regular subsample of at most about ``max_samples`` positions
        (stride 2 at least): the response is correlated over the template's width,
        so a sparser grid over a whole frame loses few independent samples and the
        median costs microseconds instead of milliseconds.
        :meth:`noise_reference` is the stride-2 estimate it replaces.
        """
        if resp.size <= 2000:
            r = resp
        else:
            s = max(2, int(math.ceil(math.sqrt(resp.size / max_samples))))
            r = resp[::s, ::s]
        r = np.asarray(r, np.float32).ravel()
        n = r.size
        med = float(np.partition(r, n // 2)[n // 2])
        dev = np.abs(r - np.float32(med))
        return float(1.4826 * np.partition(dev, n // 2)[n // 2]) + 1e-12

    @staticmethod
    def noise_reference(resp) -> float:
        """The stride-2 median absolute deviation (the reference of :meth:`noise`)."""
        r = resp[::2, ::2] if resp.size > 2000 else resp
        med = np.median(r)
        return float(1.4826 * np.median(np.abs(r - med))) + 1e-12

    def search(self, attenuation, mask=None, max_candidates=5, noise=None, origin=(0, 0)):
        """Best candidates of an image, strongest first.

        Parameters
        ----------
        attenuation : ndarray (rows, cols)
        mask : ndarray of bool, optional
            Where a tracer may be (e.g. inside the container's outline).
        max_candidates : int
        noise : float, optional
            Noise of the response; estimated from the image when omitted.
        origin : (int, int)
            ``(row0, col0)`` of the image in the frame.

        Returns
        -------
        list of Candidate
            Only positions at least ``half`` from the image's edge.
        """
        h = self.half
        if attenuation.shape[0] <= 2 * h + 2 or attenuation.shape[1] <= 2 * h + 2:
            return []
        resp = self.response(attenuation)
        if noise is not None:
            sigma = noise
        else:
            sigma = self.noise_reference(resp) if self.reference else self.noise(resp)
        if mask is not None:
            work = np.where(mask[h:h + resp.shape[0], h:h + resp.shape[1]], resp,
                            np.float32(-np.inf))
            n_searched = int(np.count_nonzero(np.isfinite(work)))
        else:
            work = resp.copy()
            n_searched = work.size
        floor = noise_floor_snr(n_searched, math.pi * 0.25 * self.diameter_px ** 2)
        out = []
        for _ in range(max_candidates):
            k = int(np.argmax(work))
            i, j = divmod(k, work.shape[1])
            if not np.isfinite(work[i, j]):
                break
            di, dj = _subpixel(resp, i, j)
            out.append(Candidate(u=origin[1] + h + j + dj, v=origin[0] + h + i + di,
                                 snr=float(resp[i, j] / sigma), floor=floor))
            work[max(i - 2 * h, 0):i + 2 * h + 1, max(j - 2 * h, 0):j + 2 * h + 1] = -np.inf
        return out


def _subpixel(resp, i, j):
    """Parabolic peak offset (rows, cols) within [-0.5, 0.5] around ``[i, j]``."""
    def offset(a, b, c):
        den = a - 2 * b + c
        return 0.0 if den >= 0 else float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))
    rows, cols = resp.shape
    di = offset(resp[i - 1, j], resp[i, j], resp[i + 1, j]) if 0 < i < rows - 1 else 0.0
    dj = offset(resp[i, j - 1], resp[i, j], resp[i, j + 1]) if 0 < j < cols - 1 else 0.0
    return di, dj
