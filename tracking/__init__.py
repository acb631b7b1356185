"""tracking: the tracer's 3-D path from cone-beam X-ray recordings of a tumbler.

Public API (imported lazily, so ``tumbler --help`` stays fast)::

    from tracking import Geometry, render_stack, track
    g = Geometry.from_toml("geometry.toml")
    stack = render_stack(path_t_xyz, g, "sample.tif", rng=1)      # synthetic truth
    result = track("sample.tif", g, "track.h5", flat=stack.flat_path, dark=stack.dark_path)

Modules: :mod:`~tracking.geometry` (TOML geometry, cone-beam projection),
:mod:`~tracking.forward` (X-ray renderer), :mod:`~tracking.io` (lazy readers),
:mod:`~tracking.preprocess` (flat/dark, attenuation), :mod:`~tracking.detect`
(matched filter), :mod:`~tracking.refine` (Beer-Lambert sphere fit),
:mod:`~tracking.link` (prediction, gating), :mod:`~tracking.correct`
(magnification, solid-body fit), :mod:`~tracking.calibrate` (estimates from
the recording), :mod:`~tracking.qa` (QA figure), :mod:`~tracking.pipeline`.
"""

from tumblerlab.lazy import attach

#: submodule -> the public names it provides (imported on first use)
_EXPORTS = {
    "geometry": ["Geometry", "paper_like_geometry", "TOP_VIEW", "SIDE_VIEW"],
    "forward": ["RenderSettings", "Renderer", "RenderedStack", "render_stack",
                "circulation_path", "cramer_rao_bound"],
    "io": ["open_stack", "FrameSource"],
    "refine": ["SphereFitter", "refine_trackpy"],
    "correct": ["refine_solid_body", "solid_body_depth"],
    "motion": ["solid_body_frames", "exposure_smear", "physical_flags"],
    "calibrate": ["estimate_outline", "estimate_polarity"],
    "pipeline": ["track", "TrackOptions", "TrackResult"],
    "qa": ["qa_figure", "qa_movie"],
    "study": ["TrackingStudySettings", "run_tracking_study", "plot_tracking_study"],
}

__getattr__, __dir__, __all__ = attach(__name__, _EXPORTS)
