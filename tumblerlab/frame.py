"""The tumbler frame: the one coordinate convention of every tumblerlab module.

Conventions
-----------
- SI units everywhere: metres, seconds, kilograms, radians. A value in other
  units is converted at the edge with the helpers below and named so
  (``rpm``).
- Origin at the centre of the tumbler.
- ``x`` along the rotation axis, ``x = 0`` at the equator.
- ``z`` up, against gravity (gravity is ``(0, 0, -g)``).
- ``y`` completes a right-handed frame (``y = z cross x``).
- The tumbler turns with angular velocity ``+omega`` along ``x`` (``omega > 0``):
  the solid-body velocity is ``omega x r = (0, -omega z, omega y)``. The bed
  therefore rises on the ``+y`` side and the flowing layer runs down from
  ``+y`` (upstream) to ``-y`` (downstream). A point directly below the axis
  (``y = 0``, ``z < 0``) moves towards ``+y``.
- "Poleward" means away from the equator, i.e. along ``sign(x)``; an axial
  displacement ``dx`` of a particle that started at ``x0`` is poleward by
  ``dx * sign(x0)``.
- Cylindrical coordinates about the axis: ``rho = sqrt(y**2 + z**2)`` and
  ``phi = atan2(z, y)``, so that ``phi`` grows in the sense of rotation and a
  point directly below the axis has ``phi = -pi/2``.

All functions accept arrays of points of shape ``(..., 3)`` (columns x, y, z)
and broadcast over leading dimensions.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "GRAVITY_DIRECTION",
    "rotation_matrix_x",
    "rotate_about_x",
    "to_rotating_frame",
    "from_rotating_frame",
    "solid_body_velocity",
    "to_cylindrical",
    "from_cylindrical",
    "phi_below_axis",
    "angle_from_below_axis",
    "poleward_sign",
    "poleward_component",
    "rpm_to_rad_s",
    "rad_s_to_rpm",
    "froude_number",
]

#: Unit vector of gravity in the tumbler frame.
GRAVITY_DIRECTION = np.array([0.0, 0.0, -1.0])

#: Azimuth ``phi`` of a point directly below the rotation axis [rad].
phi_below_axis = -np.pi / 2


def _points(points, name="points"):
    arr = np.asarray(points, dtype=float)
    if arr.shape[-1:] != (3,):
        raise ValueError(f"{name}: expected an array of shape (..., 3) with columns x, y, z; "
                         f"got shape {arr.shape}")
    return arr


def rotation_matrix_x(angle_rad):
    """Matrix of the right-handed rotation by ``angle_rad`` about ``+x``.

    Parameters
    ----------
    angle_rad : float or ndarray of shape (N,)
        Rotation angle [rad]; positive turns ``+y`` towards ``+z``.

    Returns
    -------
    ndarray of shape (3, 3) or (N, 3, 3)
    """
    a = np.asarray(angle_rad, dtype=float)
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    m = np.stack([
        np.stack([one, zero, zero], axis=-1),
        np.stack([zero, c, -s], axis=-1),
        np.stack([zero, s, c], axis=-1),
    ], axis=-2)
    return m


def rotate_about_x(points, angle_rad):
    """Rotate points by ``angle_rad`` about the tumbler axis (``+x``).

    Parameters
    ----------
    points : array_like of shape (..., 3)
        Positions [m] in the tumbler frame.
    angle_rad : float or array_like broadcastable to ``points.shape[:-1]``
        Rotation angle [rad], right-handed about ``+x``.

    Returns
    -------
    ndarray of shape (..., 3)
    """
    p = _points(points)
    a = np.asarray(angle_rad, dtype=float)
    c, s = np.cos(a), np.sin(a)
    y, z = p[..., 1], p[..., 2]
    out = np.empty(np.broadcast_shapes(p.shape, a.shape + (3,)))
    out[..., 0] = p[..., 0]
    out[..., 1] = c * y - s * z
    out[..., 2] = s * y + c * z
    return out


def to_rotating_frame(points, t_s, omega_rad_s):
    """Express lab-frame positions in the frame that turns with the tumbler.

    The rotating frame coincides with the tumbler frame at ``t = 0``; a point
    fixed to the wall keeps its rotating-frame coordinates for all time.

    Parameters
    ----------
    points : array_like of shape (..., 3)
        Positions [m] in the (fixed) tumbler frame.
    t_s : float or array_like
        Time [s] of each point.
    omega_rad_s : float
        Angular velocity of the tumbler [rad/s] about ``+x``.
    """
    return rotate_about_x(points, -omega_rad_s * np.asarray(t_s, dtype=float))


def from_rotating_frame(points, t_s, omega_rad_s):
    """Inverse of :func:`to_rotating_frame`."""
    return rotate_about_x(points, omega_rad_s * np.asarray(t_s, dtype=float))


def solid_body_velocity(points, omega_rad_s):
    """Velocity ``omega x r`` [m/s] of points turning rigidly with the tumbler.

    Parameters
    ----------
    points : array_like of shape (..., 3)
        Positions [m].
    omega_rad_s : float
        Angular velocity [rad/s] along ``+x``.

    Returns
    -------
    ndarray of shape (..., 3)
        ``(0, -omega z, omega y)``.

    Examples
    --------
    Below the axis the bed moves towards ``+y``, where it rises:

    >>> import numpy as np
    >>> solid_body_velocity([[0.0, 0.0, -0.05]], np.pi / 2).round(4).tolist()
    [[0.0, 0.0785, 0.0]]
    """
    p = _points(points)
    v = np.zeros_like(p)
    v[..., 1] = -omega_rad_s * p[..., 2]
    v[..., 2] = omega_rad_s * p[..., 1]
    return v


def to_cylindrical(points):
    """Cylindrical coordinates about the rotation axis.

    Returns
    -------
    x : ndarray
        Axial position [m].
    rho : ndarray
        Distance from the axis [m].
    phi : ndarray
        Azimuth ``atan2(z, y)`` [rad] in ``(-pi, pi]``; grows with the rotation,
        ``-pi/2`` directly below the axis.
    """
    p = _points(points)
    return p[..., 0], np.hypot(p[..., 1], p[..., 2]), np.arctan2(p[..., 2], p[..., 1])


def from_cylindrical(x, rho, phi):
    """Inverse of :func:`to_cylindrical`: positions of shape (..., 3) [m]."""
    x, rho, phi = np.broadcast_arrays(np.asarray(x, float), np.asarray(rho, float),
                                      np.asarray(phi, float))
    return np.stack([x, rho * np.cos(phi), rho * np.sin(phi)], axis=-1)


def angle_from_below_axis(points):
    """Azimuth measured from the downward vertical, in the sense of rotation.

    Zero directly below the axis, positive towards ``+y`` (where the bed rises),
    in ``[-pi, pi)``. A particle of the fixed bed crosses zero going upwards once
    per circulation.
    """
    _, _, phi = to_cylindrical(points)
    return np.mod(phi - phi_below_axis + np.pi, 2 * np.pi) - np.pi


def poleward_sign(x_m):
    """``sign(x)``: +1 where poleward is ``+x``, -1 where it is ``-x``, 0 on the equator."""
    return np.sign(np.asarray(x_m, dtype=float))


def poleward_component(dx_m, x_ref_m):
    """Poleward part [m] of an axial displacement ``dx_m`` that started at ``x_ref_m``.

    Positive when the displacement points away from the equator. A
    displacement starting exactly on the equator has no poleward direction and
    gives 0.

    Examples
    --------
    A 1 mm step towards ``+x`` is poleward in the ``+x`` half and equatorward in the other:

    >>> poleward_component([1e-3, 1e-3], [0.02, -0.02]).tolist()
    [0.001, -0.001]
    """
    return np.asarray(dx_m, dtype=float) * poleward_sign(x_ref_m)


def rpm_to_rad_s(rpm):
    """Convert revolutions per minute to rad/s.

    Examples
    --------
    >>> import math
    >>> rpm_to_rad_s(15.0) == math.pi / 2
    True
    """
    return np.asarray(rpm, dtype=float) * (2 * np.pi / 60.0) if np.ndim(rpm) else float(rpm) * (2 * np.pi / 60.0)


def rad_s_to_rpm(omega_rad_s):
    """Convert rad/s to revolutions per minute."""
    return np.asarray(omega_rad_s, dtype=float) * (60.0 / (2 * np.pi)) if np.ndim(omega_rad_s) \
        else float(omega_rad_s) * (60.0 / (2 * np.pi))


def froude_number(omega_rad_s, radius_m, g_m_s2=9.81):
    """Rotational Froude number ``omega**2 R / g``; 1 is the onset of centrifuging.

    Examples
    --------
    The paper's 14 cm tumbler at 15 rpm:

    >>> round(froude_number(rpm_to_rad_s(15.0), 0.07), 4)
    0.0176
    """
    return omega_rad_s ** 2 * radius_m / g_m_s2
