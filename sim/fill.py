"""Filling the tumbler: particle count, sizes, random placement, settling, fill reached.

The bed-particle count follows from the fill fraction ``f`` and an assumed
solid (packing) fraction ``phi`` of the settled bed:
``N = f phi V_sphere / <V_particle>``, with ``<V_particle> = pi <d^3> / 6``
for diameters uniform in ``[(1 - s) d, (1 + s) d]``. The default
``phi = 0.60`` is that of a poured, randomly packed bed of slightly
polydisperse spheres (the paper's largest compacity is about 0.6). After
settling, :func:`measure_fill` reports the fill actually reached.

Particles start at random positions without overlap inside the sphere
(random sequential addition on a cell grid, largest first, in a Numba
kernel); the candidates come from the ``rng`` so placement is reproducible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from tumblerlab.errors import ConfigError
from tumblerlab.sphere import cap_volume, fill_fraction_from_level, sphere_volume

__all__ = [
    "mean_particle_volume",
    "bed_particle_count",
    "draw_diameters",
    "place_random",
    "FillReport",
    "measure_fill",
    "settle_time_floor_s",
    "is_settled",
]


def mean_particle_volume(diameter_m: float, spread: float) -> float:
    """Mean volume [m^3] of spheres with diameters uniform in [(1-s) d, (1+s) d]."""
    a, b = diameter_m * (1 - spread), diameter_m * (1 + spread)
    mean_d3 = diameter_m ** 3 if b == a else (b ** 4 - a ** 4) / (4 * (b - a))
    return math.pi * mean_d3 / 6.0


def bed_particle_count(radius_m: float, fill_fraction: float, diameter_m: float,
                       spread: float, packing_fraction: float,
                       tracer_volume_m3: float = 0.0) -> int:
    """Number of bed particles that fill a sphere to ``fill_fraction``.

    Parameters
    ----------
    radius_m : float
        Sphere radius [m].
    fill_fraction : float
        Bed volume (solid plus pores) over sphere volume.
    diameter_m, spread : float
        Mean bed diameter [m] and relative half-width of the uniform spread.
    packing_fraction : float
        Solid fraction assumed for the settled bed.
    tracer_volume_m3 : float
        Solid volume [m^3] of the tracers, which take the place of bed particles.

    Returns
    -------
    int
        At least 1.

    Examples
    --------
    2 mm beads filling a 14 cm sphere to 30 % at a packing fraction of 0.6:

    >>> bed_particle_count(0.07, 0.3, 2e-3, 0.0, 0.6)
    61740
    """
    solid = fill_fraction * packing_fraction * sphere_volume(radius_m) - tracer_volume_m3
    return max(int(round(solid / mean_particle_volume(diameter_m, spread))), 1)


def draw_diameters(n: int, diameter_m: float, spread: float, rng) -> np.ndarray:
    """``n`` diameters [m] uniform in [(1-s) d, (1+s) d] from a numpy Generator."""
    rng = np.random.default_rng(rng)
    return diameter_m * (1.0 + spread * rng.uniform(-1.0, 1.0, size=n))


@njit(cache=True)
def _cell_of(p, lo, cell, nc):
    i = int((p[0] - lo) / cell)
    j = int((p[1] - lo) / cell)
    k = int((p[2] - lo) / cell)
    i = min(max(i, 0), nc - 1)
    j = min(max(j, 0), nc - 1)
    k = min(max(k, 0), nc - 1)
    return i, j, k


@njit(cache=True)
def _rsa(order, radii, candidates, positions, placed, head, nxt, start, cand_start,
         lo, cell, nc, gap):
    """Place particles order[start:] at successive candidates; returns (next, cand)."""
    m = candidates.shape[0]
    c = cand_start
    n_order = order.shape[0]
    q = start
    while q < n_order:
        i = order[q]
        ok_found = False
        while c < m:
            p = candidates[c]
            # candidates are unit-ball points scaled per particle
            c += 1
            ci, cj, ck = _cell_of(p, lo, cell, nc)
            ok = True
            for di in range(-1, 2):
                ii = ci + di
                if ii < 0 or ii >= nc:
                    continue
                for dj in range(-1, 2):
                    jj = cj + dj
                    if jj < 0 or jj >= nc:
                        continue
                    for dk in range(-1, 2):
                        kk = ck + dk
                        if kk < 0 or kk >= nc:
                            continue
                        j = head[ii, jj, kk]
                        while j >= 0:
                            dx = p[0] - positions[j, 0]
                            dy = p[1] - positions[j, 1]
                            dz = p[2] - positions[j, 2]
                            lim = radii[i] + radii[j] + gap
                            if dx * dx + dy * dy + dz * dz < lim * lim:
                                ok = False
                                break
                            j = nxt[j]
                        if not ok:
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if ok:
                positions[i, 0] = p[0]
                positions[i, 1] = p[1]
                positions[i, 2] = p[2]
                placed[i] = True
                nxt[i] = head[ci, cj, ck]
                head[ci, cj, ck] = i
                ok_found = True
                break
        if not ok_found:
            return q, c
        q += 1
    return q, c


def place_random(radii_m, container_radius_m: float, rng, *, fixed=None, gap_m=None,
                 max_tries_per_particle: int = 2000) -> np.ndarray:
    """Random non-overlapping positions inside a sphere.

    Parameters
    ----------
    radii_m : ndarray of shape (N,)
        Particle radii [m].
    container_radius_m : float
        Every particle ends with ``|r| + radius + gap <= container_radius_m``.
    rng : numpy.random.Generator or int
        Source of the candidate points.
    fixed : mapping of int to array_like of shape (3,), optional
        Particles placed at a given position first (e.g. a tracer).
    gap_m : float, optional
        Smallest clearance [m] between particles and from the wall; default
        1 % of the smallest radius.
    max_tries_per_particle : int
        Candidate points drawn per particle before giving up.

    Returns
    -------
    ndarray of shape (N, 3)
        Positions [m], tumbler frame.

    Raises
    ------
    ConfigError
        When the particles do not fit (too high a fill for random placement).
    """
    rng = np.random.default_rng(rng)
    radii = np.ascontiguousarray(radii_m, dtype=np.float64)
    n = radii.size
    gap = 0.01 * float(radii.min()) if gap_m is None else float(gap_m)
    r_max = float(radii.max())
    cell = 2 * r_max + gap
    lo = -container_radius_m
    nc = max(1, int(math.ceil(2 * container_radius_m / cell)))
    head = -np.ones((nc, nc, nc), dtype=np.int64)
    nxt = -np.ones(n, dtype=np.int64)
    positions = np.zeros((n, 3))
    placed = np.zeros(n, dtype=np.bool_)
    fixed = dict(fixed or {})
    for i, p in fixed.items():
        p = np.asarray(p, dtype=float)
        order = np.array([i], dtype=np.int64)
        q, _ = _rsa(order, radii, p[None, :].copy(), positions, placed, head, nxt, 0, 0,
                    lo, cell, nc, gap)
        if q == 0:
            raise ConfigError(f"particle {i} cannot start at {p.tolist()}: it overlaps "
                              f"another fixed particle")
    free = np.array([i for i in np.argsort(-radii, kind="stable") if i not in fixed],
                    dtype=np.int64)
    q, tries = 0, 0
    batch = max(4096, 8 * free.size)
    budget = max_tries_per_particle * max(free.size, 1)
    while q < free.size:
        cand = _ball_points(rng, batch, container_radius_m - r_max - gap)
        # a candidate suits every particle: the ball is shrunk by the largest radius
        q, used = _rsa(free, radii, cand, positions, placed, head, nxt, q, 0, lo, cell, nc,
                       gap)
        tries += used
        if tries > budget and q < free.size:
            raise ConfigError(f"random placement placed only {q + len(fixed)} of {n} particles "
                              f"without overlap in a sphere of radius {container_radius_m:g} m: "
                              f"lower the fill fraction or the particle size")
    return positions


def _ball_points(rng, n, radius):
    """``n`` points uniform in the ball of ``radius`` (rejection from the cube)."""
    out = np.empty((0, 3))
    while out.shape[0] < n:
        p = rng.uniform(-1.0, 1.0, size=(2 * n, 3))
        p = p[np.einsum("ij,ij->i", p, p) <= 1.0]
        out = np.vstack([out, p])
    return np.ascontiguousarray(out[:n] * radius)


@dataclass
class FillReport:
    """The settled bed, measured.

    Attributes
    ----------
    surface_z_m : float
        Height [m] of the free surface (where the solid fraction of a
        horizontal slab falls below half the bulk value).
    fill_fraction : float
        Volume fraction of the sphere below that surface.
    packing_fraction : float
        Solid fraction of the bed below the surface.
    bulk_packing_fraction : float
        Median solid fraction of the slabs well inside the bed.
    """

    surface_z_m: float
    fill_fraction: float
    packing_fraction: float
    bulk_packing_fraction: float


def measure_fill(positions_m, radii_m, radius_m: float) -> FillReport:
    """Free-surface height, fill and packing fraction of a bed at rest.

    Each particle's volume is spread over the horizontal slabs it spans
    (exact spherical-cap slices), so the slab solid fraction is exact for
    slabs away from the wall; slabs are one mean diameter thick.

    Parameters
    ----------
    positions_m : ndarray of shape (N, 3)
        Particle centres [m].
    radii_m : ndarray of shape (N,)
        Radii [m].
    radius_m : float
        Sphere radius [m] (inner wall).
    """
    p = np.asarray(positions_m, float)
    r = np.asarray(radii_m, float)
    dz = float(np.mean(2 * r)) / 2
    edges = np.arange(-radius_m, radius_m + dz, dz)
    solid = np.zeros(edges.size - 1)
    z = p[:, 2]
    for k in range(edges.size - 1):
        a = np.clip(edges[k] - z, -r, r)
        b = np.clip(edges[k + 1] - z, -r, r)
        # volume of a sphere of radius r between heights a and b from its centre
        solid[k] = np.sum(np.pi * ((r ** 2 * b - b ** 3 / 3) - (r ** 2 * a - a ** 3 / 3)))
    slab_volume = cap_volume(edges[1:] + radius_m, radius_m) - cap_volume(edges[:-1] + radius_m,
                                                                           radius_m)
    frac = solid / np.maximum(slab_volume, 1e-300)
    # bulk: slabs between 2 and 5 diameters above the bottom of the sphere
    inner = (edges[:-1] > -radius_m + 4 * dz) & (edges[1:] < z.max() - 4 * dz)
    bulk = float(np.median(frac[inner])) if np.any(inner) else float(np.max(frac))
    below_half = np.nonzero((frac < bulk / 2) & (edges[:-1] > z.min()))[0]
    k = int(below_half[0]) if below_half.size else frac.size - 1
    # interpolate the half-bulk crossing inside slab k-1 .. k
    if k > 0 and frac[k - 1] > frac[k]:
        w = (frac[k - 1] - bulk / 2) / (frac[k - 1] - frac[k])
        surface = edges[k - 1] + dz / 2 + w * dz
    else:
        surface = edges[k]
    surface = float(min(max(surface, -radius_m), radius_m))
    volume_below = cap_volume(surface + radius_m, radius_m)
    solid_volume = float(np.sum(4.0 / 3.0 * np.pi * r ** 3))
    return FillReport(surface_z_m=surface,
                      fill_fraction=float(fill_fraction_from_level(surface, radius_m)),
                      packing_fraction=solid_volume / float(volume_below),
                      bulk_packing_fraction=bulk)


def settle_time_floor_s(radius_m: float, gravity_m_s2: float) -> float:
    """Free-fall time [s] across the sphere, ``sqrt(4 R / g)``: settling is never shorter."""
    return math.sqrt(4 * radius_m / gravity_m_s2)


def is_settled(velocities_m_s, time_s: float, floor_s: float, rms_speed_m_s: float) -> bool:
    """Settling criterion: past ``floor_s`` and rms speed below ``rms_speed_m_s``."""
    v = np.asarray(velocities_m_s, float)
    rms = math.sqrt(float(np.mean(np.einsum("ij,ij->i", v, v)))) if v.size else 0.0
    return time_s >= floor_s and rms < rms_speed_m_s
