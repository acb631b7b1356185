"""The tracking pipeline: a recording in, the tracer's path in the tumbler frame out.

Loop order (per frame ``i``)::

    predict (u, v) from the last two measured frames          (link.Predictor)
    if there is a prediction:
        read a window around it, -> attenuation, matched filter (detect)
    if nothing was found there: read the whole frame, search it whole
        and verify the candidates by a model fit, strongest first
    queue the fit window (4 x the apparent diameter) of the detection
    every ``batch_frames`` frames:
        fit all queued windows in parallel (refine, numba prange)
        gate the fits (status, size inside the tumbler, chi-square)
        depth from size, de-projection, append to track 'tracer.size_depth'
    after the last frame:
        solid-body refinement of the fixed bed (correct)
        write track 'tracer'; QA figure

Frames that cannot be read, or where the tracer is not found, get
``FLAG_LOST`` and NaN positions. A frame of another shape or dtype stops the
run with a :class:`~tumblerlab.errors.TumblerError`, after the frames before
it are written.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tumblerlab.errors import ConfigError, TumblerError
from tumblerlab.trackfile import (FLAG_LOST, FLAG_LOW_CONFIDENCE, TrackMetadata, TrackWriter)

from .calibrate import estimate_axis_angle, estimate_outline, estimate_polarity
from .correct import SolidBodyResult, depth_sigma_from_radius, positions_and_sigmas
from .detect import MatchedFilter
from .geometry import Geometry
from .io import FrameReadError, FrameSource, attach_timestamps, dropped_frames, open_stack
from .link import ChiSquareGate, Predictor
from .preprocess import Corrector, load_reference_frame
from .refine import FIT_OK, SphereFitter

__all__ = ["TrackOptions", "TrackResult", "track", "SIZE_DEPTH_SUFFIX"]

#: Suffix of the track written while tracking (depth from size alone).
SIZE_DEPTH_SUFFIX = ".size_depth"

_EXTRA_COLUMNS = {"u_px": "px", "v_px": "px", "apparent_diameter_px": "px", "depth_m": "m",
                  "sigma_depth_m": "m", "fixed_bed": "1", "snr": "1"}
_COLUMNS = ["frame", "sigma_x", "sigma_y", "sigma_z", "flags"] + list(_EXTRA_COLUMNS)


@dataclass
class TrackOptions:
    """Settings of :func:`track`.

    Parameters
    ----------
    batch_frames : int
        Frames fitted together (in parallel).
    write_every_frames : int
        Frames between two appends to the track file (what a killed run keeps).
    window_factor : float
        Fit window side in apparent diameters (the nearest, largest one).
    min_snr : float
        Matched-filter signal-to-noise ratio a detection in a whole-frame search
        needs.
    min_snr_window : float
        The same in a window around a prediction (a few hundred pixels: few
        chances of a false peak; the noise floor there is about 3.5).
    min_snr_predicted : float
        The same within a few pixels of a position predicted by the fixed bed's
        rotation (the noise floor there is about 2.6).
    chi2_factor : float
        A fit is rejected above this many times the running median chi-square
        (a structured background raises it a few times; a false detection by
        orders of magnitude).
    solid_body : bool
        Refine the fixed bed's depth by the solid-body fit.
    estimate_centre : bool
        Replace the geometry's ``centre_px`` by the container outline's centre.
    estimate_axis : bool
        Replace ``axis_angle_rad`` by the estimate from the fixed bed.
    polarity : {None, 1, -1}
        ``None`` estimates it from the first frame.
    exposure_s : float or None
        Exposure per frame [s]; overrides the recording's and the geometry's
        (default: one frame period).
    max_speed_m_s : float
        A sample implying a faster motion is flagged (low confidence).
    max_sigma_depth_m : float
        A sample whose depth error exceeds this (2 mm, the depth target of
        issue 19: depth from the apparent size alone, a transition into or out
        of the fixed bed) is flagged low-confidence: it is written with its
        error, never as a confident position.
    size_systematic : float
        Relative systematic error of the apparent size where the fixed bed
        cannot calibrate it (see :func:`tracking.correct.solid_body_depth`).
    layer_dip_max_m : float or None
        Deepest the tracer runs below the straight run from the fixed bed's exit
        to its next entry (a prior, uniform from 0; not refined by the data);
        default four bed-particle diameters (a flowing layer is some ten thick),
        8 mm when the case does not give them.
    layer_alpha_max : float
        Largest ``|alpha|`` of a flowing-layer passage's speed profile (the run's
        fraction ``tau + alpha tau (tau - 1)`` at the time fraction ``tau``: a
        constant acceleration, at most ``g`` along the run), searched around the best
        constant-speed combination of the grid by the same score
        (:meth:`_Run._refine_speed_profile`); 0 keeps every run at constant speed (its
        exit, entry and dip are still refined).
    acquire_every_frames : int
        While the tracer is lost (no prediction), the first pass searches the
        frame whole only every this many frames; the frames between are left to
        the stages after the pass (gap filling from both sides, the fixed bed's
        rotation, the flowing-layer passages), which search windows only. 1
        searches every lost frame whole (the reference path).
    refit_smear_tol_px : float
        The exposure refit (:meth:`_Run.refit_exposure`) keeps a frame's first
        fit when the smear it was fitted with is within this of the smear of its
        fitted neighbours' velocity; 0 refits every frame (the reference path).
    fit_tol_px : float
        A model fit has converged when an accepted step moves the centre and the
        radius by less than this [px]. 1e-3 saves a sixth of the iterations (fits
        within 0.004 px) but also lets slowly converging fits off the tracer through:
        on the independent side view at 30 frames/s it accepted 4 more frames, two of
        them 23-31 sigma off; so 1e-4.
    fit_wander_px : float
        A model fit whose centre has moved farther than this from its start [px] is
        stopped as out of range (a fit is refused beyond 2 px anyway); 0 never stops
        one early (the reference path).
    reference_first_pass : bool
        The first pass as it was before it was made cheap (the reference a test
        compares against): fits converged to 1e-4 px and never stopped early
        (``fit_tol_px``, ``fit_wander_px`` ignored).
    reference_post_pass : bool
        The stages after the pass as they were before they were made cheap (the
        reference a test compares against): the flowing-layer passage grid's paths
        and scores by numpy arrays (:meth:`_Run.recover_layer`; default the numba
        kernels of :mod:`tracking._layer_kernels`, the same arithmetic) and the
        rigid-rotation fits with finite-difference Jacobians (default analytic,
        :func:`tracking.motion.arc_jacobian`).
    track_name : str
    """

    batch_frames: int = 64
    write_every_frames: int = 256
    window_factor: float = 4.0
    min_snr: float = 8.0
    min_snr_window: float = 5.0
    min_snr_predicted: float = 4.5
    chi2_factor: float = 25.0
    solid_body: bool = True
    estimate_centre: bool = False
    estimate_axis: bool = False
    polarity: int | None = None
    exposure_s: float | None = None
    max_speed_m_s: float = 1.5
    max_sigma_depth_m: float = 2e-3
    size_systematic: float = 0.02
    layer_dip_max_m: float | None = None
    layer_alpha_max: float = 0.5
    acquire_every_frames: int = 4
    refit_smear_tol_px: float = 0.5
    fit_tol_px: float = 1e-4
    fit_wander_px: float = 4.0
    reference_first_pass: bool = False
    reference_post_pass: bool = False
    track_name: str = "tracer"


@dataclass
class TrackResult:
    """What :func:`track` did.

    Attributes
    ----------
    path : Path
        The track file.
    n_frames, n_found, n_lost, n_unreadable : int
    frame_rate_hz : float
    geometry : Geometry
        The geometry used (after any estimated replacement).
    solid : SolidBodyResult or None
    calibration : dict
        Estimates from the recording (polarity, outline, omega, axis angle).
    columns : dict of ndarray
        The written columns of the final track.
    elapsed_s : float
    warnings : list of str
        Loud lines (no fixed bed, most positions flagged, a core size that
        looks wrong), also printed and drawn in the QA figure.
    """

    path: Path
    n_frames: int
    n_found: int
    n_lost: int
    n_unreadable: int
    frame_rate_hz: float
    geometry: Geometry
    solid: SolidBodyResult | None
    calibration: dict = field(default_factory=dict)
    columns: dict = field(default_factory=dict)
    elapsed_s: float = 0.0
    #: frame index -> why it could not be read (naming the file)
    unreadable_frames: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)

    @property
    def frames_per_s(self) -> float:
        return self.n_frames / self.elapsed_s if self.elapsed_s > 0 else math.nan


def _full_scale(src: FrameSource, frame0) -> float:
    if src.dtype == np.uint8:
        return 255.0
    if src.dtype.kind in "ui" and float(np.max(frame0)) < 4096:
        return 4095.0
    return 65535.0 if src.dtype.kind in "ui" else float(np.max(frame0))


class _Run:
    """State of one tracking run (kept small: per-frame arrays of a few floats)."""

    def __init__(self, src, geometry, corrector, options, rate, writer, progress,
                 exposure_s=0.0):
        self.src, self.g, self.corr, self.opt = src, geometry, corrector, options
        self.rate, self.writer = rate, writer
        self.exposure_frames = float(exposure_s) * rate
        n = len(src)
        self.n = n
        ts = src.timestamps_s
        #: start of each frame's exposure [s] from frame 0: the file's timestamps, else i / rate
        self.frame_start_s = (np.asarray(ts, float) - ts[0] if ts is not None
                              else np.arange(n) / rate)
        #: loud lines about the recording itself (dropped frames, a truncated file)
        self.notes = []
        #: frame -> (SNR, noise floor) of a detection refused as indistinct from noise
        self.noise_floor = {}
        self.uv = np.full((n, 2), np.nan)
        #: the first pass's detections (matched-filter peaks) before their fit
        self.uv_det = np.full((n, 2), np.nan)
        #: first frame at which a lost tracer is searched for in the whole frame again
        self.next_acquire = 0
        #: the frame of the last acquisition by a whole-frame search while lost (unconfirmed)
        self.acquired_at = -1
        self.acquisitions_dropped = 0
        self.refits = 0
        self.radius = np.full(n, np.nan)
        self.err = np.full((n, 10), np.nan)
        self.chi2 = np.full(n, np.nan)
        self.snr = np.full(n, np.nan)
        self.edge = np.zeros(n, bool)
        self.unreadable = np.zeros(n, bool)
        self.smear = np.zeros((n, 2))
        self.low = np.zeros(n, bool)
        self.chi2_ref = None
        #: flowing-layer passages searched between segments (:meth:`recover_layer`)
        self.layer_passages = []
        #: frames placed by a passage's model alone (no fit held): not used by the fixed bed
        self.from_passage = np.zeros(n, bool)
        self.fitter = self._make_fitter(geometry, options)
        d_min, d_max = geometry.diameter_range_px()
        if "opaque_diameter_m" in geometry.unspecified:
            d_max *= 2.0
        self.d_mid = float(geometry.apparent_diameter_px(geometry.source_to_axis_m))
        self.filter = MatchedFilter(self.d_mid)
        # room for the smear of a frame-long exposure (up to 0.3 m/s, at most 8 diameters)
        m_max = geometry.source_to_detector_m / (geometry.source_to_axis_m -
                                                 geometry.tumbler_radius_m)
        smear_max = 0.3 * self.exposure_frames / rate * m_max / geometry.pixel_size_m
        side = int(math.ceil(options.window_factor * d_max + min(smear_max, 8 * d_max)))
        self.win = side + (side % 2)
        rows, cols = geometry.image_shape_px
        self.rows, self.cols = rows, cols
        uc, vc = geometry.centre_px
        r_in = geometry.outline_radius_px() * geometry.tumbler_radius_m / geometry.outer_radius_m
        self.mask = np.hypot(np.arange(cols)[None, :] - uc, np.arange(rows)[:, None] - vc) < \
            0.99 * r_in
        # the whole-frame search runs on 2 x 2 binned frames when the shadow is wide enough
        self.bin = 2 if self.d_mid >= 8 else 1
        b = self.bin
        self.filter_binned = MatchedFilter(self.d_mid / b)
        self.mask_binned = self.mask[:rows // b * b:b, :cols // b * b:b]
        self.predictor = Predictor()
        self.gate = ChiSquareGate(options.chi2_factor)
        self.last_radius = 0.5 * self.d_mid
        self.pending = []   # (frame, r0, c0, t, wbase, uv0)
        self.written = 0
        self.name = options.track_name + SIZE_DEPTH_SUFFIX
        self.full_searches = 0
        self.progress = progress
        from concurrent.futures import ThreadPoolExecutor

        self.pool = ThreadPoolExecutor(max_workers=1)
        self._inflight = None

    @staticmethod
    def _make_fitter(geometry, options):
        fitter = SphereFitter(geometry)
        if not options.reference_first_pass:
            fitter.tol_px, fitter.wander_px = options.fit_tol_px, options.fit_wander_px
        if "opaque_diameter_m" in geometry.unspecified:
            # the core's size is to be estimated: allow 0.5 to 2 times the provisional one
            fitter.r_min *= 0.5
            fitter.r_max *= 2.0
        return fitter

    def predicted_smear(self, frame):
        """Exposure smear [px] at ``frame`` from the predictor's velocity (zeros when unknown)."""
        vel = self.predictor.velocity(frame)
        return np.zeros(2) if vel is None else vel * self.exposure_frames

    # --------------------------------------------------------------- windows
    def _corner(self, uv, side):
        r0 = int(round(uv[1])) - side // 2
        c0 = int(round(uv[0])) - side // 2
        r0c = min(max(r0, 0), self.rows - side)
        c0c = min(max(c0, 0), self.cols - side)
        return r0c, c0c, (r0c != r0 or c0c != c0)

    def _inside(self, uv):
        return -0.5 <= uv[0] <= self.cols - 0.5 and -0.5 <= uv[1] <= self.rows - 0.5

    def _window_search(self, i, pred, unc, min_snr=None, radius_px=None):
        """Matched-filter search around a prediction; the candidate and its window.

        The SNR needed is ``min_snr_window`` (a small window around a prediction
        holds few chances of a false peak), or ``min_snr`` when given."""
        min_snr = self.opt.min_snr_window if min_snr is None else min_snr
        filt = self.filter
        side = max(self.win + 8, 2 * int(math.ceil(unc)) + 2 * filt.half + 16)
        side = min(side + side % 2, self.rows, self.cols)
        r0, c0, _ = self._corner(pred, side)
        raw = self.src.read_window(i, r0, r0 + side, c0, c0 + side)
        t, wbase = self.corr.transmission(raw, r0, c0)
        att = -np.log(np.clip(t, 1e-4, None))
        mask = None
        if radius_px is not None:   # only peaks near the prediction
            vv, uu = np.mgrid[r0:r0 + att.shape[0], c0:c0 + att.shape[1]]
            mask = np.hypot(uu - pred[0], vv - pred[1]) <= radius_px
        cands = filt.search(att, mask=mask, max_candidates=1, origin=(r0, c0))
        if not cands or cands[0].snr < min_snr:
            return None, None
        c = cands[0]
        if not c.above_floor():    # a peak the noise of so large an area reaches by itself
            self.noise_floor[i] = (c.snr, c.floor)
            return None, None
        # a tracer cut by the window's edge is not a detection: search the frame whole
        edge = filt.half + 0.5 * self.d_mid
        at_edge = ((c.u - c0 < edge and c0 > 0)
                   or (c0 + side - 1 - c.u < edge and c0 + side < self.cols)
                   or (c.v - r0 < edge and r0 > 0)
                   or (r0 + side - 1 - c.v < edge and r0 + side < self.rows))
        return (None, None) if at_edge else (c, (r0, c0, t, wbase))

    def _fit_window(self, i, uv, search=None):
        """The fit window around ``uv``: cut from the search window when inside it."""
        r0, c0, clipped = self._corner(uv, self.win)
        if search is not None:
            sr0, sc0, st, sw = search
            a, b = r0 - sr0, c0 - sc0
            if 0 <= a and 0 <= b and a + self.win <= st.shape[0] and b + self.win <= st.shape[1]:
                return (r0, c0, st[a:a + self.win, b:b + self.win],
                        sw[a:a + self.win, b:b + self.win], clipped)
        raw = self.src.read_window(i, r0, r0 + self.win, c0, c0 + self.win)
        t, wbase = self.corr.transmission(raw, r0, c0)
        return r0, c0, t, wbase, clipped

    def _background0(self, t):
        return float(np.median(np.concatenate([t[0], t[-1], t[:, 0], t[:, -1]])))

    def _full_search(self, i, predict=True):
        """Search frame ``i`` whole; verify candidates by fitting; True if found.

        The whole frame is searched at ``bin x bin`` binning (a filter matched to
        the binned shadow); each candidate is then located at full resolution in
        a window around it and verified by the model fit, strongest first.
        """
        self.full_searches += 1
        b = self.bin
        att = self.corr.binned_attenuation(self.src.read(i), b)   # one fused pass (preprocess)
        for cand in self.filter_binned.search(att, mask=self.mask_binned, max_candidates=4):
            if cand.snr < self.opt.min_snr:
                break
            if not cand.above_floor():
                self.noise_floor[i] = (cand.snr, cand.floor)
                break
            uv = np.array([cand.u * b + 0.5 * (b - 1), cand.v * b + 0.5 * (b - 1)])
            fine, search = self._window_search(i, uv, float(b), min_snr=self.opt.min_snr)
            if fine is None:
                continue
            uv = np.array([fine.u, fine.v])
            r0, c0, t, wbase, clipped = self._fit_window(i, uv, search)
            smear = self.predicted_smear(i)
            res = self.fitter.fit(t[None], wbase[None], np.array([[r0, c0]]), uv[None],
                                  np.array([0.5 * self.d_mid]), np.array([self._background0(t)]),
                                  smear[None])
            if self._accept(res, 0):
                self.smear[i] = smear
                self._store(i, res, 0, fine.snr, clipped, predict=predict)
                return True
        return False

    def _drop_acquisition(self, i):
        """Undo the acquisition of frame ``i`` that the next frame did not confirm.

        A whole-frame search after frames left unsearched (``acquire_every_frames``)
        may verify a bead-texture candidate; the tracer, once found, is found again
        around its prediction in the next frame. When it is not, frame ``i`` is lost
        again (the stages after the pass search it in windows, from both sides)."""
        self.uv[i] = np.nan
        self.radius[i] = np.nan
        self.err[i] = np.nan
        self.chi2[i] = np.nan
        self.snr[i] = np.nan
        self.edge[i] = False
        self.smear[i] = 0.0
        self.predictor.reset()
        self.acquired_at = -1
        self.acquisitions_dropped += 1

    # ------------------------------------------------------------- gating
    def _accept(self, res, k):
        if res.status[k] != FIT_OK:
            return False
        if not self._inside(res.uv_px[k]):
            return False
        return self.gate.accept(res.chi2[k])

    def _store(self, i, res, k, snr, clipped, predict=True):
        self.uv[i] = res.uv_px[k]
        self.radius[i] = res.radius_px[k]
        self.err[i] = res.err[k]
        self.chi2[i] = res.chi2[k]
        self.snr[i] = snr
        self.edge[i] = clipped
        self.gate.record(res.chi2[k])
        self.last_radius = float(res.radius_px[k])
        if predict:
            self.predictor.update(i, res.uv_px[k])

    # ---------------------------------------------------------------- loop
    def step(self, i):
        """Detect in frame ``i`` (fits are queued; see :meth:`flush`)."""
        try:
            pred = self.predictor.predict(i)
            cand, search = None, None
            if pred is not None and self._inside(pred[0]):
                cand, search = self._window_search(i, *pred)
            every = max(int(self.opt.acquire_every_frames), 1)
            if cand is None:
                if pred is not None and self.acquired_at == i - 1:
                    self._drop_acquisition(i - 1)
                # a frame with a prediction whose window search failed is searched
                # whole (at 10 frames/s searching it only every ``acquire_every_frames``
                # lost 9 of 101 frames and a third of the layer's); lost (no prediction):
                # whole-frame search at once after a loss, then every
                # ``acquire_every_frames`` frames until found again
                if pred is None and i < self.next_acquire:
                    return
                found = self._full_search(i)
                if pred is None and found:
                    self.acquired_at = i
                elif not found and pred is None:
                    self.next_acquire = i + every
                return
            self.next_acquire = 0
            uv = np.array([cand.u, cand.v])
            self.uv_det[i] = uv
            r0, c0, t, wbase, clipped = self._fit_window(i, uv, search)
            self.pending.append((i, r0, c0, t, wbase, uv, cand.snr, clipped,
                                 self.predicted_smear(i)))
            self.predictor.update(i, uv)
        except FrameReadError:
            self.unreadable[i] = True

    #: frames after a queued one whose detections its smear is estimated from (see flush)
    SMEAR_LAG = 2

    def _centred_smear(self, frames, fallback):
        """Exposure smear [px] of queued frames from the velocity of a local linear fit
        over +-``SMEAR_LAG`` frames of the detections and fits around each (the
        neighbours on both sides, as the exposure refit takes them); ``fallback`` (the
        velocity of the two frames before) where that is unknown or differs from it by
        more than half an apparent diameter per exposure."""
        from .motion import local_velocity

        lo, hi = max(frames[0] - self.SMEAR_LAG, 0), min(frames[-1] + self.SMEAR_LAG + 1, self.n)
        pos = np.where(np.isfinite(self.uv[lo:hi]), self.uv[lo:hi], self.uv_det[lo:hi])
        vel = local_velocity(pos, np.isfinite(pos[:, 0]), half=self.SMEAR_LAG)[
            np.asarray(frames) - lo]
        smear = vel * self.exposure_frames
        # unknown, or far from the velocity of the frames before (a detection off the
        # tracer among the neighbours, the tracer entering or leaving the bed): the latter
        bad = ~np.all(np.isfinite(smear), axis=1)
        bad |= np.hypot(*np.nan_to_num(smear - fallback).T) > 0.5 * self.d_mid * max(
            self.exposure_frames, 1e-9)
        smear[bad] = fallback[bad]
        return smear

    def flush(self, wait=False):
        """Send the queued windows to be fitted (in a worker thread, while the next
        batch is detected); collect the batch sent before. ``wait`` collects all.

        The last ``SMEAR_LAG`` frames stay queued (unless ``wait``): their smear is
        taken from the detections on both sides, so the first fit is, for most
        frames, the only one (:meth:`refit_exposure` keeps it)."""
        send = self.pending
        if not wait:
            last = self.pending[-1][0] if self.pending else -1
            send = [p for p in self.pending if p[0] < last - self.SMEAR_LAG + 1]
        if send:
            frames = [p[0] for p in send]
            data = np.stack([p[3] for p in send])
            wbase = np.stack([p[4] for p in send])
            origins = np.array([[p[1], p[2]] for p in send])
            uv0 = np.stack([p[5] for p in send])
            bg0 = np.array([self._background0(p[3]) for p in send])
            r0 = np.full(len(frames), self.last_radius)
            smear = self._centred_smear(frames, np.stack([p[8] for p in send]))
            self.smear[frames] = smear
            fut = self.pool.submit(self.fitter.fit, data, wbase, origins, uv0, r0, bg0, smear)
            self._collect()
            self._inflight = (fut, frames, [p[6] for p in send], [p[7] for p in send])
            self.pending = self.pending[len(send):]
        if wait:
            self._collect()

    def _collect(self):
        """Gate and store the fits of the batch in flight."""
        if self._inflight is None:
            return
        fut, frames, snrs, clipped = self._inflight
        self._inflight = None
        res = fut.result()
        for k, i in enumerate(frames):
            if self._accept(res, k):
                self._store(i, res, k, snrs[k], clipped[k], predict=False)
            else:
                # the window's detection did not hold: a second chance on the whole frame
                try:
                    self._full_search(i, predict=False)
                except FrameReadError:
                    self.unreadable[i] = True

    def settled(self, upto):
        """Frames below this index have their final measurement."""
        out = upto
        if self.pending:
            out = min(out, self.pending[0][0])
        if self._inflight is not None:
            out = min(out, self._inflight[1][0])
        return out

    # ------------------------------------------------ exposure-integrated refit
    def refit_exposure(self):
        """Refit every frame with the smear of the velocity of its neighbours.

        The first pass knew only the velocity predicted from the frames before;
        here it is the local linear fit over +-2 frames. A frame lost in the
        first pass (a smeared shadow the static model did not hold) with found
        frames at most 4 apart around it is tried at the interpolated position;
        it is accepted only with a matched-filter SNR of ``min_snr_window``. A found
        frame whose smear moves by less than ``refit_smear_tol_px`` keeps its fit
        (the first pass took its smear from both sides already). Returns the number
        of frames recovered.
        """
        from .motion import local_velocity

        found = np.isfinite(self.uv[:, 0])
        if found.sum() < 3:
            return 0
        idx = np.flatnonzero(found)
        vel = local_velocity(self.uv, found, half=2)
        uv0 = self.uv.copy()
        cand = found.copy()
        lost = np.flatnonzero(~found & ~self.unreadable)
        if len(lost):
            k = np.searchsorted(idx, lost)
            prev_f = idx[np.clip(k - 1, 0, len(idx) - 1)]
            next_f = idx[np.clip(k, 0, len(idx) - 1)]
            ok = (k > 0) & (k < len(idx)) & (next_f - prev_f <= 4)
            lo, pf, nf = lost[ok], prev_f[ok], next_f[ok]
            for c in range(2):
                uv0[lo, c] = np.interp(lo, idx, self.uv[idx, c])
            vel[lo] = (self.uv[nf] - self.uv[pf]) / (nf - pf)[:, None]
            cand[lo] = True
        smear = np.nan_to_num(vel) * self.exposure_frames
        keep = found & (np.hypot(*(smear - self.smear).T) < self.opt.refit_smear_tol_px)
        new_chi2 = list(self.chi2[keep])
        frames = np.flatnonzero(cand & ~keep)
        self.refits += len(frames)
        r_start = float(np.median(self.radius[found]))
        ref = float(np.median(self.chi2[found]))
        recovered = 0
        for b0 in range(0, len(frames), self.opt.batch_frames):
            fr, wins = [], []
            for i in frames[b0:b0 + self.opt.batch_frames]:
                try:
                    wins.append(self._fit_window(int(i), uv0[i]))
                    fr.append(int(i))
                except FrameReadError:
                    self.unreadable[i] = True
            if not fr:
                continue
            data = np.stack([w[2] for w in wins])
            wbase = np.stack([w[3] for w in wins])
            origins = np.array([[w[0], w[1]] for w in wins])
            bg0 = np.array([self._background0(w[2]) for w in wins])
            res = self.fitter.fit(data, wbase, origins, uv0[fr], np.full(len(fr), r_start), bg0,
                                  smear[fr])
            for k, i in enumerate(fr):
                good = (res.status[k] == FIT_OK and self._inside(res.uv_px[k])
                        and np.isfinite(res.chi2[k])
                        and np.hypot(*(res.uv_px[k] - uv0[i])) < 3.0 + 0.5 * np.hypot(*smear[i]))
                was = found[i]
                if good and not was:
                    att = -np.log(np.clip(wins[k][2], 1e-4, None))
                    c = self.filter.search(att, max_candidates=1, origin=(wins[k][0], wins[k][1]))
                    snr = c[0].snr if c and np.hypot(c[0].u - res.uv_px[k][0],
                                                     c[0].v - res.uv_px[k][1]) < self.d_mid else 0
                    good = (snr >= self.opt.min_snr_window
                            and res.chi2[k] < self.opt.chi2_factor * ref)
                    if good:
                        self.snr[i] = snr
                        recovered += 1
                if good:
                    self.uv[i] = res.uv_px[k]
                    self.radius[i] = res.radius_px[k]
                    self.err[i] = res.err[k]
                    self.chi2[i] = res.chi2[k]
                    self.edge[i] = wins[k][4]
                    self.smear[i] = smear[i]
                    new_chi2.append(res.chi2[k])
                elif was:
                    self.low[i] = True      # the exposure model did not hold: not confident
        if new_chi2:
            self.chi2_ref = float(np.median(new_chi2))
        return recovered

    def recover_predicted(self, frames, uv_pred, smear, radius_px, min_snr):
        """Look for the tracer in lost frames at positions predicted by a motion model.

        For each frame the matched filter's peak within ``radius_px`` of
        ``uv_pred`` (SNR >= ``min_snr``; over so few pixels the noise floor is
        about 2.6) is fitted with the exposure model of the predicted smear and
        kept when the fit holds and stays within ``radius_px``.
        Returns the number of frames recovered.
        """
        ref = self.chi2_ref if self.chi2_ref is not None else float(
            np.nanmedian(self.chi2)) if np.isfinite(self.chi2).any() else np.inf
        todo = []
        for i, uv, sm in zip(frames, uv_pred, smear):
            i = int(i)
            if np.isfinite(self.uv[i, 0]) or self.unreadable[i] or not self._inside(uv):
                continue
            try:
                cand, search = self._window_search(i, uv, radius_px, min_snr=min_snr,
                                                   radius_px=radius_px)
            except FrameReadError:
                self.unreadable[i] = True
                continue
            if cand is None or math.hypot(cand.u - uv[0], cand.v - uv[1]) > radius_px:
                continue
            cuv = np.array([cand.u, cand.v])
            win = self._fit_window(i, cuv, search)
            todo.append((i, cuv, np.asarray(sm, float), cand.snr, win, uv))
        if not todo:
            return 0
        data = np.stack([w[4][2] for w in todo])
        wbase = np.stack([w[4][3] for w in todo])
        origins = np.array([[w[4][0], w[4][1]] for w in todo])
        bg0 = np.array([self._background0(w[4][2]) for w in todo])
        r0 = np.full(len(todo), float(np.nanmedian(self.radius)))
        res = self.fitter.fit(data, wbase, origins, np.stack([w[1] for w in todo]), r0, bg0,
                              np.stack([w[2] for w in todo]))
        n_rec = 0
        for k, (i, cuv, sm, snr, win, uv) in enumerate(todo):
            if (res.status[k] == FIT_OK and self._inside(res.uv_px[k])
                    and res.chi2[k] < self.opt.chi2_factor * ref
                    and math.hypot(*(res.uv_px[k] - uv)) <= radius_px):
                self.uv[i] = res.uv_px[k]
                self.radius[i] = res.radius_px[k]
                self.err[i] = res.err[k]
                self.chi2[i] = res.chi2[k]
                self.snr[i] = snr
                self.edge[i] = win[4]
                self.smear[i] = sm
                n_rec += 1
        return n_rec

    def recover_layer(self, seg_a, seg_b, la, fb, max_speed_m_s, n_sub=12):
        """Look for the tracer across the flowing layer between two fixed-bed segments.

        The passage is one straight run from segment ``a``'s rotation (left at
        ``t_exit``) to segment ``b``'s (joined at ``t_entry``), dipping below the chord,
        at a constant acceleration (:func:`tracking.motion.layer_trail_paths`). Every
        combination of exit, entry and dip on a grid at constant speed (run no faster
        than ``max_speed_m_s``) predicts each frame's smear; its score is the sum over
        the frames ``la..fb`` of the matched filter's response averaged along the
        predicted smear (the response to the smeared shadow, by linearity), in units
        of that average's noise. Around the best, the acceleration, exit, entry and dip
        are refined by the same score (:meth:`_refine_speed_profile`). The best
        combination's smears start the
        exposure-model fits of the lost frames. A second combination, as good within
        ``0.9`` of the score but placing some frame a diameter away, makes the
        passage ambiguous: its frames are kept flagged low-confidence.

        Returns
        -------
        n_recovered : int
        info : dict or None
            ``score``, ``second_score`` (a distinct combination), ``t_exit_s``,
            ``t_entry_s``, ``dip_px``, ``alpha`` (the run's acceleration, see
            :func:`tracking.motion.layer_trail_paths`), ``exit_m``, ``entry_m``,
            ``frames``.
        """
        from .motion import layer_trail_paths

        g = self.g
        period = 1.0 / self.rate
        T = self.exposure_frames * period
        s = self.frame_start_s
        frames = np.arange(la, fb + 1)
        lost = [int(i) for i in frames if not np.isfinite(self.uv[i, 0]) and not self.unreadable[i]]
        if not lost:
            # nothing to look for: the layer's depth stays the chord-and-size one. (Fitting
            # the passage anyway carried the depth at 60 frames/s, 22 -> 0.7 mm RMS on the
            # independent bench, but on the forward model's sharp frames, whose sizes are
            # good, it was worse than the size: 0.33 -> 0.78 mm; not kept.)
            return 0, None
        ref = lost
        sub = (np.arange(n_sub) + 0.5) / n_sub
        tq = np.concatenate([s[frames][:, None] + T * sub[None, :],
                             s[frames][:, None] + T * np.array([0.0, 0.5, 1.0])[None, :]], axis=1)
        nq = tq.shape[1]
        t_exit = np.linspace(s[la] + 0.5 * T, s[ref[0]] + T, 13)
        t_entry = np.linspace(s[ref[-1]], s[fb] + 0.5 * T, 13)
        m_px = g.source_to_detector_m / g.source_to_axis_m / g.pixel_size_m
        d_max = 6e-3 * m_px
        dips = np.linspace(-d_max, d_max, 2 * int(math.ceil(d_max / max(self.d_mid / 3, 1))) + 1)
        fast = not self.opt.reference_post_pass
        uv, combos, ends = layer_trail_paths(g, seg_a, seg_b, t_exit, t_entry, dips,
                                             tq.ravel(), max_speed_m_s=max_speed_m_s,
                                             fast=fast)
        if not len(combos):
            return 0, None
        uv = uv.reshape(len(combos), len(frames), nq, 2)
        maps = {}
        per_frame = self._passage_scores(frames, uv, n_sub, fast, maps)
        score = per_frame.sum(axis=1)
        best = int(np.argmax(score))
        t_step = float(t_exit[1] - t_exit[0])
        if maps:
            uv, combos, ends, per_frame, t_step = self._refine_speed_profile(
                seg_a, seg_b, frames, tq, t_exit, t_entry, uv, combos, ends, per_frame,
                best, max_speed_m_s, n_sub, fast, maps)
            score = per_frame.sum(axis=1)
            best = int(np.argmax(score))
        lost_k = np.array([int(np.flatnonzero(frames == i)[0]) for i in ref])
        mids = uv[:, lost_k, -2]                                  # (m, n_lost, 2)
        smear = uv[best, lost_k, -1] - uv[best, lost_k, -3]
        # a distinct solution: some frame a smear or more (and two diameters) from the best
        # one's -- not the same passage a little earlier or later -- scoring within two
        # standard deviations of the lost frames' sum (unit noise per frame)
        dist = np.hypot(*(mids - mids[best][None]).transpose(2, 0, 1))        # (m, n_lost)
        far = np.any(dist > np.maximum(2 * self.d_mid, 0.75 * np.hypot(*smear.T))[None], axis=1)
        second = float(score[far].max()) if far.any() else -np.inf
        ambiguous = score[best] - second < 2.0 * math.sqrt(len(ref))
        snr_lost = per_frame[best, lost_k]
        detected = float(np.sum(snr_lost) / math.sqrt(len(ref))) >= self.opt.min_snr_predicted
        # the combinations weighted by their likelihood: for a shadow of SNR a_k in frame k,
        # log L = sum_k a_k z_k (z the matched filter's SNR at the combination's smear), a_k
        # taken as the best combination's; the spread of the mid-exposure positions so
        # weighted is the model's own error
        loglik = per_frame @ np.maximum(per_frame[best], 0.0)
        wts = np.exp(loglik - loglik[best])
        spread = np.sqrt(np.sum(wts[:, None, None] * (mids - mids[best][None]) ** 2, axis=0)
                         / np.sum(wts))
        # at least a tenth of a diameter, and half the finest exit/entry step searched
        # (the grid's, refined by the pattern search) along the smear
        step = t_step / max(T, 1e-9)
        spread_raw = spread
        spread = np.maximum(spread, np.hypot(0.1 * self.d_mid, 0.5 * step * np.abs(smear)))
        info = dict(score=float(score[best]), second_score=second, t_exit_s=float(combos[best, 0]),
                    t_entry_s=float(combos[best, 1]), dip_px=float(combos[best, 2]),
                    alpha=float(combos[best, 3]),
                    exit_m=ends[best, 0], entry_m=ends[best, 1], frames=(int(la), int(fb)),
                    ambiguous=bool(ambiguous), detected=bool(detected),
                    frame_snr=snr_lost.tolist(), lost=lost, uv_lost=mids[best],
                    seg_a=seg_a, seg_b=seg_b, uv_model=uv[best, :, -2],
                    smear_model=uv[best, :, -1] - uv[best, :, -3], spread=spread,
                    spread_raw=spread_raw)
        if not detected:
            return 0, info
        # a fit must stay within three of the passage's own errors (a bead beside the
        # smear pulls a weak fit off the line)
        radius = 3.0 * np.hypot(*spread.T) + 1.0
        fitted = self._fit_predicted(lost, mids[best], smear, radius, snr=snr_lost,
                                     min_snr=2.0)
        n = len(fitted)
        r_med = float(np.nanmedian(self.radius))
        for k, i in enumerate(lost):
            if i in fitted:
                continue
            # no fit holds: the passage's own position, flagged, with its spread as error
            self.uv[i] = mids[best][k]
            self.radius[i] = r_med
            self.err[i] = np.nan
            self.err[i, :2] = spread[k]
            self.err[i, 2] = r_med                      # the size says nothing here
            self.chi2[i] = np.nan
            self.snr[i] = snr_lost[k]
            self.smear[i] = smear[k]
            self.low[i] = True
            self.from_passage[i] = True
            n += 1
        if ambiguous:
            self.low[lost] = True
        return n, info

    def _refine_speed_profile(self, seg_a, seg_b, frames, tq, t_exit, t_entry, uv, combos,
                              ends, per_frame, best, max_speed_m_s, n_sub, fast, maps,
                              n_iter=5):
        """The passage grid's candidates with a speed profile along the run, refined
        around the best constant-speed one (:meth:`recover_layer`).

        ``alpha`` (the run's fraction ``tau + alpha tau (tau - 1)``, a constant
        acceleration ``2 alpha L / T^2`` over the run's length ``L`` and time ``T``) is
        scanned with the best exit, entry and dip, in steps that move the run's middle
        by a third of a diameter in the image, up to ``TrackOptions.layer_alpha_max`` and
        to what gravity allows (``|2 alpha L / T^2| <= g``). Then a pattern search: the
        3 x 3 x 3 x 3 neighbours of the best (exit, entry, dip, alpha; one grid step,
        one alpha step), moving to the best, halving the steps when the centre stays
        best, ``n_iter`` times (the grid's steps are too coarse to place the run's ends
        to a fraction of a frame). Every candidate is scored on the grid's windows
        (``maps``, see :meth:`_passage_scores`). Returns the grid's ``uv, combos, ends,
        per_frame`` with the new candidates appended (of ``uv`` only the last three
        query times, the exposures' start, middle and end).
        """
        from .motion import layer_trail_paths

        g = self.g
        te, tn, dip = (float(v) for v in combos[best, :3])
        length_m = float(np.linalg.norm(ends[best, 1] - ends[best, 0]))
        img, _ = g.project(ends[best])
        length_px = float(np.hypot(*(img[1] - img[0])))
        a_max = min(self.opt.layer_alpha_max,
                    9.81 * (tn - te) ** 2 / (2.0 * max(length_m, 1e-9)))
        a_step = 4.0 * (self.d_mid / 3.0) / max(length_px, 1.0)
        n_a = int(a_max / a_step)
        dips = np.unique(combos[:, 2])
        d_lim = float(np.max(np.abs(dips)))
        steps = np.array([t_exit[1] - t_exit[0], t_entry[1] - t_entry[0],
                          dips[1] - dips[0] if len(dips) > 1 else self.d_mid / 3.0,
                          a_step if n_a >= 1 else 0.0])
        lo = np.array([t_exit[0], t_entry[0], -d_lim, -a_max])
        hi = np.array([t_exit[-1], t_entry[-1], d_lim, a_max])
        # of the paths only the exposures' start, middle and end (the last three query
        # times) are used after the scores: the grid's full paths are not copied
        parts = [(uv[:, :, -3:], combos, ends, per_frame)]
        nf, nq = uv.shape[1], uv.shape[2]

        def add(axes):
            axes = [np.unique(np.clip(a, l, h)) for a, l, h in zip(axes, lo, hi)]
            u, c, e = layer_trail_paths(g, seg_a, seg_b, axes[0], axes[1], axes[2], tq.ravel(),
                                        alpha=axes[3], max_speed_m_s=max_speed_m_s, fast=fast)
            if len(c):
                u = u.reshape(len(c), nf, nq, 2)
                parts.append((u[:, :, -3:], c, e,
                              self._passage_scores(frames, u, n_sub, fast, maps)))

        def current_best():
            sc = np.concatenate([p[3].sum(axis=1) for p in parts])
            return np.concatenate([p[1] for p in parts])[int(np.argmax(sc))]

        if n_a >= 1:
            add([[te], [tn], [dip], a_step * np.arange(-n_a, n_a + 1)])
        centre = current_best()
        for _ in range(n_iter):
            add([centre[k] + steps[k] * np.array([-1.0, 0.0, 1.0]) for k in range(4)])
            new = current_best()
            if np.array_equal(new, centre):
                steps = 0.5 * steps
            centre = new
        out = [np.concatenate([p[k] for p in parts]) for k in range(4)]
        _, first = np.unique(out[1], axis=0, return_index=True)     # each candidate once
        keep = np.sort(first)
        return tuple(a[keep] for a in out) + (float(steps[0]),)

    def _passage_scores(self, frames, uv, n_sub, fast, maps=None):
        """Per candidate and frame of a passage, the matched filter's response averaged
        along the candidate's smear (its first ``n_sub`` points of ``uv (m, n_frames,
        nq, 2)``) in units of that average's noise, ``(m, n_frames)``.

        The response is taken over the window holding every candidate's points. The
        first and last frame (the segments' own, on their arcs for nearly every
        candidate: they would weigh a smear's length, not its place) score 0.
        ``fast`` takes the box and the averages with the numba kernels of
        :mod:`tracking._layer_kernels` (the same arithmetic as numpy's, the reference).
        ``maps`` (a dict, filled when empty): per frame the response, its origin and
        its noise, so that later candidates are scored on the same windows (a window's
        noise estimate depends on what it holds; scores from other windows would not
        compare).
        """
        from ._layer_kernels import mean_response, points_box
        from .motion import sample_response

        h = self.filter.half
        reuse = bool(maps)
        if reuse:
            box = None
        elif fast:
            box = points_box(uv, n_sub)
        else:
            pts = uv[:, :, :n_sub].transpose(1, 0, 2, 3).reshape(len(frames), -1, 2)
            box = np.column_stack([np.nanmin(pts, axis=1), np.nanmax(pts, axis=1)])
        per_frame = np.zeros((len(uv), len(frames)))
        for k in range(1, len(frames) - 1):
            i = int(frames[k])
            if reuse:
                if k not in maps:
                    continue
                resp, r0, c0, sigma = maps[k]
            else:
                got = self._response_window(i, box[k], h)
                if got is None:
                    continue
                resp, r0, c0, sigma = got
                if maps is not None:
                    maps[k] = got
            length = np.hypot(*(uv[:, k, -1] - uv[:, k, -3]).T)
            n_eff = np.maximum(1.0, length / self.d_mid)
            if fast:
                mean = mean_response(np.ascontiguousarray(resp, np.float64), float(r0 + h),
                                     float(c0 + h), np.ascontiguousarray(uv[:, k]), n_sub)
            else:
                mean = np.mean(sample_response(resp, (r0 + h, c0 + h), uv[:, k, :n_sub]),
                               axis=1)
            per_frame[:, k] = mean / sigma * np.sqrt(n_eff)
        return per_frame

    def _response_window(self, i, box, h):
        """The matched filter's response over frame ``i``'s window around ``box``
        (``u_min, v_min, u_max, v_max``), its origin ``r0, c0`` and its noise; None
        where the window is too small or unreadable."""
        lo = np.floor(box[:2]).astype(int) - h - 3
        hi = np.ceil(box[2:]).astype(int) + h + 4
        c0, r0 = max(lo[0], 0), max(lo[1], 0)
        c1, r1 = min(hi[0], self.cols), min(hi[1], self.rows)
        if c1 - c0 < 2 * h + 4 or r1 - r0 < 2 * h + 4:
            return None
        try:
            raw = self.src.read_window(i, r0, r1, c0, c1)
        except FrameReadError:
            return None
        resp = self.filter.response(self.corr.attenuation(raw, r0, c0))
        return np.ascontiguousarray(resp, np.float64), r0, c0, self.filter.noise(resp)

    def _fit_predicted(self, frames, uv_pred, smear, radius_px, snr, min_snr):
        """Fit frames at predicted positions with predicted smears (no detection step);
        keep the fits that hold and stay within ``radius_px``. Returns the frames kept."""
        ref = self.chi2_ref if self.chi2_ref is not None else float(np.nanmedian(self.chi2))
        todo = []
        for k, i in enumerate(frames):
            if snr[k] < min_snr or not self._inside(uv_pred[k]):
                continue
            try:
                todo.append((int(i), k, self._fit_window(int(i), uv_pred[k])))
            except FrameReadError:
                self.unreadable[i] = True
        if not todo:
            return set()
        data = np.stack([w[2] for _, _, w in todo])
        wbase = np.stack([w[3] for _, _, w in todo])
        origins = np.array([[w[0], w[1]] for _, _, w in todo])
        bg0 = np.array([self._background0(w[2]) for _, _, w in todo])
        kk = [k for _, k, _ in todo]
        r0 = np.full(len(todo), float(np.nanmedian(self.radius)))
        res = self.fitter.fit(data, wbase, origins, uv_pred[kk], r0, bg0, smear[kk])
        fitted = set()
        for j, (i, k, win) in enumerate(todo):
            if (res.status[j] == FIT_OK and self._inside(res.uv_px[j])
                    and res.chi2[j] < self.opt.chi2_factor * ref
                    and math.hypot(*(res.uv_px[j] - uv_pred[k])) <= radius_px[k]):
                self.uv[i] = res.uv_px[j]
                self.radius[i] = res.radius_px[j]
                self.err[i] = res.err[j]
                self.chi2[i] = res.chi2[j]
                self.snr[i] = snr[k]
                self.edge[i] = win[4]
                self.smear[i] = smear[k]
                fitted.add(i)
        return fitted

    def fill_gaps(self, max_misses=2):
        """Close runs of lost frames from both sides by constant-velocity prediction.

        The first pass tracks forward only and, after a few frames without a
        detection, waits for a whole-frame search (SNR >= ``min_snr``). Here
        each gap is entered from the frame before it (forwards) and from the
        frame after it (backwards), predicting at the velocity of the two
        nearest found frames, and searched within a radius growing with the
        frames since the last detection (SNR >= ``min_snr_window``); up to
        ``max_misses`` frames in a row may be missed. Returns the frames found.
        """
        total = 0
        for direction in (1, -1):
            found = np.isfinite(self.uv[:, 0])
            lost = ~found & ~self.unreadable
            i = 0
            order = range(self.n) if direction == 1 else range(self.n - 1, -1, -1)
            last, prev, misses = None, None, 0
            for i in order:
                if found[i]:
                    prev, last, misses = last, i, 0
                    continue
                if not lost[i] or last is None or misses > max_misses:
                    continue
                if prev is not None and abs(last - prev) <= 3:
                    vel = (self.uv[last] - self.uv[prev]) / (last - prev)
                else:
                    vel = np.zeros(2)
                gap = i - last
                uv = self.uv[last] + vel * gap
                radius = 2.0 + 0.3 * abs(gap) * max(float(np.hypot(*vel)), 1.0)
                got = self.recover_predicted([i], uv[None], (vel * self.exposure_frames)[None],
                                             radius, self.opt.min_snr_window)
                if got:
                    found[i] = True
                    prev, last, misses = last, i, 0
                    total += 1
                else:
                    misses += 1
        return total

    def times(self, upto=None):
        """Mid-exposure time [s] of each frame's measurement (rolling shutter: of its row)."""
        n = self.n if upto is None else upto
        v = np.nan_to_num(self.uv[:n, 1])
        return (self.frame_start_s[:n] + 0.5 * self.exposure_frames / self.rate
                + v * self.g.row_readout_s)

    # -------------------------------------------------------------- output
    def columns(self, upto, depth=None, sigma_depth=None, fixed_bed=None, flagged=None,
                sigma_uv_scale=1.0):
        """Track columns of frames ``[0, upto)``."""
        sl = slice(0, upto)
        uv = self.uv[sl]
        found = np.isfinite(uv[:, 0])
        r = self.radius[sl]
        w_size = np.where(found, self.g.depth_from_apparent_diameter(2 * np.where(found, r, 1.0),
                                                                      np.where(found[:, None], uv, 0.0)),
                          np.nan)
        s_w_size = depth_sigma_from_radius(self.g, np.where(found, r, 1.0), self.err[sl, 2],
                                           np.where(found[:, None], uv, 0.0))
        w = w_size if depth is None else depth[sl]
        s_w = s_w_size if sigma_depth is None else sigma_depth[sl]
        pos, sig = positions_and_sigmas(self.g, np.where(found[:, None], uv, 0.0),
                                        np.where(found, w, 1.0),
                                        self.err[sl, :2] * sigma_uv_scale,
                                        np.where(found, s_w, 0.0))
        pos[~found] = np.nan
        sig[~found] = np.nan
        flags = np.zeros(upto, np.uint8)
        flags[~found] |= FLAG_LOST
        ref = self.gate.reference if self.chi2_ref is None else self.chi2_ref
        low = found & ((self.chi2[sl] > 2.5 * ref) | self.edge[sl] | self.low[sl])
        if flagged is not None:
            low |= found & flagged[sl]
        flags[low] |= FLAG_LOW_CONFIDENCE
        frame = np.arange(upto)
        cols = dict(t=self.times(upto), x=pos[:, 0], y=pos[:, 1], z=pos[:, 2], frame=frame,
                    sigma_x=sig[:, 0], sigma_y=sig[:, 1], sigma_z=sig[:, 2], flags=flags,
                    u_px=uv[:, 0], v_px=uv[:, 1], apparent_diameter_px=2 * r,
                    depth_m=np.where(found, w, np.nan), sigma_depth_m=np.where(found, s_w, np.nan),
                    fixed_bed=(np.zeros(upto) if fixed_bed is None else
                               fixed_bed[sl].astype(float)),
                    snr=self.snr[sl])
        return cols, w_size, s_w_size

    def write_through(self, upto):
        """Append the size-depth track's rows up to frame ``upto``."""
        if upto <= self.written:
            return
        cols, _, _ = self.columns(upto)
        # a size-only depth may put a sample beyond the tumbler, which the track file
        # refuses (trackfile.RADIUS_MARGIN_FRACTION): write it as lost, its u, v kept
        from tumblerlab.trackfile import RADIUS_MARGIN_FRACTION

        r = np.sqrt(cols["x"] ** 2 + cols["y"] ** 2 + cols["z"] ** 2)
        with np.errstate(invalid="ignore"):
            beyond = r > (1.0 + RADIUS_MARGIN_FRACTION) * self.g.tumbler_radius_m
        for c in ("x", "y", "z"):
            cols[c] = np.where(beyond, np.nan, cols[c])
        cols["flags"] = np.where(beyond, cols["flags"] | FLAG_LOST, cols["flags"]).astype(np.uint8)
        self.writer.append(self.name, **{k: v[self.written:upto] for k, v in cols.items()})
        self.written = upto


