"""QA of a tracking run: a figure (a detection, the path before and after correction) and a
short movie of the tracked path drawn over the recording, the fixed bed marked (a GIF of
up to 60 frames in the --qa folder; an MP4 of every frame by ``tumbler export --movie``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["qa_figure", "qa_movie", "qa_movie_mp4"]


def qa_figure(result, source, corrector, out_dir, frame=None) -> Path:
    """Write ``<out_dir>/tracking_qa.png`` and return its path.

    Panels: (a) the attenuation image of one frame with the fitted shadow
    outline (and a zoom on it); (b) the top view (or side view) of the path
    before correction -- lateral positions at the axis' magnification,
    ``X = u * SOD / SDD`` -- and after (depth-resolved de-projection), fixed-bed
    samples marked; (c) depth along the beam from size and after the solid-body
    fit, against time.

    Parameters
    ----------
    result : TrackResult
    source : FrameSource
        The recording (still open or re-openable).
    corrector : Corrector
    out_dir : str or Path
    frame : int, optional
        Frame to show (default: the first with a detection).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    c = result.columns
    g = result.geometry
    found = np.isfinite(c["u_px"])
    if frame is None:
        frame = int(np.argmax(found)) if found.any() else 0
    fig, axes = plt.subplots(1, 3, figsize=(16, 5.2))
    ax = axes[0]
    att = corrector.attenuation(source.read(frame))
    ax.imshow(att, cmap="gray", origin="upper")
    ax.set_title(f"frame {frame}: attenuation -ln(I/I0)")
    if found[frame]:
        u, v, d = c["u_px"][frame], c["v_px"][frame], c["apparent_diameter_px"][frame]
        ang = np.linspace(0, 2 * np.pi, 100)
        ax.plot(u + 0.5 * d * np.cos(ang), v + 0.5 * d * np.sin(ang), "r-", lw=0.8)
        ins = ax.inset_axes([0.62, 0.62, 0.36, 0.36])
        h = int(3 * d)
        r0, c0 = max(int(v) - h, 0), max(int(u) - h, 0)
        ins.imshow(att[r0:int(v) + h, c0:int(u) + h], cmap="gray",
                   extent=(c0 - 0.5, int(u) + h - 0.5, int(v) + h - 0.5, r0 - 0.5))
        ins.plot(u + 0.5 * d * np.cos(ang), v + 0.5 * d * np.sin(ang), "r-", lw=0.8)
        ins.plot(u, v, "r+")
        ins.set_xticks([])
        ins.set_yticks([])
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    # before / after
    ax = axes[1]
    e_u, e_v, b = g.basis
    uv = np.column_stack([c["u_px"], c["v_px"]])
    raw = g.deproject(np.where(found[:, None], uv, 0.0), np.full(len(uv), g.source_to_axis_m))
    raw[~found] = np.nan
    pos = np.column_stack([c["x"], c["y"], c["z"]])
    lat = np.abs(b).argmax()
    ix, iy = [k for k in range(3) if k != lat][:2]
    names = "xyz"
    fixed = c["fixed_bed"] > 0
    ax.plot(raw[:, ix] * 1e3, raw[:, iy] * 1e3, "-", color="0.6", lw=0.8,
            label="before: uniform magnification")
    ax.plot(pos[:, ix] * 1e3, pos[:, iy] * 1e3, "-", color="C0", lw=0.8,
            label="after: depth-corrected")
    ax.plot(pos[fixed, ix] * 1e3, pos[fixed, iy] * 1e3, ".", color="C1", ms=2,
            label="fixed bed (solid-body fit)")
    ax.set_xlabel(f"{names[ix]} [mm]")
    ax.set_ylabel(f"{names[iy]} [mm]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8, loc="best")
    ax.set_title("path in the tumbler frame")
    ax = axes[2]
    t = c["t"]
    # lost frames have no size: NaN, never a placeholder (a 1 px size is a depth of metres)
    w_size = g.depth_from_apparent_diameter(np.where(found, c["apparent_diameter_px"], 1.0),
                                            np.where(found[:, None], uv, 0.0))
    w_size = np.where(found, w_size, np.nan)
    ax.plot(t, w_size * 1e3 - g.source_to_axis_m * 1e3, ".", ms=2, color="0.5",
            label="from size (calibrated by the fixed bed where possible)")
    ax.plot(t, c["depth_m"] * 1e3 - g.source_to_axis_m * 1e3, "-", lw=0.8, color="C0",
            label="final (solid-body fit in the fixed bed)")
    lost = ~found
    if lost.any():
        ax.plot(t[lost], np.zeros(lost.sum()), "x", color="C3", ms=3, label="lost")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("depth - source_to_axis [mm]")
    ax.legend(fontsize=8)
    ax.set_title(f"{result.n_found}/{result.n_frames} frames found")
    r = g.tumbler_radius_m * 1e3
    ax.set_ylim(-1.2 * r, 1.2 * r)
    for k, line in enumerate(getattr(result, "warnings", [])):
        fig.text(0.01, 0.99 - 0.04 * k, "WARNING: " + line, color="C3", fontsize=10,
                 fontweight="bold", va="top")
    fig.tight_layout(rect=(0, 0, 1, 0.94 if getattr(result, "warnings", []) else 1))
    out = out_dir / "tracking_qa.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def qa_movie(result, source, corrector, out_dir, *, max_frames=60, fps=10) -> Path:
    """Write ``<out_dir>/tracking_qa.gif``: the recording with the tracked path over it.

    Up to ``max_frames`` frames spread over the recording; each shows the
    attenuation, the path so far (fixed-bed samples orange, others blue,
    low-confidence red) and the current fit; the warnings are written on it.

    Returns
    -------
    Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    from tumblerlab.trackfile import FLAG_LOW_CONFIDENCE

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    c = result.columns
    n = result.n_frames
    frames = np.unique(np.linspace(0, n - 1, min(max_frames, n)).astype(int))
    u, v = c["u_px"], c["v_px"]
    fixed = c["fixed_bed"] > 0
    low = (np.asarray(c["flags"]) & FLAG_LOW_CONFIDENCE) > 0
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    img = ax.imshow(corrector.attenuation(source.read(int(frames[0]))), cmap="gray")
    path_b, = ax.plot([], [], ".", ms=1.5, color="C0")
    path_f, = ax.plot([], [], ".", ms=1.5, color="C1")
    path_l, = ax.plot([], [], ".", ms=2.5, color="C3")
    cur, = ax.plot([], [], "o", mfc="none", mec="C2", ms=10)
    title = ax.set_title("")
    warn = getattr(result, "warnings", [])
    if warn:
        ax.text(0.01, 0.01, "\n".join("WARNING: " + w[:70] for w in warn), color="C3",
                fontsize=7, transform=ax.transAxes, va="bottom")
    ax.set_xticks([])
    ax.set_yticks([])

    def draw(k):
        i = int(frames[k])
        img.set_data(corrector.attenuation(source.read(i)))
        sl = slice(0, i + 1)
        f, lo = fixed[sl], low[sl]
        path_b.set_data(u[sl][~f & ~lo], v[sl][~f & ~lo])
        path_f.set_data(u[sl][f & ~lo], v[sl][f & ~lo])
        path_l.set_data(u[sl][lo], v[sl][lo])
        cur.set_data([u[i]] if np.isfinite(u[i]) else [], [v[i]] if np.isfinite(v[i]) else [])
        title.set_text(f"frame {i}  t = {c['t'][i]:.2f} s" + ("  (fixed bed)" if fixed[i] else ""))
        return img, path_b, path_f, path_l, cur, title

    anim = FuncAnimation(fig, draw, frames=len(frames), blit=False)
    out = out_dir / "tracking_qa.gif"
    anim.save(out, writer=PillowWriter(fps=fps), dpi=70)
    plt.close(fig)
    return out


#: BGR colours of the MP4 movie
_OTHER, _FIXED, _LOW, _NOW = (255, 150, 40), (0, 150, 255), (40, 40, 255), (80, 220, 80)


def qa_movie_mp4(columns, source, corrector, out_path, *, warnings=(), fps=15.0, every=1,
                 max_frames=None) -> Path:
    """Write the recording with the tracked path drawn over it as an MP4 (cv2.VideoWriter).

    Every ``every``-th frame (at most ``max_frames``) of the recording's attenuation
    (grey levels fixed by the first frame, so the movie does not flicker) with the
    path so far: fixed-bed samples orange, the others blue, low-confidence red; the
    current fit as a green circle; a caption with the frame, its time and whether it
    is in the fixed bed. A track without a single fixed-bed sample gets a loud red
    caption on every frame, and so does every line of ``warnings``.

    Parameters
    ----------
    columns : dict of array
        Track columns (``u_px, v_px, apparent_diameter_px, t, flags, fixed_bed``),
        e.g. :attr:`TrackResult.columns` or a track file's data.
    source : FrameSource
    corrector : Corrector
    out_path : str or Path
        ``.mp4`` (codec mp4v) or ``.avi`` (MJPG).
    warnings : sequence of str
    fps : float
    every, max_frames : int

    Returns
    -------
    Path

    Raises
    ------
    TumblerError
        When the video cannot be written (naming the file).
    """
    import cv2

    from tumblerlab.errors import TumblerError
    from tumblerlab.trackfile import FLAG_LOW_CONFIDENCE

    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    u = np.asarray(columns["u_px"], float)
    v = np.asarray(columns["v_px"], float)
    d = np.asarray(columns["apparent_diameter_px"], float)
    t = np.asarray(columns["t"], float)
    fixed = np.asarray(columns["fixed_bed"], float) > 0
    low = (np.asarray(columns["flags"]).astype(int) & FLAG_LOW_CONFIDENCE) > 0
    n = min(len(u), len(source))
    frames = np.arange(0, n, max(int(every), 1))
    if max_frames is not None:
        frames = frames[:int(max_frames)]
    rows, cols = source.shape
    fourcc = cv2.VideoWriter_fourcc(*("MJPG" if out_path.suffix.lower() == ".avi" else "mp4v"))
    writer = cv2.VideoWriter(str(out_path), fourcc, float(fps), (cols, rows))
    if not writer.isOpened():
        raise TumblerError(f"{out_path}: OpenCV cannot write this video (use .mp4 or .avi)")
    att0 = corrector.attenuation(source.read(int(frames[0])))
    lo, hi = np.percentile(att0, [1.0, 99.5])
    scale = 255.0 / max(hi - lo, 1e-6)
    overlay = np.zeros((rows, cols, 3), np.uint8)
    drawn = np.zeros((rows, cols), bool)
    loud = list(warnings)
    if not fixed.any():
        loud.insert(0, "NO FIXED BED FOUND: depth is from the apparent size alone")
    font = cv2.FONT_HERSHEY_SIMPLEX
    size = max(rows / 900.0, 0.4)
    last = -1
    try:
        for i in frames:
            for k in range(last + 1, i + 1):       # the path up to this frame
                if np.isfinite(u[k]):
                    colour = _LOW if low[k] else _FIXED if fixed[k] else _OTHER
                    c = (int(round(u[k])), int(round(v[k])))
                    cv2.circle(overlay, c, 1, colour, -1)
                    cv2.circle(drawn.view(np.uint8), c, 1, 1, -1)
            last = int(i)
            grey = np.clip((corrector.attenuation(source.read(int(i))) - lo) * scale, 0, 255)
            img = cv2.cvtColor(grey.astype(np.uint8), cv2.COLOR_GRAY2BGR)
            img[drawn] = overlay[drawn]
            if np.isfinite(u[i]):
                cv2.circle(img, (int(round(u[i])), int(round(v[i]))),
                           int(round(0.5 * d[i] + 3)), _NOW, 1)
            caption = (f"frame {i}  t = {t[i]:.3f} s  " +
                       ("fixed bed" if fixed[i] else "lost" if not np.isfinite(u[i]) else ""))
            cv2.putText(img, caption, (8, int(28 * size + 4)), font, size, (255, 255, 255), 1,
                        cv2.LINE_AA)
            for k, line in enumerate(loud[:4]):
                cv2.putText(img, ("WARNING: " + line)[:110], (8, rows - 10 - int(26 * size) * k),
                            font, 0.8 * size, _LOW, 1, cv2.LINE_AA)
            writer.write(img)
    finally:
        writer.release()
    return out_path
