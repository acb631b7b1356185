"""The fixed bed's slip at the wall, on tracks turning at known fractions of omega."""

import math

import numpy as np
import pandas as pd
import pytest

from compare import wall_slip
from tumblerlab.errors import TumblerError

R, OMEGA, D = 0.07, math.pi / 2, 0.004


def _turning_track(rho, x, fraction, t, with_velocity=True):
    """Solid-body rotation at ``fraction`` of the tumbler's rate on a circle ``rho``."""
    w = fraction * OMEGA
    y, z = rho * np.sin(w * t), -rho * np.cos(w * t)
    d = {"t": t, "x": np.full_like(t, x), "y": y, "z": z}
    if with_velocity:
        d.update(vx=np.zeros_like(t), vy=-w * z, vz=w * y)
    return type("T", (), {"data": pd.DataFrame(d)})()


def test_layers_turn_at_their_known_fractions():
    t = np.arange(0.0, 8.0, 0.002)
    # wall distances: 0.5 d and 1 d (wall layer, 0.8), 2 d (0.9), 5 d (1.0)
    tracks = [_turning_track(R - 0.5 * D, 0.0, 0.8, t), _turning_track(R - D, 0.0, 0.8, t),
              _turning_track(R - 2 * D, 0.0, 0.9, t), _turning_track(R - 5 * D, 0.0, 1.0, t),
              _turning_track(R - 5 * D, 0.0, 0.5, t[t < 0.5])]   # all before t_min: left out
    slip = wall_slip(tracks, R, OMEGA, D, t_min_s=1.0).set_index("layer")
    np.testing.assert_allclose(slip["median_ratio"], [0.8, 0.9, 1.0], rtol=1e-9)
    np.testing.assert_allclose(slip["mean_ratio"], [0.8, 0.9, 1.0], rtol=1e-9)
    # only samples with |y| < d below the axis count: a fraction d / (pi rho) of a turn
    wall = slip["samples"].iloc[0]
    assert 0 < wall < 0.1 * 2 * len(t)


def test_positions_alone_give_the_same_ratio_and_an_off_axis_circle_its_wall_distance():
    t = np.arange(0.0, 8.0, 0.001)
    # a circle at x = 3 cm: its wall distance is R - sqrt(x^2 + rho^2)
    rho = math.sqrt((R - D) ** 2 - 0.03 ** 2)
    slip = wall_slip([_turning_track(rho, 0.03, 0.7, t, with_velocity=False)], R, OMEGA, D)
    assert slip["median_ratio"].iloc[0] == pytest.approx(0.7, rel=1e-4)
    assert slip["samples"].iloc[1:].sum() == 0 and np.isnan(slip["median_ratio"].iloc[1])


def test_bad_parameters_are_named():
    with pytest.raises(TumblerError, match="omega_rad_s"):
        wall_slip([], R, 0.0, D)