def _resolve_geometry(geometry):
    if isinstance(geometry, Geometry):
        return geometry
    return Geometry.from_toml(geometry)


def track(stack, geometry, out_path, *, flat=None, dark=None, frame_rate_hz=None, qa_dir=None,
          options: TrackOptions | None = None, progress=True, timestamps=None) -> TrackResult:
    """Track the tracer through a recording and write its path.

    Parameters
    ----------
    stack : str, Path or FrameSource
        The recording (see :func:`tracking.io.open_stack`).
    geometry : Geometry, str or Path
        The geometry, or its TOML file.
    out_path : str or Path
        Track file to write (tracks ``<name>`` and ``<name>.size_depth``).
    flat, dark : ndarray, str or Path, optional
        Open-beam and dark frames.
    frame_rate_hz : float, optional
        Overrides the recording's and the geometry file's frame rate.
    qa_dir : str or Path, optional
        Folder for the QA figure.
    options : TrackOptions, optional
    progress : bool
        Show a progress bar.
    timestamps : str or Path, optional
        CSV of per-frame times (one column of seconds); default the
        ``<stack>.timestamps.csv`` beside the recording, else the file's own
        (TIFF tags, video PTS), else ``i / rate``.

    Returns
    -------
    TrackResult
    """
    from tqdm import tqdm

    start = time.perf_counter()
    options = options or TrackOptions()
    g = _resolve_geometry(geometry)
    src = (attach_timestamps(stack, timestamps) if isinstance(stack, FrameSource)
           else open_stack(stack, timestamps))
    try:
        if tuple(src.shape) != tuple(g.image_shape_px):
            raise ConfigError(f"{g.path}: image_shape_px = {list(g.image_shape_px)} but "
                              f"{src.path} has frames of {list(src.shape)} (rows, cols)")
        rate = frame_rate_hz or src.frame_rate_hz or g.frame_rate_hz
        drops = (dropped_frames(src.timestamps_s, 1.0 / rate if rate else None)
                 if src.timestamps_s is not None and len(src) > 1 else None)
        rate = rate or (1.0 / drops.period_s if drops else None)
        if not rate or not np.isfinite(rate) or rate <= 0:
            raise TumblerError(f"{src.path}: the recording does not tell its frame rate; give "
                               f"--frame-rate or [recording] frame_rate_hz in {g.path}")
        if len(src) < 1:
            raise TumblerError(f"{src.path}: the recording has no frames")
        exposure, exposure_from = _exposure(options, src, g, float(rate))
        flat_a = _reference(flat, src.shape, "flat")
        dark_a = _reference(dark, src.shape, "dark")
        frame0 = src.read(0)
        full_scale = _full_scale(src, frame0)
        calib = {"exposure_s": exposure, "exposure_from": exposure_from}
        polarity = options.polarity
        if polarity is None:
            polarity, contrast = estimate_polarity(frame0 if flat_a is None else
                                                   np.asarray(frame0, float) / flat_a * np.mean(flat_a),
                                                   g, dark_a, full_scale)
            calib["polarity_contrast"] = contrast
        calib["polarity"] = int(polarity)
        i0 = None if flat_a is not None else Corrector.estimate_i0(frame0, dark_a, polarity,
                                                                   full_scale)
        corr = Corrector(src.shape, flat_a, dark_a, i0, polarity, full_scale)
        outline = estimate_outline(corr.attenuation(frame0))
        estimate_centre = options.estimate_centre or "centre_px" in g.unspecified
        if "axis_angle_rad" in g.unspecified and not options.estimate_axis:
            options = dataclasses.replace(options, estimate_axis=True)
        if outline is not None:
            calib.update(outline_centre_u_px=outline.centre_px[0],
                         outline_centre_v_px=outline.centre_px[1],
                         outline_centre_err_px=outline.centre_err_px,
                         outline_radius_px=outline.radius_px,
                         outline_radius_err_px=outline.radius_err_px,
                         outline_radius_expected_px=g.outline_radius_px())
            sod, sod_err = outline.source_to_axis_m(g)
            calib.update(source_to_axis_from_outline_m=sod,
                         source_to_axis_from_outline_err_m=sod_err)
            if estimate_centre:
                g = g.replace(centre_px=tuple(outline.centre_px))
        elif estimate_centre:
            raise TumblerError(f"{src.path}: frame 0 shows no closed container outline, so the "
                               f"centre cannot be estimated; give centre_px in {g.path}")
        out_path = Path(out_path)
        meta = TrackMetadata(source="experiment", **g.case_metadata(),
                             producer="tumblerlab.tracking",
                             config_text=g.source_text or g.to_toml(),
                             extra={"stack": str(src.path), "depth_method": "size"})
        writer = TrackWriter(out_path, "w", file_metadata=meta)
        run = _Run(src, g, corr, options, float(rate), writer, progress, exposure)
        if src.timestamps_s is not None:
            calib.update(timestamps_from=str(src.timestamps_from),
                         n_dropped_frames=drops.n_dropped if drops else 0)
            if drops and drops.gaps:
                calib["dropped_after_frames"] = " ".join(f"{i}:{m}" for i, m, _ in drops.gaps)
                run.notes.append(drops.summary(f"{src.path} (timestamps from "
                                               f"{src.timestamps_from})"))
        if src.damaged:
            calib["recording_damaged"] = src.damaged
            run.notes.append(f"{src.path}: {src.damaged}")
        writer.create_track(run.name, columns=_COLUMNS, column_units=_EXTRA_COLUMNS)
        bar = tqdm(total=len(src), desc="track", unit="frame", disable=not progress)
        i = 0
        try:
            for i in range(len(src)):
                run.step(i)
                if (i + 1) % options.batch_frames == 0:
                    run.flush()
                    if run.settled(i + 1) - run.written >= options.write_every_frames:
                        run.write_through(run.settled(i + 1))
                    bar.update(i + 1 - bar.n)
            i = len(src)
        except TumblerError as exc:
            _save_partial(run, i, writer, bar)
            raise TumblerError(f"{exc} (frames 0..{i - 1} were tracked and written to "
                               f"{out_path}, track '{run.name}')") from None
        except KeyboardInterrupt:
            _save_partial(run, i, writer, bar)   # Ctrl-C keeps every finished frame
            raise
        run.flush(wait=True)
        run.pool.shutdown()
        run.write_through(len(src))
        bar.update(len(src) - bar.n)
        bar.close()
        try:
            result = _finish(run, g, options, calib, writer, out_path, meta)
        finally:
            writer.close()
        for line in result.warnings:
            print(f"WARNING: {line}", file=sys.stderr)
        if qa_dir is not None:
            from .qa import qa_figure, qa_movie

            calib["qa_figure"] = str(qa_figure(result, src, corr, qa_dir))
            calib["qa_movie"] = str(qa_movie(result, src, corr, qa_dir))
        result.elapsed_s = time.perf_counter() - start
        result.unreadable_frames = dict(src.unreadable_frames)
        return result
    finally:
        src.close()


