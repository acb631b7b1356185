"""The flowing layer's passage model (``tracking.motion.layer_trail_paths``): the run dips
below the free surface along the surface's downward normal, in 3-D, and its image is the
exact cone-beam projection of those points (against projecting each point)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tracking.geometry import SIDE_VIEW, paper_like_geometry
from tracking.motion import layer_trail_paths

OMEGA = 0.68


def _arc(rho_m, phi0_rad, x0_m):
    return dict(x0_m=x0_m, rho_m=rho_m, phi0_rad=phi0_rad, t_ref_s=0.0, omega_rad_s=OMEGA)


@pytest.mark.parametrize("fast", [False, True])
@pytest.mark.parametrize("view", ["top", "side"])
def test_dipped_run_is_the_projection_of_its_3d_points(view, fast):
    kw = dict(principal_point_px=(400.0, 620.0), axis_angle_rad=0.1)
    if view == "side":
        kw["beam_direction"] = SIDE_VIEW
    g = paper_like_geometry(**kw)
    a, b = _arc(0.05, math.radians(150.0), -0.02), _arc(0.045, math.radians(-70.0), -0.021)
    tq = np.linspace(-0.05, 0.75, 33)
    dips = np.array([-20.0, 0.0, 7.5, 20.0])        # px at the axis; the negative one left out
    uv, combos, ends = layer_trail_paths(g, a, b, np.linspace(0.0, 0.1, 3),
                                         np.linspace(0.5, 0.6, 3), dips, tq, fast=fast)
    scale = g.pixel_size_m * g.source_to_axis_m / g.source_to_detector_m     # m per px
    for k, (te, tn, dip_px) in enumerate(combos):
        e, n_ = ends[k]
        normal = np.cross([1.0, 0.0, 0.0], n_ - e)
        normal /= np.linalg.norm(normal)
        normal *= -1.0 if normal[2] > 0 else 1.0                    # down, into the bed
        assert abs(normal @ (n_ - e)) < 1e-12 and normal[0] == 0.0
        f = np.clip((tq - te) / (tn - te), 0.0, 1.0)
        pts = e + f[:, None] * (n_ - e) + (dip_px * scale * np.sin(np.pi * f))[:, None] * normal
        ref, _ = g.project(pts)
        run = (tq >= te) & (tq <= tn)
        np.testing.assert_allclose(uv[k][run], ref[run], rtol=0, atol=1e-9)


def test_top_view_dip_moves_the_image_along_the_run():
    """Seen from above, a dip below the tilted surface shows along the run (the tracer
    lags the straight run, then catches up), not across it."""
    g = paper_like_geometry()
    a, b = _arc(0.05, math.radians(150.0), -0.02), _arc(0.045, math.radians(-70.0), -0.02)
    tq = np.linspace(0.0, 0.6, 25)
    uv, combos, ends = layer_trail_paths(g, a, b, [0.05], [0.55], [0.0, 20.0], tq)
    shift = uv[1] - uv[0]
    along = uv[0][-1] - uv[0][0]
    along /= np.linalg.norm(along)
    big = np.linalg.norm(shift, axis=1) > 0.5
    assert big.sum() > 10
    cos = np.abs(shift[big] @ along) / np.linalg.norm(shift[big], axis=1)
    assert np.all(cos > 0.99), cos
