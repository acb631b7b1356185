"""Linking one tracer from frame to frame: prediction, search window, gating.

There is one tracer, so linking is prediction and verification: the next
position is predicted at constant velocity from the last two measured
frames (the last position alone after a single detection), the search
window is centred there, and a detection is accepted only when its model
fit is good (status, apparent size inside the tumbler, reduced chi-square
not far above the running median). After a loss the next frame is searched
whole; nothing is ever filled in.
"""

from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ["Predictor", "ChiSquareGate"]


class Predictor:
    """Constant-velocity prediction of the image position.

    Parameters
    ----------
    max_gap_frames : int
        After this many frames without a detection the prediction is dropped
        (a whole-frame search follows).
    """

    def __init__(self, max_gap_frames: int = 3):
        self.max_gap = int(max_gap_frames)
        self._hist: deque = deque(maxlen=2)   # (frame, uv)

    def reset(self):
        self._hist.clear()

    def update(self, frame: int, uv_px):
        """Record a detection of ``frame`` at ``uv_px`` (u, v) [px]."""
        self._hist.append((int(frame), np.asarray(uv_px, float).copy()))

    def velocity(self, frame: int):
        """Image velocity ``(du, dv)`` [px/frame] at ``frame`` from the last two detections;
        ``None`` when unknown or older than ``max_gap_frames``."""
        if len(self._hist) < 2:
            return None
        (f0, p0), (f1, p1) = self._hist[0], self._hist[-1]
        if not 0 < frame - f1 <= self.max_gap:
            return None
        return (p1 - p0) / max(f1 - f0, 1)

    def predict(self, frame: int):
        """Predicted ``(u, v)`` [px] at ``frame`` and its uncertainty [px]; ``None`` if unknown."""
        if not self._hist:
            return None
        f1, p1 = self._hist[-1]
        gap = frame - f1
        if gap > self.max_gap or gap <= 0:
            return None
        if len(self._hist) == 1:
            return p1, 2.0 * gap
        f0, p0 = self._hist[0]
        vel = (p1 - p0) / max(f1 - f0, 1)
        speed = float(np.hypot(*vel))
        return p1 + vel * gap, 1.0 + 0.5 * speed * gap


class ChiSquareGate:
    """Rejects fits whose reduced chi-square is far above the running median.

    Parameters
    ----------
    factor : float
        Accept ``chi2 <= factor * median`` of the last ``history`` accepted fits.
    history : int
    """

    def __init__(self, factor: float = 5.0, history: int = 200):
        self.factor = float(factor)
        self._values: deque = deque(maxlen=int(history))

    def accept(self, chi2: float) -> bool:
        if not np.isfinite(chi2):
            return False
        if len(self._values) < 5:
            return True
        return chi2 <= self.factor * float(np.median(self._values))

    def record(self, chi2: float):
        self._values.append(float(chi2))

    @property
    def reference(self) -> float:
        return float(np.median(self._values)) if self._values else float("nan")