def _save_partial(run, upto, writer, bar):
    """Fit what is queued and write the size-depth track up to frame ``upto``."""
    run.flush(wait=True)
    run.write_through(upto)
    run.pool.shutdown()
    writer.close()
    bar.close()


def _exposure(options, src, g, rate):
    """Exposure per frame [s] and where it came from (option, file, geometry, default)."""
    for value, where in ((options.exposure_s, "option"), (getattr(src, "exposure_s", None),
                                                          "recording"),
                         (g.exposure_s, "geometry")):
        if value is not None:
            if not np.isfinite(value) or value < 0:
                raise ConfigError(f"{g.path}: exposure_s must be >= 0 s; got {value} ({where})")
            if value > 1.0 / rate * (1 + 1e-6):
                raise ConfigError(f"{g.path}: exposure_s = {value} s is longer than the frame "
                                  f"period 1/{rate:g} Hz = {1 / rate:.4g} s ({where})")
            return float(value), where
    return 1.0 / rate, "default: one frame period"


def _reference(value, shape, what):
    if value is None:
        return None
    if isinstance(value, (str, Path)):
        return load_reference_frame(value, shape, what)
    arr = np.asarray(value, np.float64)
    if arr.shape != tuple(shape):
        raise TumblerError(f"{what} frame: shape {arr.shape}, the recording's frames {tuple(shape)}")
    return arr


