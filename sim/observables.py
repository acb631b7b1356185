"""Observables of the tumbler flow: free-surface angle, kinetic energy, steadiness.

The free surface of a continuously flowing bed is a plane tilted by the
dynamic angle of repose ``beta``; with the tumbler turning at ``+omega``
about ``x`` the bed rises on ``+y`` (:mod:`tumblerlab.frame`), so ``beta > 0``
means the surface is higher on ``+y``.

Two estimates:

- :func:`surface_angle_com` -- the tilt of the bed's centre of mass. For a
  uniform bed with a flat surface in a sphere the centre of mass is the level
  bed's, turned by ``beta`` about the axis, so ``beta = atan2(y_c, -z_c)``
  exactly; cheap and robust, used for steady-flow detection.
- :func:`surface_angle_fit` -- a least-squares plane ``z = a + b y + c x``
  through the highest particle tops in columns away from the wall;
  ``beta = atan(b)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "surface_angle_com",
    "surface_angle_fit",
    "kinetic_energy_j",
    "solid_body_deviation",
    "SteadyDetector",
]


def surface_angle_com(positions_m, radii_m) -> float:
    """Free-surface angle [rad] from the tilt of the bed's centre of mass.

    Parameters
    ----------
    positions_m : ndarray of shape (N, 3)
        Bed-particle centres [m] (tumbler frame).
    radii_m : ndarray of shape (N,)
        Radii [m]; particles are weighted by volume (one density).
    """
    p = np.asarray(positions_m, float)
    w = np.asarray(radii_m, float) ** 3
    yc = float(np.dot(w, p[:, 1]) / w.sum())
    zc = float(np.dot(w, p[:, 2]) / w.sum())
    return math.atan2(yc, -zc)


def surface_angle_fit(positions_m, radii_m, radius_m: float, *, column_m=None,
                      core_fraction: float = 0.6) -> float:
    """Free-surface angle [rad] from a plane fit of the highest particles.

    The horizontal plane is cut into square columns of ``column_m`` (default
    two mean diameters); the top ``z + r`` of the highest particle of each
    column within ``core_fraction`` of the surface's horizontal radius is fitted
    by ``z = a + b y + c x``.

    Returns
    -------
    float
        ``atan(b)`` [rad], NaN when fewer than 6 columns qualify.
    """
    p = np.asarray(positions_m, float)
    r = np.asarray(radii_m, float)
    col = 4 * float(np.mean(r)) if column_m is None else float(column_m)
    top = p[:, 2] + r
    ix = np.floor(p[:, 0] / col).astype(np.int64)
    iy = np.floor(p[:, 1] / col).astype(np.int64)
    key = (ix - ix.min()) * (iy.max() - iy.min() + 1) + (iy - iy.min())
    order = np.lexsort((-top, key))
    first = np.ones(order.size, bool)
    first[1:] = key[order][1:] != key[order][:-1]
    sel = order[first]
    cx = (ix[sel] + 0.5) * col
    cy = (iy[sel] + 0.5) * col
    zt = top[sel]
    level = float(np.median(zt))
    rs = math.sqrt(max(radius_m ** 2 - level ** 2, 0.0))
    core = cx ** 2 + cy ** 2 < (core_fraction * rs) ** 2
    if np.count_nonzero(core) < 6:
        return float("nan")
    a = np.column_stack([np.ones(np.count_nonzero(core)), cy[core], cx[core]])
    coef, *_ = np.linalg.lstsq(a, zt[core], rcond=None)
    return math.atan(coef[1])


def kinetic_energy_j(velocities_m_s, masses_kg, angular_velocities_rad_s=None,
                     radii_m=None) -> float:
    """Translational (+ rotational, for solid spheres) kinetic energy [J]."""
    v = np.asarray(velocities_m_s, float)
    m = np.asarray(masses_kg, float)
    ke = 0.5 * float(np.dot(m, np.einsum("ij,ij->i", v, v)))
    if angular_velocities_rad_s is not None:
        w = np.asarray(angular_velocities_rad_s, float)
        inertia = 0.4 * m * np.asarray(radii_m, float) ** 2
        ke += 0.5 * float(np.dot(inertia, np.einsum("ij,ij->i", w, w)))
    return ke


def solid_body_deviation(positions_m, velocities_m_s, omega_rad_s: float):
    """Speed of each particle relative to the solid-body speed ``omega rho``.

    Returns
    -------
    ndarray of shape (N,)
        ``|v| / (omega rho)`` (1 for solid-body rotation about ``x``).
    """
    p = np.asarray(positions_m, float)
    v = np.asarray(velocities_m_s, float)
    rho = np.hypot(p[:, 1], p[:, 2])
    return np.linalg.norm(v, axis=1) / (omega_rad_s * np.maximum(rho, 1e-300))


@dataclass
class SteadyDetector:
    """Detects when kinetic energy and free-surface angle stop drifting.

    Samples are grouped into consecutive windows of ``window_s``; at the end
    of each window its means are compared with the previous window's. The
    flow is steady at the end of the first window whose kinetic-energy mean
    changed by less than ``ke_rel_tol`` (relative) and whose angle mean
    changed by less than ``angle_tol_rad``.

    Attributes
    ----------
    steady_time_s : float or None
        Time [s] at which the criterion was first met.
    windows : list of (t_end, ke_mean, angle_mean)
        Closed windows so far.
    """

    window_s: float
    ke_rel_tol: float
    angle_tol_rad: float
    t0_s: float = 0.0
    steady_time_s: float | None = None
    windows: list = field(default_factory=list)
    _sum_ke: float = 0.0
    _sum_angle: float = 0.0
    _n: int = 0
    _window_index: int = 0

    def add(self, t_s: float, ke_j: float, angle_rad: float) -> bool:
        """Add one sample; returns True once the flow is steady."""
        index = int(math.floor((t_s - self.t0_s) / self.window_s + 1e-9))
        if index > self._window_index and self._n:
            self._close()
            self._window_index = index
        self._sum_ke += ke_j
        self._sum_angle += angle_rad
        self._n += 1
        return self.steady_time_s is not None

    def _close(self):
        t_end = self.t0_s + (self._window_index + 1) * self.window_s
        ke, ang = self._sum_ke / self._n, self._sum_angle / self._n
        if self.windows and self.steady_time_s is None:
            _, ke0, ang0 = self.windows[-1]
            if abs(ke - ke0) <= self.ke_rel_tol * max(abs(ke), 1e-300) and \
                    abs(ang - ang0) <= self.angle_tol_rad:
                self.steady_time_s = t_end
        self.windows.append((t_end, ke, ang))
        self._sum_ke = self._sum_angle = 0.0
        self._n = 0

    def state(self) -> dict:
        """JSON-serialisable state (for checkpoints)."""
        return {"window_s": self.window_s, "ke_rel_tol": self.ke_rel_tol,
                "angle_tol_rad": self.angle_tol_rad, "t0_s": self.t0_s,
                "steady_time_s": self.steady_time_s, "windows": self.windows,
                "_sum_ke": self._sum_ke, "_sum_angle": self._sum_angle, "_n": self._n,
                "_window_index": self._window_index}

    @classmethod
    def from_state(cls, state: dict) -> "SteadyDetector":
        s = dict(state)
        s["windows"] = [tuple(w) for w in s["windows"]]
        return cls(**s)
