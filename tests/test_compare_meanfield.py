"""compare.meanfield: mean velocity field and mean trajectories, against analytic fields."""

import math

import numpy as np
import pandas as pd
import pytest

from compare.meanfield import (accumulate_field, empty_field, field_from_tracks,
                               mean_circulation, track_velocities)
from tumblerlab.errors import TumblerError

R, OMEGA = 0.07, math.pi / 2   # 15 rpm


def _analytic_field(velocity, cell=0.005, samples_per_cell=25):
    """A field whose every cell inside the sphere holds samples of ``velocity(p)``."""
    f = empty_field(R, cell, min_count=samples_per_cell)
    c = f.cell_centres_m()
    X, Y, Z = np.meshgrid(c, c, c, indexing="ij")
    p = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    p = p[np.linalg.norm(p, axis=1) < R]
    for _ in range(samples_per_cell):
        accumulate_field(f, p, velocity(p))
    return f


def _solid_body(p):
    return np.stack([np.zeros(len(p)), -OMEGA * p[:, 2], OMEGA * p[:, 1]], axis=1)


def test_solid_body_rotation_closes_with_no_drift():
    f = _analytic_field(_solid_body)
    v = f.velocity_at([[0.01, 0.0, -0.05]])[0]
    np.testing.assert_allclose(v, [0.0, OMEGA * 0.05, 0.0], atol=1e-12)   # trilinear: exact
    c = mean_circulation(f, [-0.03, 0.0, -0.05], dt_s=1e-3)
    assert c["complete"]
    assert c["period_s"] == pytest.approx(2 * math.pi / OMEGA, abs=2e-3)
    assert abs(c["drift_m"]) < 1e-9 and abs(c["displacement_m"]) < 1e-9
    # the midpoint rule keeps the radius to O((omega dt)^2) per turn
    r = np.hypot(c["path_m"][:, 1], c["path_m"][:, 2])
    assert np.ptp(r) < 1e-6


def test_axial_velocity_above_the_axis_gives_the_analytic_drift():
    """v_x = -u (toward -x) while z > 0: a start at x < 0 drifts poleward by u pi / omega."""
    u = 0.004

    def field(p):
        v = _solid_body(p)
        v[:, 0] = np.where(p[:, 2] > 0, -u, 0.0)
        return v

    f = _analytic_field(field, cell=0.0025)
    c = mean_circulation(f, [-0.02, 0.0, -0.05], dt_s=5e-4)
    assert c["complete"]
    assert c["drift_m"] == pytest.approx(u * math.pi / OMEGA, rel=0.03)   # poleward: +
    assert c["displacement_m"] == pytest.approx(c["drift_m"], rel=1e-6)   # monotonic path
    # the mirror start, at x > 0, sees the same flow toward -x as equatorward drift
    m = mean_circulation(f, [0.02, 0.0, -0.05], dt_s=5e-4)
    assert m["drift_m"] == pytest.approx(-c["drift_m"], rel=0.03)


def test_leaving_the_measured_field_is_reported():
    f = _analytic_field(_solid_body)
    f.count[:, :, f.shape[2] // 2:] = 0           # nothing measured above the axis' level
    c = mean_circulation(f, [0.0, 0.0, -0.05])
    assert not c["complete"] and math.isnan(c["drift_m"])
    assert c["reason"] == "left the measured field"
    assert np.isnan(f.velocity_at([[0.0, 0.0, 0.05]])).all()
    assert np.isnan(f.velocity_at([[0.0, 0.0, 1.0]])).all()   # outside the grid


def _rotating_track(r, x, phase, t, noise, rng, with_velocity=True):
    y, z = r * np.sin(OMEGA * t + phase), -r * np.cos(OMEGA * t + phase)
    d = {"t": t, "x": np.full_like(t, x), "y": y, "z": z}
    if with_velocity:
        d.update(vx=rng.normal(0, noise, len(t)), vy=-OMEGA * z + rng.normal(0, noise, len(t)),
                 vz=OMEGA * y + rng.normal(0, noise, len(t)))
    return type("T", (), {"data": pd.DataFrame(d)})()


def test_field_from_tracks_recovers_the_mean_of_noisy_velocities():
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 8.0, 0.05)
    tracks = [_rotating_track(rng.uniform(0.01, 0.06), rng.uniform(-0.03, 0.03),
                              rng.uniform(0, 2 * math.pi), t, 0.02, rng) for _ in range(400)]
    f = field_from_tracks(tracks, R, 0.01, t_min_s=1.0, min_count=30)
    assert f.count.sum() == 400 * int(np.sum(t >= 1.0))
    mean = f.mean_velocity_m_s
    ok = f.count >= 30
    assert ok.sum() > 50
    c = f.cell_centres_m()
    I, J, K = np.nonzero(ok)
    # a cell's mean is the solid-body velocity at the mean sampled position (cells are
    # 1 cm, so compare with the cell centre within the velocity difference across a cell)
    np.testing.assert_allclose(mean[I, J, K, 1], -OMEGA * c[K], atol=OMEGA * 0.01)
    np.testing.assert_allclose(mean[I, J, K, 2], OMEGA * c[J], atol=OMEGA * 0.01)
    assert np.abs(mean[I, J, K, 0]).max() < 5 * 0.02 / math.sqrt(30)


def test_track_without_velocities_uses_position_differences():
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 2.0, 0.01)
    tr = _rotating_track(0.05, 0.0, 0.0, t, 0.0, rng, with_velocity=False)
    v = track_velocities(tr.data)
    np.testing.assert_allclose(v[1:-1, 1], -OMEGA * tr.data["z"].to_numpy()[1:-1],
                               atol=OMEGA * 0.05 * (OMEGA * 0.01) ** 2)


def test_bad_input_is_a_clear_error():
    with pytest.raises(TumblerError, match="cell_m"):
        empty_field(R, 0.0)
    f = empty_field(R, 0.01)
    with pytest.raises(TumblerError, match=r"\(k, 3\)"):
        accumulate_field(f, np.zeros((4, 3)), np.zeros((4, 2)))
    with pytest.raises(TumblerError, match="start"):
        mean_circulation(f, [0.0, 0.0])


def test_a_start_outside_the_fixed_bed_is_refused():
    """A start whose mean velocity is not the solid body's (a flowing layer) is no start."""
    def field(p):
        v = _solid_body(p)
        v[p[:, 2] > -0.03, 1] = -0.2        # everything above z = -3 cm flows toward -y
        return v

    f = _analytic_field(field)
    kw = {"omega_rad_s": OMEGA, "bed_tolerance_m_s": 0.5 * OMEGA * R}
    c = mean_circulation(f, [0.0, 0.0, -0.02], **kw)
    assert not c["complete"] and c["reason"] == "start not in the fixed bed"
    deep = mean_circulation(f, [0.0, 0.0, -0.06], max_time_s=0.5, **kw)
    assert deep["reason"] == "ran past max_time_s"     # a fixed-bed start is integrated