def _finish(run, g, options, calib, writer, out_path, meta):
    """Exposure refit, solid-body segments, depth, flags, the final track."""
    from .motion import physical_flags

    n = run.n
    warnings = list(run.notes)
    calib["recovered_by_gap_filling"] = run.fill_gaps()
    if run.exposure_frames > 0:
        calib["recovered_by_exposure_refit"] = run.refit_exposure()
    solid, sig_scale = None, 1.0
    found = np.isfinite(run.uv[:, 0])
    cols, w_size, s_w_size = run.columns(n)
    depth, s_depth, fixed = w_size, s_w_size, np.zeros(n, bool)
    if options.solid_body and found.sum() >= 10:
        solid, g = _solid_body(run, g, options, calib, warnings)
        if solid is not None:
            depth, s_depth, fixed = solid.depth_m, solid.sigma_depth_m, solid.in_fixed_bed
            sig_scale = calib.get("sigma_uv_scale", 1.0)
    if solid is None:
        s_depth = np.hypot(s_w_size, options.size_systematic * np.nan_to_num(w_size))
        calib["size_systematic_rel"] = options.size_systematic
    if not (options.solid_body and found.sum() >= 10) and "opaque_diameter_m" in g.unspecified:
        raise TumblerError(f"{g.path}: [tracer] opaque_diameter_m is not given and the solid-body "
                           f"fit that would estimate it is off; give the core's diameter")
    cols, _, _ = run.columns(n, depth, s_depth, fixed, sigma_uv_scale=sig_scale)
    pos = np.column_stack([cols["x"], cols["y"], cols["z"]])
    sig = np.column_stack([cols["sigma_x"], cols["sigma_y"], cols["sigma_z"]])
    bad, counts, outside = physical_flags(g, cols["t"], pos, sig, fixed,
                                          max_speed_m_s=options.max_speed_m_s)
    calib.update({f"flagged_{k}": v for k, v in counts.items()})
    # a position outside the tumbler is not a position: one whose depth is vague is moved
    # along its ray to the tumbler's surface (and flagged below); the others are rejected
    vague = np.nan_to_num(s_depth, nan=np.inf) > options.max_sigma_depth_m
    depth = np.array(depth, float)
    r_max = g.tumbler_radius_m - 0.5 * g.tracer_diameter_m
    clamp = vague & (np.linalg.norm(np.nan_to_num(pos), axis=1) > r_max)
    if clamp.any():
        depth[clamp], ok = _depth_inside(g, run.uv[clamp], depth[clamp])
        idx = np.flatnonzero(clamp)
        outside[idx[ok]] = False
        outside[idx[~ok]] = True
        calib["moved_inside_tumbler"] = int(ok.sum())
    run.uv[outside] = np.nan
    fixed = fixed & ~outside
    # a fixed-bed frame beside a lost one may straddle the bed's exit or entry: not confident
    lost_now = ~np.isfinite(run.uv[:, 0])
    bad = bad | (fixed & (np.r_[lost_now[1:], False] | np.r_[False, lost_now[:-1]]))
    calib["flagged_depth_error"] = int(np.sum(vague & np.isfinite(run.uv[:, 0])))
    bad = bad | vague
    cols, _, _ = run.columns(n, depth, s_depth, fixed, flagged=bad, sigma_uv_scale=sig_scale)
    found = np.isfinite(run.uv[:, 0])
    n_found = int(found.sum())
    n_low = int(np.sum((cols["flags"] & FLAG_LOW_CONFIDENCE) > 0))
    calib["n_low_confidence"] = n_low
    at_floor = sorted(i for i in run.noise_floor if not found[i])
    calib["lost_at_noise_floor"] = len(at_floor)
    if at_floor:   # the reason those frames are lost (not a fault of the run)
        snr, floor = run.noise_floor[at_floor[0]]
        calib["lost_at_noise_floor_frames"] = " ".join(str(i) for i in at_floor)
        calib["lost_at_noise_floor_example"] = (f"frame {at_floor[0]}: SNR {snr:.2f} against "
                                                f"the noise floor {floor:.2f} of its search")
    if options.solid_body and (solid is None or not solid.segments):
        warnings.append("no fixed-bed (solid-body) segment was found: depth is from the "
                        "apparent size alone, with its large error; check omega, the axis and "
                        "the exposure")
    if n_found and n_low > 0.5 * n_found:
        warnings.append(f"{n_low} of {n_found} positions are flagged low-confidence")
    if n_found < 0.5 * n:
        warnings.append(f"the tracer was found in only {n_found} of {n} frames")
    omega = g.omega_rad_s if g.omega_rad_s is not None else calib.get("omega_estimate_rad_s", 0.0)
    extra = {"stack": meta.extra["stack"], "depth_method": "size+solid_body" if solid else "size",
             "n_frames": n, "n_found": n_found, "n_unreadable": int(run.unreadable.sum())}
    # the work done: whole-frame searches (acquisition) and second fits (exposure refit)
    calib.update(full_frame_searches=run.full_searches, exposure_refits=run.refits,
                 acquisitions_unconfirmed=run.acquisitions_dropped)
    extra.update({k: (float(v) if isinstance(v, (float, np.floating)) else v)
                  for k, v in calib.items() if v is not None and not (isinstance(v, float) and
                                                                      not math.isfinite(v))})
    if warnings:
        extra["warnings"] = " | ".join(warnings)
    final_meta = TrackMetadata(source="experiment", **g.case_metadata(omega),
                               producer="tumblerlab.tracking",
                               config_text=meta.config_text, extra=extra)
    writer.create_track(options.track_name, final_meta, columns=_COLUMNS,
                        column_units=_EXTRA_COLUMNS)
    writer.append(options.track_name, **cols)
    return TrackResult(path=out_path, n_frames=n, n_found=n_found,
                       n_lost=int(n - n_found), n_unreadable=int(run.unreadable.sum()),
                       frame_rate_hz=run.rate, geometry=g, solid=solid, calibration=calib,
                       columns=cols, warnings=warnings)


