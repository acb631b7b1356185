"""Walls the engine's particles collide with; every wall has infinite mass.

- :class:`SphereWall`: the smooth inside of a sphere centred at the origin,
  turning rigidly at ``+omega`` about ``x`` (the tumbler wall).
- :class:`ParticleWall`: a rough wall of fixed spheres whose centres are given
  in the rotating frame (the tumbler frame at ``t = 0``), the whole set turning
  rigidly at ``+omega`` about ``x``.
- :class:`PlaneWall`: a static infinite plane (for tests and boxes).

A wall's surface velocity at a contact point ``c`` is ``omega x_hat x c`` (zero
for a plane). The contact force is the engine's contact law with
``m_eff = m_i`` and the wall friction coefficient ``mu_wall``.
"""

from __future__ import annotations

import numpy as np

from tumblerlab.errors import ConfigError

__all__ = ["SphereWall", "ParticleWall", "PlaneWall"]


def _finite_float(value, name, positive=False):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected a number; got {value!r}") from None
    if not np.isfinite(v) or (positive and v <= 0):
        raise ConfigError(f"{name}: expected a finite number{' greater than zero' if positive else ''}; "
                          f"got {value!r}")
    return v


class SphereWall:
    """Smooth inside of a sphere of radius ``radius_m`` centred at the origin.

    Parameters
    ----------
    radius_m : float
        Inner radius of the wall [m].
    omega_rad_s : float, optional
        Angular velocity of the wall about ``+x`` [rad/s] (it drags particles
        through friction only; the geometry does not change).
    """

    def __init__(self, radius_m, omega_rad_s=0.0):
        self.radius_m = _finite_float(radius_m, "SphereWall.radius_m", positive=True)
        self.omega_rad_s = _finite_float(omega_rad_s, "SphereWall.omega_rad_s")

    def __repr__(self):
        return f"SphereWall(radius_m={self.radius_m!r}, omega_rad_s={self.omega_rad_s!r})"


class PlaneWall:
    """Static infinite plane through ``point_m`` with unit ``normal`` into the particle side.

    Parameters
    ----------
    point_m : array_like of shape (3,)
        A point of the plane [m].
    normal : array_like of shape (3,)
        Normal pointing towards the particles (normalised here).
    """

    def __init__(self, point_m, normal):
        p = np.asarray(point_m, dtype=float).reshape(-1)
        n = np.asarray(normal, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ConfigError(f"PlaneWall.point_m: expected 3 finite coordinates [m]; got {point_m!r}")
        norm = np.linalg.norm(n) if n.shape == (3,) else 0.0
        if n.shape != (3,) or not np.isfinite(norm) or norm == 0:
            raise ConfigError(f"PlaneWall.normal: expected a non-zero 3-vector; got {normal!r}")
        self.point_m = p
        self.normal = n / norm

    def __repr__(self):
        return f"PlaneWall(point_m={self.point_m.tolist()!r}, normal={self.normal.tolist()!r})"


class ParticleWall:
    """Rough wall made of fixed spheres turning rigidly about ``+x``.

    Parameters
    ----------
    centres_m : array_like of shape (M, 3)
        Centres [m] in the rotating frame (the tumbler frame at ``t = 0``): the
        lab position at time ``t`` is the rotation by ``omega t`` about ``x``.
    radii_m : float or array_like of shape (M,)
        Radii [m] (> 0).
    omega_rad_s : float, optional
        Angular velocity about ``+x`` [rad/s].

    Notes
    -----
    The engine never puts wall particles in the bed's neighbour list: it builds
    a cell grid over them once, in the rotating frame, and queries it with the
    bed particles' positions rotated by ``-omega t`` at each neighbour-list
    rebuild. Memory is about 40 bytes per wall particle plus the grid (a
    1.1-million-particle wall takes about 60 MB).
    """

    def __init__(self, centres_m, radii_m, omega_rad_s=0.0):
        c = np.ascontiguousarray(centres_m, dtype=np.float64)
        if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] == 0:
            raise ConfigError(f"ParticleWall.centres_m: expected an array of shape (M, 3) with M >= 1 "
                              f"[m]; got shape {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ConfigError("ParticleWall.centres_m: expected finite coordinates; got NaN or inf")
        r = np.asarray(radii_m, dtype=np.float64)
        if r.ndim == 0:
            r = np.full(c.shape[0], float(r))
        if r.shape != (c.shape[0],):
            raise ConfigError(f"ParticleWall.radii_m: expected a number or an array of shape "
                              f"({c.shape[0]},) [m]; got shape {r.shape}")
        if not np.all(np.isfinite(r)) or np.any(r <= 0):
            raise ConfigError("ParticleWall.radii_m: expected finite radii greater than zero [m]")
        self.centres_m = c
        self.radii_m = np.ascontiguousarray(r)
        self.omega_rad_s = _finite_float(omega_rad_s, "ParticleWall.omega_rad_s")

    @property
    def n_particles(self) -> int:
        """Number of wall particles ``M``."""
        return self.centres_m.shape[0]

    def __repr__(self):
        return f"ParticleWall(<{self.n_particles} particles>, omega_rad_s={self.omega_rad_s!r})"
