"""The tumbler frame helpers: rotation sense, cylindrical coordinates, poleward sign."""

import numpy as np
import pytest

from tumblerlab import frame, sphere


def test_rotation_sense_matches_solid_body_velocity():
    # A small rotation by omega*dt must move a point by (omega x r) dt.
    rng = np.random.default_rng(1)
    p = rng.normal(size=(50, 3))
    omega, dt = 1.5, 1e-7
    moved = frame.rotate_about_x(p, omega * dt)
    np.testing.assert_allclose((moved - p) / dt, frame.solid_body_velocity(p, omega),
                               rtol=0, atol=1e-6)


def test_bed_rises_on_plus_y_and_flows_to_minus_y():
    omega = 1.0
    v = frame.solid_body_velocity([[0.0, 0.05, 0.0], [0.0, 0.0, -0.05]], omega)
    assert v[0, 2] > 0          # +y side moves up
    assert v[1, 1] > 0          # point below the axis moves towards +y


def test_rotation_matrix_agrees_with_rotate_and_is_orthonormal():
    a = np.array([0.3, -1.2, 2.5])
    m = frame.rotation_matrix_x(a)
    assert m.shape == (3, 3, 3)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape),
                               atol=1e-15)
    p = np.array([[0.1, 0.2, 0.3]] * 3)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", m, p), frame.rotate_about_x(p, a),
                               atol=1e-15)
    assert np.all(np.isclose(np.linalg.det(m), 1.0))


def test_rotating_frame_round_trip_and_wall_point_fixed():
    t = np.linspace(0, 3, 7)
    omega = frame.rpm_to_rad_s(15)
    wall_point = np.array([0.01, 0.0, -0.07])
    lab = frame.from_rotating_frame(np.broadcast_to(wall_point, (7, 3)), t, omega)
    np.testing.assert_allclose(frame.to_rotating_frame(lab, t, omega),
                               np.broadcast_to(wall_point, (7, 3)), atol=1e-15)
    # a quarter turn carries the point from below the axis to the +y side
    quarter = frame.from_rotating_frame(wall_point, np.pi / 2 / omega, omega)
    np.testing.assert_allclose(quarter, [0.01, 0.07, 0.0], atol=1e-15)


def test_cylindrical_round_trip_and_below_axis():
    rng = np.random.default_rng(2)
    p = rng.normal(size=(100, 3))
    x, rho, phi = frame.to_cylindrical(p)
    np.testing.assert_allclose(frame.from_cylindrical(x, rho, phi), p, atol=1e-14)
    _, _, phi_below = frame.to_cylindrical([0.0, 0.0, -1.0])
    assert phi_below == pytest.approx(frame.phi_below_axis)
    assert frame.angle_from_below_axis([0.0, 0.0, -1.0]) == pytest.approx(0.0)
    # a small rotation from below the axis gives a small positive angle
    assert 0 < frame.angle_from_below_axis(frame.rotate_about_x([0, 0, -1.0], 0.1)) \
        == pytest.approx(0.1)


def test_poleward():
    assert list(frame.poleward_sign([-0.03, 0.0, 0.02])) == [-1, 0, 1]
    # moving to more negative x from a start at x < 0 is poleward
    assert frame.poleward_component(-0.002, -0.03) == pytest.approx(0.002)
    assert frame.poleward_component(0.002, -0.03) == pytest.approx(-0.002)
    assert frame.poleward_component(0.002, 0.03) == pytest.approx(0.002)


def test_units_at_the_edge():
    assert frame.rpm_to_rad_s(15) == pytest.approx(np.pi / 2)
    assert frame.rad_s_to_rpm(np.pi / 2) == pytest.approx(15)
    np.testing.assert_allclose(frame.rpm_to_rad_s([60, 30]), [2 * np.pi, np.pi])
    assert frame.froude_number(frame.rpm_to_rad_s(15), 0.07) == pytest.approx(0.01761, rel=1e-3)


def test_bad_points_shape_is_named():
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 3\)"):
        frame.to_cylindrical(np.zeros((4, 2)))


@pytest.mark.parametrize("fill", [0.0, 0.2, 0.3, 0.5, 0.9, 1.0])
def test_fill_level_inverts_cap_volume(fill):
    r = 0.07
    z = sphere.fill_level_z(fill, r)
    assert sphere.fill_fraction_from_level(z, r) == pytest.approx(fill, abs=1e-12)
    if fill == 0.5:
        assert z == pytest.approx(0.0, abs=1e-12)


def test_fill_level_rejects_out_of_range():
    with pytest.raises(ValueError, match="fill_fraction"):
        sphere.fill_level_z(1.2, 0.07)