def _depth_inside(g, uv, depth):
    """Depths moved along each ray to the nearest point at the tracer's largest radius.

    Returns the depths and whether the ray meets that sphere at all.
    """
    r = g.tumbler_radius_m - 0.5 * g.tracer_diameter_m
    s = g.source_position_m
    d = g.deproject(uv, np.ones(len(uv))) - s            # P(w) = S + w d
    a = np.sum(d * d, axis=1)
    b = 2 * d @ s
    c = s @ s - r * r
    disc = b * b - 4 * a * c
    ok = disc >= 0
    sq = np.sqrt(np.where(ok, disc, 0.0))
    w1, w2 = (-b - sq) / (2 * a), (-b + sq) / (2 * a)
    near = np.where(np.abs(w1 - depth) < np.abs(w2 - depth), w1, w2)
    return np.where(ok, near, depth), ok


def _solid_body(run, g, options, calib, warnings):
    """Solid-body segments from the image motion, depth, self-calibration (see correct).

    Returns the :class:`SolidBodyResult` (or None) and the geometry (the core's
    diameter and the axis angle replaced by their estimates when asked).
    """
    from .correct import solid_body_depth

    found = np.isfinite(run.uv[:, 0]) & ~run.from_passage
    sol = None
    for rounds in range(3 if options.estimate_axis else 1):
        cols, w_size, s_w_size = run.columns(run.n)
        t = run.times()
        sol = solid_body_depth(g, t, run.uv, run.err[:, :2], w_size, s_w_size, found,
                               g.omega_rad_s, where=f"{run.src.path}",
                               size_systematic=options.size_systematic,
                               analytic=not options.reference_post_pass)
        if rounds == 0 and sol.segments:
            n_rec = _recover_along_motion(run, g, sol)
            calib["recovered_along_motion"] = n_rec
            if n_rec:
                found = np.isfinite(run.uv[:, 0]) & ~run.from_passage
                cols, w_size, s_w_size = run.columns(run.n)
                t = run.times()
                sol = solid_body_depth(g, t, run.uv, run.err[:, :2], w_size, s_w_size, found,
                                       g.omega_rad_s, where=f"{run.src.path}",
                                       size_systematic=options.size_systematic,
                                       analytic=not options.reference_post_pass)
        _record_solid(sol, calib)
        if not sol.segments:
            break
        angle, angle_err = estimate_axis_angle(g, np.where(found[:, None], run.uv, 0.0),
                                               np.where(found, sol.depth_m, 1.0), sol.segment)
        if not np.isfinite(angle):
            break
        alt = angle + math.pi if angle <= 0 else angle - math.pi
        if abs(math.remainder(alt - g.axis_angle_rad, 2 * math.pi)) < \
                abs(math.remainder(angle - g.axis_angle_rad, 2 * math.pi)):
            angle = alt
        calib.update(axis_angle_estimate_rad=angle, axis_angle_err_rad=angle_err)
        if not options.estimate_axis:
            break
        g = g.replace(axis_angle_rad=angle)
        run.g = g
    if "opaque_diameter_m" in g.unspecified:
        d_est = calib.get("opaque_diameter_estimate_m", math.nan)
        if not np.isfinite(d_est):
            raise TumblerError(f"{g.path}: [tracer] opaque_diameter_m is not given and it "
                               f"cannot be estimated from this recording (no fixed-bed segment "
                               f"seen across the beam); give the core's diameter")
        g = g.replace(opaque_diameter_m=float(d_est),
                      unspecified=tuple(k for k in g.unspecified if k != "opaque_diameter_m"))
        run.g = g
        run.fitter = run._make_fitter(g, options)
        run.refit_exposure()
        found = np.isfinite(run.uv[:, 0]) & ~run.from_passage
        cols, w_size, s_w_size = run.columns(run.n)
        sol = solid_body_depth(g, run.times(), run.uv, run.err[:, :2], w_size, s_w_size, found,
                               g.omega_rad_s, where=f"{run.src.path}",
                               size_systematic=options.size_systematic,
                               analytic=not options.reference_post_pass)
        _record_solid(sol, calib)
        calib["opaque_diameter_m_used"] = float(d_est)
    else:
        d_est = calib.get("opaque_diameter_estimate_m", math.nan)
        d_err = calib.get("opaque_diameter_estimate_err_m", math.nan)
        if np.isfinite(d_est) and abs(d_est - g.opaque_diameter_m) > max(
                3 * d_err, 0.05 * g.opaque_diameter_m):
            warnings.append(f"the core size looks wrong: opaque_diameter_m = "
                            f"{g.opaque_diameter_m * 1e3:.3f} mm in {g.path} but the fixed bed "
                            f"says {d_est * 1e3:.3f} +- {d_err * 1e3:.3f} mm (depth from size is "
                            f"rescaled by the fixed bed's calibration)")
    if sol is not None and sol.segments:
        _apply_passages(run, g, sol, calib)
    return sol, g


