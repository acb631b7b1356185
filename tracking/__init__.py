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

from __future__ import annotations

import importlib

_EXPORTS = {
    "Geometry": "geometry", "paper_like_geometry": "geometry", "TOP_VIEW": "geometry",
    "SIDE_VIEW": "geometry",
    "RenderSettings": "forward", "Renderer": "forward", "RenderedStack": "forward",
    "render_stack": "forward", "circulation_path": "forward", "cramer_rao_bound": "forward",
    "open_stack": "io", "FrameSource": "io",
    "SphereFitter": "refine", "refine_trackpy": "refine",
    "refine_solid_body": "correct",
    "estimate_outline": "calibrate", "estimate_polarity": "calibrate",
    "track": "pipeline", "TrackOptions": "pipeline", "TrackResult": "pipeline",
    "qa_figure": "qa",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'tracking' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return __all__
