"""Closed-form geometry of a partly filled spherical tumbler (SI units)."""

from __future__ import annotations

import numpy as np

__all__ = ["sphere_volume", "cap_volume", "fill_level_z", "fill_fraction_from_level"]


def sphere_volume(radius_m):
    """Volume [m^3] of a sphere of radius ``radius_m``."""
    return 4.0 / 3.0 * np.pi * radius_m ** 3


def cap_volume(height_m, radius_m):
    """Volume [m^3] of the spherical cap of height ``height_m`` cut from the bottom."""
    h = np.clip(height_m, 0.0, 2 * radius_m)
    return np.pi * h ** 2 * (3 * radius_m - h) / 3.0


def fill_fraction_from_level(z_level_m, radius_m):
    """Volume fraction below a horizontal plane at height ``z_level_m`` (centre at 0)."""
    return cap_volume(z_level_m + radius_m, radius_m) / sphere_volume(radius_m)


def fill_level_z(fill_fraction, radius_m):
    """Height ``z`` [m] of a flat, horizontal free surface for a volume fill fraction.

    Parameters
    ----------
    fill_fraction : float
        Fraction of the sphere's volume below the surface, in [0, 1].
    radius_m : float
        Sphere radius [m].

    Returns
    -------
    float
        ``z`` of the surface in the tumbler frame (``-R`` empty, ``+R`` full).

    Examples
    --------
    A 14 cm sphere 30 % full has its flat surface 19.1 mm below the centre:

    >>> round(fill_level_z(0.3, 0.07) * 1e3, 1)
    -19.1
    >>> round(float(fill_fraction_from_level(fill_level_z(0.3, 0.07), 0.07)), 12)
    0.3
    """
    f = float(fill_fraction)
    if not 0.0 <= f <= 1.0:
        raise ValueError(f"fill_fraction must lie in [0, 1]; got {f}")
    lo, hi = -radius_m, radius_m
    for _ in range(80):  # bisection: monotonic, converges to round-off
        mid = 0.5 * (lo + hi)
        if fill_fraction_from_level(mid, radius_m) < f:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