def _apply_passages(run, g, sol, calib):
    """Depth of the flowing-layer frames from the passages found by their smears.

    Frames whose exposure holds a passage's exit or entry leave the fixed bed
    (:func:`tracking.motion.passage_depth`). The dip below the straight run is a
    prior from 0 to ``TrackOptions.layer_dip_max_m`` (default four bed-particle
    diameters, ``[case] bed_particle_diameter_m``; 8 mm without it); the layer
    frames' sizes are not used for it (smeared, they are biased). A frame whose
    exposure holds the exit or the entry is flagged: its mid-exposure point lies
    anywhere along its smear (lateral error ``|smear| / sqrt(12)`` per coordinate).
    """
    from .motion import passage_depth

    passages = [p for p in run.layer_passages if p.get("detected")]
    calib["layer_passages"] = len(run.layer_passages)
    calib["layer_passages_detected"] = len(passages)
    calib["layer_passages_ambiguous"] = int(sum(p["ambiguous"] for p in passages))
    if not passages:
        return
    found = np.isfinite(run.uv[:, 0])
    _, w_size, s_w_size = run.columns(run.n)
    k = calib.get("size_depth_scale", 1.0)
    w_cal = w_size * k
    s_cal = np.hypot(s_w_size * k * calib.get("sigma_size_scale", 1.0),
                     calib.get("size_systematic_rel", 0.02) * np.nan_to_num(w_cal))
    bead = float(g.case.get("bed_particle_diameter_m") or 0.0)
    dip = run.opt.layer_dip_max_m
    if dip is None:
        dip = 4.0 * bead if bead > 0 else 8e-3
    s_fixed = sol.sigma_depth_m[sol.in_fixed_bed]
    s_typ = float(np.nanmedian(s_fixed)) if s_fixed.size else 0.0

    def s_at(i):
        v = sol.sigma_depth_m[i] if sol.in_fixed_bed[i] else math.nan
        return float(v) if np.isfinite(v) else s_typ
    ends = [(s_at(p["frames"][0]), s_at(p["frames"][1])) for p in passages]
    dep, sig, trans, pinfo = passage_depth(g, run.times(), run.uv,
                                           run.exposure_frames / run.rate, run.frame_start_s,
                                           passages, w_cal, s_cal, dip_m=dip,
                                           use_size=np.zeros(run.n, bool),   # prior only
                                           sigma_ends_m=ends)
    calib.update(layer_dip_estimate_m=pinfo["dip_m"], layer_dip_estimate_err_m=pinfo["dip_err_m"],
                 layer_dip_size_frames=pinfo["n_size"])
    # a transition frame's fit models a straight smear over an arc and a run, a layer
    # frame's fit a smear along which it is poorly held: their errors along the smear take
    # in the distance to the passage's own position (across it the fit is well held: its
    # own error); a measured distance in px, not scaled by the fixed bed's residuals
    s_uv = max(calib.get("sigma_uv_scale", 1.0), 1.0)
    fitted = found & ~run.from_passage
    misfit = _passage_misfit(run, passages, fitted & ~sol.in_fixed_bed & ~trans)
    for p in passages:
        la, fb = p["frames"]
        idx = np.arange(la, fb + 1)
        sel = fitted[idx] & (~sol.in_fixed_bed[idx] | trans[idx])
        for i, uvm, sm in zip(idx[sel], p["uv_model"][sel], p["smear_model"][sel]):
            dev = (run.uv[i] - uvm) / s_uv
            a = _smear_direction(sm, run.d_mid)
            if a is None:
                run.err[i, :2] = np.hypot(run.err[i, :2], np.abs(dev))
            else:
                run.err[i, :2] = np.sqrt(run.err[i, :2] ** 2 + (dev @ a) ** 2 * a ** 2)
        # a frame straddling the exit or the entry: anywhere along the passage's smear
        for i, sm in zip(idx, p["smear_model"]):
            if trans[i] and fitted[i]:
                run.err[i, :2] = np.hypot(run.err[i, :2], np.maximum(
                    np.abs(sm), np.abs(run.smear[i])) / math.sqrt(12.0))
                run.low[i] = True
        # a position from the passage alone: its likelihood spread, along and across
        for k, i in enumerate(p["lost"]):
            if run.from_passage[i]:
                run.err[i, :2] = _passage_error(p, k, misfit, run.d_mid) / s_uv
    calib["layer_transition_frames"] = int(np.sum(trans & found))
    if misfit is not None:
        calib.update(layer_spread_scale_along=misfit[0], layer_misfit_across_px=misfit[1],
                     layer_misfit_frames=misfit[2])
    use = np.isfinite(dep) & found & (~sol.in_fixed_bed | trans)
    sol.depth_m[use] = dep[use]
    sol.sigma_depth_m[use] = sig[use]
    sol.in_fixed_bed[trans] = False
    sol.segment[trans] = -1
    sol.in_layer = use if sol.in_layer is None else (sol.in_layer | use)
    calib.update(layer_frames_from_passages=int(use.sum()), layer_dip_prior_m=dip)


