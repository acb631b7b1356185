"""radioSphere's optimiser beside ``tracking`` on the same independent recordings (issue 19 item 7).

The recordings are rendered by ``tests/xray_truth.py`` (no code shared with either fitter):
a cone beam, a bed of glass beads ray-cast one by one, a 3 mm tracer with a 1.5 mm core,
exposures lasting the whole frame, 10 % scatter, gain gradient, Poisson noise.

* **tumblerlab**: ``tracking.track`` end to end on the stack (detection, exposure-integrated
  fit, solid-body fixed bed, flags), after one warm-up run; the time is per frame of the whole
  run. Its errors are over the unflagged samples.
* **radioSphere** (``radioSphere.optimisePositions.optimiseSensitivityFields``, the ``bench``
  extra): it needs, per frame, a start position, an image of path length through spheres in
  mm on a detector centred on the principal point, and the sphere's radius. What it is given
  here:

  - *start*: the true mid-exposure position moved by ``--start-depth-mm`` along the beam and
    ``--start-lateral-mm`` across it (signs drawn per frame): it has no detection of its own;
  - *crop workaround*: its detector is always centred on the principal point and a whole
    720 x 720 frame takes seconds per iteration (and diverged in a trial), so each frame is cut
    to a ``--window-px`` window around the start's image and the sphere's centre is sheared
    ``Y' = Y + (c_win - u_pp) X p / SDD`` (the same in ``Z``) so that it projects into the
    window exactly; the window is then a detector square to the ray through its centre, a
    shape error of ``1 - cos(gamma)`` (<= 0.8 % at this geometry) that it cannot model;
  - *attenuation law*: flat/dark correction, the local background a quadratic in ``ln t``
    fitted outside 2 core diameters, then ``L = -ln((t/b - s) / (1 - s)) / mu`` with the core's
    ``mu`` (the same ``core_attenuation_1_m`` tracking gets) and the unblocked fraction ``s``
    (scatter) fitted on the first ``--calib-frames`` frames so that the summed path length
    equals the core's volume at the true magnification (given the truth: generous);
  - *blur*: the detector blur plus the focal spot's ``sigma (M - 1)``, in px;
  - *limits*: ``limitsX`` = the tumbler's extent along the beam (``--no-limits``: none);
  - *perturbation*: ``perturbationMM`` = (2, 0.1, 0.1) mm (its default, ``r SOD^2 / 2 SDD``,
    is 118 mm along the beam at this geometry);
  - *motion*: ``displacementsMM`` = the true velocity (central difference of the true
    mid-exposure positions) times the exposure (generous); ``--no-motion`` leaves it out.

Usage::

    python bench/bench_radiosphere_peer.py [--rates 15 60] [--frames 60] [--shape 512 512]
        [--pixel-mm 0.6] [--keep DIR] [--reuse]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def _recording(rate, args, out):
    import xray_truth as xt

    d = out / f"r{rate:g}"
    saved = d / "recording.pkl"
    if args.reuse and saved.exists():
        return pickle.loads(saved.read_bytes()), d
    rows, cols = args.shape
    cam = xt.Camera(shape=(rows, cols), pixel_m=args.pixel_mm * 1e-3,
                    principal_px=(cols / 2 + 23.0, rows / 2 - 17.0))
    rec = xt.render_recording(d, camera=cam, scene=xt.TruthScene(bead_d_m=args.bead_mm * 1e-3),
                              rate_hz=rate, n_frames=args.frames, rng=int(rate) + 7)
    (d / "geom.toml").write_text(xt.geometry_toml(rec))
    saved.write_bytes(pickle.dumps(rec))
    return rec, d


def _rms_mm(a):
    a = np.asarray(a, float)
    return float(np.sqrt(np.mean(a ** 2))) * 1e3 if a.size else math.nan


def _tumblerlab(rec, d):
    from tumblerlab.trackfile import FLAG_LOW_CONFIDENCE
    from tracking.pipeline import track

    track(rec.stack, d / "geom.toml", d / "warm.h5", flat=rec.flat, dark=rec.dark,
          progress=False)
    t0 = time.perf_counter()
    res = track(rec.stack, d / "geom.toml", d / "track.h5", flat=rec.flat, dark=rec.dark,
                progress=False)
    dt = time.perf_counter() - t0
    c = res.columns
    pos = np.column_stack([c["x"], c["y"], c["z"]])
    ok = np.isfinite(pos[:, 0]) & ((np.asarray(c["flags"]) & FLAG_LOW_CONFIDENCE) == 0)
    return pos, ok, dt / len(pos)


class _RadioSphere:
    """radioSphere's optimiser on one recording (see the module's docstring)."""

    def __init__(self, rec, args):
        import tifffile

        self.rec, self.args = rec, args
        cam = rec.camera
        self.cam = cam
        self.stack = tifffile.memmap(rec.stack) if _mappable(rec.stack) else \
            tifffile.imread(rec.stack)
        self.flat = tifffile.imread(rec.flat).astype(float)
        self.dark = tifffile.imread(rec.dark).astype(float)
        self.sdd_mm = cam.sdd_m * 1e3
        self.pix_mm = cam.pixel_m * 1e3
        self.r_mm = 0.5 * rec.scene.core_d_m * 1e3
        self.mu_1_mm = rec.scene.core_mu_1_m * 1e-3
        self.scatter = 0.0
        self.m = int(args.window_px)
        self.blur = not getattr(args, "no_blur", False)
        self.perturbation_mm = list(getattr(args, "perturbation_mm", None) or [2.0, 0.1, 0.1])

    # tumbler frame (m) <-> radioSphere (mm: source at 0, X along the beam, Y to smaller u,
    # Z to smaller v)
    def to_rs(self, p):
        eu, ev = self.cam.eu_ev
        dd = np.asarray(p, float) - self.cam.source
        return np.stack([dd @ self.cam.beam, -(dd @ eu), -(dd @ ev)], axis=-1) * 1e3

    def from_rs(self, q):
        eu, ev = self.cam.eu_ev
        q = np.asarray(q, float) * 1e-3
        return self.cam.source + q[..., :1] * self.cam.beam - q[..., 1:2] * eu - q[..., 2:3] * ev

    def _shear(self, r0, c0):
        """Per-mm-of-X shifts of Y and Z that put the window's centre on its optical axis."""
        pp = self.cam.principal
        cw = 0.5 * (self.m - 1)
        return ((cw + c0 - pp[0]) * self.pix_mm / self.sdd_mm,
                (cw + r0 - pp[1]) * self.pix_mm / self.sdd_mm)

    def window(self, i, uv):
        m = self.m
        rows, cols = self.cam.shape
        r0 = int(np.clip(round(uv[1]) - m // 2, 0, rows - m))
        c0 = int(np.clip(round(uv[0]) - m // 2, 0, cols - m))
        raw = np.asarray(self.stack[i, r0:r0 + m, c0:c0 + m], float)
        t = (raw - self.dark[r0:r0 + m, c0:c0 + m]) / np.clip(
            self.flat[r0:r0 + m, c0:c0 + m] - self.dark[r0:r0 + m, c0:c0 + m], 1e-6, None)
        lt = np.log(np.clip(t, 1e-6, None))
        vv, uu = np.mgrid[r0:r0 + m, c0:c0 + m].astype(float)
        d_px = 2 * self.r_mm * self.sdd_mm / (self.cam.sod_m * 1e3) / self.pix_mm
        out = np.hypot(uu - uv[0], vv - uv[1]) > 2 * d_px
        x, y = (uu - uv[0]) / m, (vv - uv[1]) / m
        basis = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=-1)
        coef, *_ = np.linalg.lstsq(basis[out], lt[out], rcond=None)
        rel = np.exp(lt - basis @ coef)           # t / background
        return r0, c0, rel

    def radio_mm(self, rel):
        s = self.scatter
        return np.clip(-np.log(np.clip((rel - s) / (1 - s), 1e-4, None)) / self.mu_1_mm, 0, None)

    def calibrate(self, frames):
        """The unblocked fraction ``s`` whose path-length sum matches the core's volume."""
        cases = []
        for i in frames:
            p = self.rec.mid_positions_m[i]
            uv, w = self.cam.project(p)
            r0, c0, rel = self.window(i, uv)
            mag = self.cam.sdd_m / w
            cases.append((rel, (self.pix_mm / mag) ** 2))
        vol = 4.0 / 3.0 * math.pi * self.r_mm ** 3
        lo, hi = 0.0, 0.6
        for _ in range(40):
            self.scatter = 0.5 * (lo + hi)
            total = np.median([self.radio_mm(rel).sum() * a for rel, a in cases])
            lo, hi = (self.scatter, hi) if total < vol else (lo, self.scatter)
        self.scatter = 0.5 * (lo + hi)
        return self.scatter

    def fit(self, i, start_p, disp_m):
        from radioSphere.optimisePositions import optimiseSensitivityFields

        uv, w = self.cam.project(start_p)
        r0, c0, rel = self.window(i, uv)
        radio = self.radio_mm(rel)
        ky, kz = self._shear(r0, c0)
        q = self.to_rs(start_p)
        q_w = q + np.array([0.0, ky * q[0], kz * q[0]])
        mag = self.cam.sdd_m / w
        blur = math.hypot(self.cam.detector_blur_px,
                          self.cam.focal_spot_m * (mag - 1) / self.cam.pixel_m)
        kw = {}
        if disp_m is not None:
            a = self.to_rs(start_p - 0.5 * disp_m)
            b = self.to_rs(start_p + 0.5 * disp_m)
            a += np.array([0.0, ky * a[0], kz * a[0]])
            b += np.array([0.0, ky * b[0], kz * b[0]])
            kw["displacementsMM"] = (b - a)[None]
        if self.args.no_limits:
            lim = None
        else:   # the tumbler's extent along the beam (what a user knows)
            w0 = float(self.to_rs(np.zeros(3))[0])
            lim = [w0 - self.rec.scene.radius_m * 1e3, w0 + self.rec.scene.radius_m * 1e3]
        out = optimiseSensitivityFields(radio, q_w[None], np.array([self.r_mm]), limitsX=lim,
                                        iterationsMax=self.args.iterations,
                                        sourceDetectorDistMM=self.sdd_mm,
                                        pixelSizeMM=self.pix_mm,
                                        detectorResolution=[self.m, self.m], verbose=0,
                                        perturbationMM=self.perturbation_mm,
                                        blur=np.array([blur]) if self.blur else None, **kw)[0]
        out = np.array([out[0], out[1] - ky * out[0], out[2] - kz * out[0]])
        return self.from_rs(out)


def _mappable(path):
    import tifffile

    try:
        tifffile.memmap(path)
        return True
    except Exception:
        return False


def run_rate(rate, args, out):
    rec, d = _recording(rate, args, out)
    truth = rec.mid_positions_m
    n = len(truth)
    depth_k = int(np.argmax(np.abs(rec.camera.beam)))
    lat = [k for k in range(3) if k != depth_k]
    pos_t, ok_t, s_per_frame_t = _tumblerlab(rec, d)
    err_t = pos_t - truth

    rs = _RadioSphere(rec, args)
    s_fit = rs.calibrate(range(min(args.calib_frames, n)))
    gen = np.random.default_rng(3)
    vel = np.gradient(truth, 1.0 / rate, axis=0)
    frames = [i for i in range(n) if i >= args.calib_frames]
    rs.fit(frames[0], truth[frames[0]], None)          # numba's compilation
    pos_r = np.full((n, 3), np.nan)
    t0 = time.perf_counter()
    for i in frames:
        off = np.zeros(3)
        off[depth_k] = gen.choice([-1, 1]) * args.start_depth_mm * 1e-3 * np.sign(
            rec.camera.beam[depth_k])
        off[lat] = gen.choice([-1, 1], 2) * args.start_lateral_mm * 1e-3 / math.sqrt(2)
        disp = None if args.no_motion else vel[i] * rec.exposure_s
        try:
            pos_r[i] = rs.fit(i, truth[i] + off, disp)
        except Exception as exc:   # radioSphere's own failure on this frame
            print(f"radioSphere: frame {i}: {type(exc).__name__}: {exc}", file=sys.stderr)
    s_per_frame_r = (time.perf_counter() - t0) / len(frames)
    err_r = pos_r - truth
    sel = np.zeros(n, bool)
    sel[frames] = True
    ok_r = sel & np.isfinite(pos_r[:, 0])
    bed = rec.in_bed

    def side(err, ok, s):
        return dict(frames=int(sel.sum()), positions=int((ok & sel).sum()),
                    lateral_rms_mm=[_rms_mm(err[ok & sel, k]) for k in lat],
                    depth_rms_mm=_rms_mm(err[ok & sel, depth_k]),
                    depth_rms_fixed_bed_mm=_rms_mm(err[ok & sel & bed, depth_k]),
                    depth_rms_flowing_mm=_rms_mm(err[ok & sel & ~bed, depth_k]),
                    ms_per_frame=s * 1e3)
    return dict(rate_hz=rate, shape=list(rec.camera.shape), pixel_mm=args.pixel_mm,
                frames_compared=int(sel.sum()), load_average=os.getloadavg(),
                tumblerlab=side(err_t, ok_t, s_per_frame_t),
                radiosphere=dict(side(err_r, ok_r, s_per_frame_r), start_depth_mm=args.start_depth_mm,
                                 start_lateral_mm=args.start_lateral_mm,
                                 window_px=args.window_px, iterations=args.iterations,
                                 fitted_unblocked_fraction=s_fit,
                                 limits_x="tumbler" if not args.no_limits else "none",
                                 perturbation_mm=args.perturbation_mm,
                                 blur="detector + focal spot" if not args.no_blur else "none",
                                 motion="true displacement" if not args.no_motion else "none"))


def _print_table(row):
    t, r = row["tumblerlab"], row["radiosphere"]
    print(f"\n{row['rate_hz']:g} frames/s, {row['frames_compared']} frames, load "
          f"{row['load_average'][0]:.2f}")
    print(f"{'':28s}{'tumblerlab':>14s}{'radioSphere':>14s}")
    for key, label in (("positions", "positions"), ("depth_rms_mm", "depth RMS [mm]"),
                       ("depth_rms_fixed_bed_mm", "  fixed bed"),
                       ("depth_rms_flowing_mm", "  flowing"), ("ms_per_frame", "ms per frame")):
        print(f"{label:28s}{t[key]:14.3g}{r[key]:14.3g}")
    for k in range(2):
        print(f"{'lateral RMS ' + str(k) + ' [mm]':28s}{t['lateral_rms_mm'][k]:14.3g}"
              f"{r['lateral_rms_mm'][k]:14.3g}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[15.0, 60.0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--shape", type=int, nargs=2, default=[512, 512])
    ap.add_argument("--pixel-mm", type=float, default=0.6)
    ap.add_argument("--bead-mm", type=float, default=2.0)
    ap.add_argument("--window-px", type=int, default=32)
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--start-depth-mm", type=float, default=5.0)
    ap.add_argument("--start-lateral-mm", type=float, default=0.5)
    ap.add_argument("--calib-frames", type=int, default=5)
    ap.add_argument("--no-motion", action="store_true",
                    help="give radioSphere no motion displacement (a sharp model)")
    ap.add_argument("--no-limits", action="store_true",
                    help="give radioSphere no limits along the beam (default: the tumbler's "
                         "extent, limitsX)")
    ap.add_argument("--no-blur", action="store_true",
                    help="give radioSphere no blur (default: detector + focal spot, in px)")
    ap.add_argument("--perturbation-mm", type=float, nargs=3, default=[2.0, 0.1, 0.1],
                    help="radioSphere's perturbation along X (the beam), Y, Z [mm] (its "
                         "default, r SOD^2 / 2 SDD = 118 mm here, is for a small SOD)")
    ap.add_argument("--keep", metavar="DIR")
    ap.add_argument("--reuse", action="store_true",
                    help="with --keep: use the recordings already rendered there")
    args = ap.parse_args(argv)
    out = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_rs_peer_"))
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for rate in args.rates:
        row = run_rate(rate, args, out)
        rows.append(row)
        print(json.dumps(row, indent=1, default=float), flush=True)
        _print_table(row)
    (out / "bench_radiosphere_peer.json").write_text(json.dumps(rows, indent=1, default=float))
    print(f"results in {out}")


if __name__ == "__main__":
    main()
