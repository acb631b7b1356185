"""Rough walls: a closely packed monolayer of fixed particles lining the sphere.

Construction (latitude rings about the rotation axis ``x``)
-----------------------------------------------------------
The wall particles of diameter ``d_w`` have their centres on the sphere of
radius ``Rc = R + d_w / 2``, so that their inner surfaces lie at ``R``. They
sit on rings of constant polar angle ``theta`` measured from ``+x`` (rings are
circles of constant ``x``, so the wall maps onto itself as it rotates):

1. one particle at the pole, and a first ring touching it;
2. going towards the equator, the next ring keeps the previous ring's count
   ``n`` and is staggered by half a spacing (``pi / n``), placed at the
   smallest ``theta`` at which the staggered neighbours just touch -- locally
   the hexagonal packing. A ring's count is kept while the spacing along it
   stays below ``(1 + max_stretch) d_w``;
3. otherwise the next ring takes the largest count that fits, with the phase
   that maximises the smallest azimuthal offset to the previous ring,
   ``pi gcd(n, m) / (n m)``, and the smallest ``theta`` at which that closest
   pair just touches;
4. the last northern ring is brought to ``pi/2 - h`` by stretching every polar
   angle by the same factor (which only lengthens distances), and the
   southern hemisphere is the mirror image turned by ``pi / n`` about ``x``,
   so that the two equatorial rings are staggered and just touch.

Every pair distance is therefore ``>= d_w`` by construction; :func:`check_wall`
verifies it with a k-d tree, measures the surface density against the
hexagonal monolayer ``2 / (sqrt(3) d_w^2)`` per unit area of the centre
sphere, and finds the largest hole: over the triangles of the convex hull of
the centres (the Delaunay triangulation on the sphere), the largest
circumradius ``rho`` gives the radius ``rho - d_w / 2`` of the largest sphere
that can cross the plane of centres. Where a ring changes its count, the
nearly aligned neighbours leave square holes of radius about
``0.21 d_w``; a bed particle can slip through them only when its radius is
smaller, i.e. for ``d_w`` above about 2.4 bed diameters (the 6 mm wall with
2 mm beads) -- which is what the backing shell of the scene (``[wall]
backing_shell``) is for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = [
    "RoughWallReport",
    "rough_wall_centres",
    "hexagonal_count",
    "check_wall",
]

_SAFETY = 1.0 + 1e-12


def hexagonal_count(radius_m: float, wall_diameter_m: float) -> float:
    """Number of particles of a hexagonal monolayer on the centre sphere.

    ``4 pi Rc^2 * 2 / (sqrt(3) d_w^2)`` with ``Rc = R + d_w / 2``.
    """
    rc = radius_m + wall_diameter_m / 2
    return 4 * math.pi * rc ** 2 * 2.0 / (math.sqrt(3.0) * wall_diameter_m ** 2)


def _chord2(rc, t1, t2, dphi):
    """Squared distance between points at polar angles t1, t2 and azimuth difference dphi."""
    return 2 * rc * rc * (1 - math.cos(t2 - t1) + math.sin(t1) * math.sin(t2) *
                          (1 - math.cos(dphi)))


def _max_count(rc, theta, d):
    """Largest count of particles that fit evenly on the ring at polar angle theta."""
    ring_radius = rc * math.sin(theta)
    if 2 * ring_radius < d * _SAFETY:
        return 1
    n = int(math.floor(math.pi / math.asin(min(1.0, d * _SAFETY / (2 * ring_radius)))))
    while n > 1 and 2 * ring_radius * math.sin(math.pi / n) < d * _SAFETY:
        n -= 1
    return max(n, 1)


def _next_theta(rc, t1, dphi, d):
    """Smallest theta > t1 at which points offset by dphi in azimuth are d apart."""
    target = (d * _SAFETY) ** 2
    lo, hi = t1, t1 + 2.0 * math.asin(min(1.0, d / (2 * rc))) * 1.5 + 1e-12
    while _chord2(rc, t1, hi, dphi) < target:
        hi += (hi - t1)
    return _bisect_first_not_below(lambda t: _chord2(rc, t1, t, dphi), target, lo, hi)


def _bisect_first_not_below(f, target, lo, hi):
    """Smallest x in [lo, hi] (to 1e-15) with f(x) >= target, f increasing, f(hi) >= target."""
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if f(mid) < target:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-15:
            break
    return hi


def _offset(n, m):
    """Best smallest azimuthal offset between rings of n and m evenly spaced points."""
    if n == 1 or m == 1:
        return math.pi  # a single point: any offset; no constraint from azimuth
    return math.pi * math.gcd(n, m) / (n * m)


def _north_rings(rc, d, max_stretch, first_ring):
    """Rings (theta, count, phase) from the +x pole towards the equator.

    ``first_ring`` = 1 puts a particle on the pole and a ring touching it;
    ``first_ring`` = k >= 2 starts with a ring of k mutually touching particles.
    """
    alpha = 2 * math.asin(min(1.0, d / (2 * rc)))
    if first_ring == 1:
        rings = [(0.0, 1, 0.0)]
        theta = _next_theta(rc, 0.0, math.pi, d)  # the pole particle to the first ring
        n = _max_count(rc, theta, d)
        rings.append((theta, n, 0.0))
    else:
        ring_radius = d * _SAFETY / (2 * math.sin(math.pi / first_ring))
        rings = [(math.asin(min(1.0, ring_radius / rc)), first_ring, 0.0)]
    while True:
        t1, n1, p1 = rings[-1]
        # keep the count, staggered
        t_same = _next_theta(rc, t1, math.pi / n1, d)
        spacing_same = 2 * rc * math.sin(t_same) * math.sin(math.pi / n1)
        if n1 > 1 and spacing_same <= (1 + max_stretch) * d and t_same <= math.pi / 2:
            candidate = (t_same, n1, p1 + math.pi / n1)
        else:
            m = _max_count(rc, min(t1 + alpha, math.pi / 2), d)
            while True:
                t_new = _next_theta(rc, t1, _offset(n1, m), d)
                m_fit = _max_count(rc, min(t_new, math.pi / 2), d)
                if m_fit >= m or m <= 1:
                    break
                m = m_fit
            candidate = (t_new, m, p1 + _offset(n1, m))
        h = _equator_half_gap(rc, candidate[1], d)
        if candidate[0] > math.pi / 2 - h:
            break
        rings.append(candidate)
    return rings


def _equator_half_gap(rc, n, d):
    """Half polar-angle gap h at which two rings of n at pi/2 -+ h, staggered, touch."""
    dphi = math.pi / n if n > 1 else math.pi
    target = (d * _SAFETY) ** 2
    return _bisect_first_not_below(
        lambda h: _chord2(rc, math.pi / 2 - h, math.pi / 2 + h, dphi), target, 0.0, math.pi / 4)


def rough_wall_centres(radius_m: float, wall_diameter_m: float, *, bed_radius_m=0.0,
                       max_stretch=None, first_ring=None):
    """Centres of the rough-wall particles lining a sphere of inner radius ``radius_m``.

    Parameters
    ----------
    radius_m : float
        Radius [m] at which the wall particles' inner surfaces lie (the
        tumbler's inner radius ``R``).
    wall_diameter_m : float
        Wall-particle diameter ``d_w`` [m].
    bed_radius_m : float, optional
        Radius [m] of the smallest bed particle: when given, the construction
        prefers a wall whose holes it cannot pass (see below).
    max_stretch : float, optional
        Largest relative excess of the spacing along a ring over ``d_w``
        before the ring count is raised (see the module notes).
    first_ring : int, optional
        1: a particle on each pole; 2 to 4: start with a ring of that many
        touching particles around the pole.

    Both default to the best of a small set of candidates: the densest, or,
    given ``bed_radius_m``, the densest whose holes that bed particle cannot
    pass (else the one with the smallest holes) among those within 10 % of the
    hexagonal density.

    Returns
    -------
    ndarray of shape (M, 3), float64
        Centres [m] in the rotating frame (equal to the tumbler frame at
        ``t = 0``), all at distance ``R + d_w / 2`` from the origin; every
        pair is at least ``d_w`` apart.
    """
    if not (radius_m > 0 and wall_diameter_m > 0 and wall_diameter_m < radius_m):
        raise ValueError(f"need 0 < wall_diameter_m < radius_m; got {wall_diameter_m}, "
                         f"{radius_m}")
    d = float(wall_diameter_m)
    rc = float(radius_m) + d / 2
    if max_stretch is None or first_ring is None:
        st, fr = _best_parameters(float(radius_m), d, float(bed_radius_m))
        max_stretch = st if max_stretch is None else max_stretch
        first_ring = fr if first_ring is None else first_ring
    rings = _north_rings(rc, d, max_stretch, first_ring)
    t_last, n_last, _ = rings[-1]
    h = _equator_half_gap(rc, n_last, d)
    stretch = (math.pi / 2 - h) / t_last
    parts = []
    for theta, n, phase in rings:
        th = theta * stretch
        phi = phase + 2 * math.pi * np.arange(n) / n
        north = np.column_stack([np.full(n, rc * math.cos(th)),
                                 rc * math.sin(th) * np.cos(phi),
                                 rc * math.sin(th) * np.sin(phi)])
        phi_s = phi + (math.pi / n_last)
        south = np.column_stack([np.full(n, -rc * math.cos(th)),
                                 rc * math.sin(th) * np.cos(phi_s),
                                 rc * math.sin(th) * np.sin(phi_s)])
        parts += [north, south]
    centres = np.ascontiguousarray(np.vstack(parts), dtype=np.float64)
    # exact radius (round-off of the trigonometry)
    centres *= rc / np.linalg.norm(centres, axis=1)[:, None]
    return centres


@lru_cache(maxsize=64)
def _best_parameters(radius_m, d, bed_radius_m):
    """(max_stretch, first_ring) of the best wall for this sphere, d_w and bed.

    Candidates are ranked by their count. Without a bed radius, the densest.
    With one: the densest candidate within 10 % of hexagonal whose largest
    hole is smaller than the bed radius; if none is, the one with the smallest
    hole among those within 10 % (ties within 0.005 d_w broken by density).
    Walls of more than 150,000 particles: the densest (their holes are far
    below the size of a bed that fills a tumbler).
    """
    rc = radius_m + d / 2
    hex_n = hexagonal_count(radius_m, d)
    scored = []
    for st in (0.02, 0.04, 0.06, 0.08, 0.1, 0.12, 0.14):
        for fr in (1, 3, 4):
            count = sum(n for _, n, _ in _north_rings(rc, d, st, fr))
            scored.append((2 * count / hex_n, st, fr))  # north rings: half the wall
    scored.sort(reverse=True)
    good = [c for c in scored if c[0] >= 0.9]
    if bed_radius_m <= 0 or hex_n > 150_000 or not good:
        return scored[0][1], scored[0][2]
    holes = []
    for ratio, st, fr in good:
        rep = check_wall(rough_wall_centres(radius_m, d, max_stretch=st, first_ring=fr),
                         radius_m, d)
        if rep.max_hole_radius_m < bed_radius_m:
            return st, fr
        holes.append((rep.max_hole_radius_m / d, -rep.density_ratio, st, fr))
    smallest = min(h[0] for h in holes)
    near = [h for h in holes if h[0] <= smallest + 0.005]
    _, _, st, fr = min(near, key=lambda h: h[1])
    return st, fr


@dataclass
class RoughWallReport:
    """Geometry of a rough wall, from :func:`check_wall`.

    Attributes
    ----------
    count : int
        Number of wall particles.
    hexagonal_count : float
        Count of a hexagonal monolayer on the centre sphere.
    density_ratio : float
        ``count / hexagonal_count``.
    min_distance_m : float
        Smallest centre distance [m] (``>= d_w`` means no overlap).
    max_hole_radius_m : float
        Radius [m] of the largest sphere that can cross the plane of centres
        between wall particles (conservative: from triangle circumradii).
    """

    count: int
    hexagonal_count: float
    density_ratio: float
    min_distance_m: float
    max_hole_radius_m: float

    def passes(self, bed_radius_m: float) -> bool:
        """Whether a bed sphere of radius ``bed_radius_m`` could cross the monolayer."""
        return self.max_hole_radius_m >= bed_radius_m


def check_wall(centres_m, radius_m: float, wall_diameter_m: float, *, holes: bool = True):
    """Measure a rough wall: overlap, density against hexagonal packing, largest hole.

    Parameters
    ----------
    centres_m : ndarray of shape (M, 3)
        Wall-particle centres [m].
    radius_m, wall_diameter_m : float
        Inner radius ``R`` [m] and wall-particle diameter ``d_w`` [m].
    holes : bool
        Also compute the largest hole (a convex hull of the centres: a few
        seconds for a million particles). NaN when False.

    Returns
    -------
    RoughWallReport
    """
    from scipy.spatial import ConvexHull, cKDTree

    c = np.asarray(centres_m, dtype=float)
    tree = cKDTree(c)
    dist, _ = tree.query(c, k=2)
    min_d = float(dist[:, 1].min())
    hex_n = hexagonal_count(radius_m, wall_diameter_m)
    hole = float("nan")
    if holes:
        hull = ConvexHull(c)
        a, b, cc = (c[hull.simplices[:, i]] for i in range(3))
        la = np.linalg.norm(b - cc, axis=1)
        lb = np.linalg.norm(a - cc, axis=1)
        lc = np.linalg.norm(a - b, axis=1)
        area2 = np.linalg.norm(np.cross(b - a, cc - a), axis=1)  # twice the area
        circ = la * lb * lc / (2.0 * np.maximum(area2, 1e-300))
        hole = float(circ.max() - wall_diameter_m / 2)
    return RoughWallReport(count=len(c), hexagonal_count=hex_n, density_ratio=len(c) / hex_n,
                           min_distance_m=min_d, max_hole_radius_m=hole)