def _smear_direction(smear_px, d_px):
    """Unit vector along a smear (2,), or None where it is shorter than a diameter
    (no direction along which a fit is poorly held)."""
    length = float(np.hypot(*smear_px))
    return None if not length >= d_px else np.asarray(smear_px, float) / length


def _along_across(sigma_uv, a):
    """Per-coordinate errors ``sigma_uv`` (2,) seen along ``a`` and across it."""
    var = np.asarray(sigma_uv, float) ** 2
    return math.sqrt(var @ a ** 2), math.sqrt(var @ a[::-1] ** 2)


def _passage_error(p, k, misfit, d_px):
    """The image error (2,) [px] of lost frame ``k`` of passage ``p`` written from the
    passage's model alone (:meth:`_Run.recover_layer`).

    Along the predicted smear, the floored likelihood spread (the run's timing), times
    the along scale of :func:`_passage_misfit`; across it, the likelihood spread with
    the model's across misfit that the fitted layer frames show added in quadrature
    (the floor of a tenth of a diameter where fewer frames were fitted). Returned per
    image coordinate, the marginal of the two.
    """
    a = _smear_direction(p["smear_model"][p["lost"][k] - p["frames"][0]], d_px)
    floored = np.asarray(p["spread"][k], float)
    if a is None or misfit is None:
        return floored * (1.0 if misfit is None else misfit[0])
    s_a, _ = _along_across(floored, a)
    _, s_c = _along_across(p["spread_raw"][k], a)
    s_a *= misfit[0]
    s_c = math.hypot(s_c, misfit[1])
    n = a[::-1] * np.array([-1.0, 1.0])
    return np.sqrt(s_a ** 2 * a ** 2 + s_c ** 2 * n ** 2)


def _passage_misfit(run, passages, inner, min_frames=3):
    """The passages' model misfit as the layer frames fitted on their own show it.

    A frame fitted in the flowing layer measures its position independently of the
    passage's model (a straight run at a constant acceleration, a simplification of a
    tracer's path through the layer) wherever the fit is well held: across its smear.
    There the mean over those frames of ``dev_c^2 - sigma_c^2`` (``dev`` fit minus
    model, ``sigma`` the fit's own error, before the fixed bed's ``sigma_uv_scale``:
    where that scale is large, as on coarse samples, subtracting the scaled error would
    leave no misfit; so the estimate errs on the large side) is the model's own across
    variance, which the likelihood spread, taken within the model, does not hold. Along
    the smear the fit is poorly held and starts from the model's position, so its distance
    to the model understates the model's error there: it only scales the spread up,
    ``k^2`` the mean of ``(dev_a^2 - sigma_a^2) / spread_a^2`` (at least 1).

    Returns
    -------
    (k_along, misfit_across_px, n_frames) or None
        None below ``min_frames`` frames with a smear of a diameter or more.
    """
    q = []
    for p in passages:
        for k, i in enumerate(p["lost"]):
            j = i - p["frames"][0]
            a = _smear_direction(p["smear_model"][j], run.d_mid)
            if a is None or not inner[i] or not np.all(np.isfinite(run.err[i, :2])):
                continue
            dev = run.uv[i] - p["uv_model"][j]
            n = a[::-1] * np.array([-1.0, 1.0])
            s_a, s_c = _along_across(run.err[i, :2], a)
            spread_a, _ = _along_across(p["spread"][k], a)
            q.append((((dev @ a) ** 2 - s_a ** 2) / spread_a ** 2, (dev @ n) ** 2 - s_c ** 2))
    if len(q) < min_frames:
        return None
    m = np.mean(q, axis=0)
    return math.sqrt(max(m[0], 1.0)), math.sqrt(max(m[1], 0.0)), len(q)


def _recover_along_motion(run, g, sol, rounds=4):
    """Recover lost frames next to the fixed-bed segments and across the flowing layer.

    Beyond each segment's ends the prediction is its rigid rotation (position
    and smear); between two segments the straight run from one's exit to the
    next one's entry (a wider search: the tracer dips below it). Repeated while
    frames are recovered (each found frame lengthens the segment's reach).
    """
    from .motion import segment_point

    n = run.n
    t = run.times()
    dt = 1.0 / run.rate
    rad_pred = 2.0 + 0.1 * run.d_mid
    total = 0
    segs = sol.segments
    for _ in range(rounds):
        frames, uvs, smears = [], [], []
        for s in segs:
            om = s["omega_rad_s"]
            reach = int(max(3, math.ceil(0.4 / max(om * dt, 1e-9))))
            cand = [i for i in range(max(0, s["first_frame"] - reach), s["first_frame"])] + \
                [i for i in range(s["last_frame"] + 1, min(n, s["last_frame"] + 1 + reach))]
            cand = [i for i in cand if not np.isfinite(run.uv[i, 0])]
            if not cand:
                continue
            tt = run.frame_start_s[cand] + 0.5 * run.exposure_frames / run.rate
            uv, _ = g.project(segment_point(s, tt))
            uv1, _ = g.project(segment_point(s, tt + 1e-3))
            frames += cand
            uvs.append(uv)
            smears.append((uv1 - uv) / 1e-3 * run.exposure_frames / run.rate)
        if not frames:
            break
        got = run.recover_predicted(frames, np.concatenate(uvs), np.concatenate(smears),
                                    rad_pred, run.opt.min_snr_predicted)
        total += got
        if not got:
            break
    # across the flowing layer: one straight run from the exit to the next entry, searched
    # along the predicted smears (all the passage's frames at once)
    cap = 2.0 * math.sqrt(9.81 * g.tumbler_radius_m)
    run.layer_passages = []
    # measured across the beam only (a top or oblique view): looking along the axis the
    # segments' ends are the size's and the search was not validated there
    across = abs(g.beam[0]) < 0.5
    for a, b in zip(segs[:-1], segs[1:]) if across else ():
        if b["first_frame"] - a["last_frame"] < 2:
            continue
        got, info = run.recover_layer(a, b, a["last_frame"], b["first_frame"], cap)
        total += got
        if info is not None:
            info["recovered"] = got
            run.layer_passages.append(info)
    # what is still lost: the chord from one segment's exit to the next one's entry
    for a, b in zip(segs[:-1], segs[1:]):
        la, fb = a["last_frame"], b["first_frame"]
        if fb - la < 2:
            continue
        ends = []
        for s, i in ((a, la), (b, fb)):
            ends.append(segment_point(s, t[i]))
        fr = np.arange(la + 1, fb)
        f = (t[fr] - t[la]) / (t[fb] - t[la])
        pts = ends[0] + f[:, None] * (ends[1] - ends[0])
        uv, _ = g.project(pts)
        vel = (ends[1] - ends[0]) / (t[fb] - t[la])
        uv1, _ = g.project(pts + vel[None, :] * 1e-3)
        smear = (uv1 - uv) / 1e-3 * run.exposure_frames / run.rate
        dip = 0.012 * g.source_to_detector_m / g.source_to_axis_m / g.pixel_size_m
        total += run.recover_predicted(fr, uv, smear, rad_pred + dip, run.opt.min_snr_window)
    return total


def _record_solid(sol, calib):
    """The fixed bed's estimates, and its segments as per-segment arrays (the bed's own
    rate, which slips behind a smooth wall's, included) for the track file's ``extra``."""
    calib.update(n_fixed_bed_segments=len(sol.segments), **sol.calibration)
    segs = sol.segments
    calib.update(
        segment_first_frame=np.array([s["first_frame"] for s in segs], np.int64),
        segment_last_frame=np.array([s["last_frame"] for s in segs], np.int64),
        segment_omega_rad_s=np.array([s["omega_rad_s"] for s in segs], float),
        segment_omega_err_rad_s=np.array([s.get("omega_err_rad_s", math.nan) for s in segs],
                                         float),
        segment_rho_m=np.array([s["rho_m"] for s in segs], float),
        segment_x0_m=np.array([s["x0_m"] for s in segs], float))
