"""Tangential contact history across neighbour-list rebuilds that re-sort the particles.

The history of a bed pair is stored for the ordered pair ``(i, j)``, ``i < j`` in
the engine's internal (cell-sorted) order: it is the tangential displacement of
``i``'s contact point relative to ``j``'s. A rebuild re-sorts the particles by cell,
so a touching pair can come back as ``(j, i)``; its displacement must then be
negated (LAMMPS does this in ``fix neigh/history``). A rebuild is a numerical
device: at a frozen state it must leave every force and torque unchanged, to
round-off.
"""

import math

import numpy as np
import pytest

from sim.contact import ContactLaw
from sim.engine import Engine
from sim.walls import ParticleWall, PlaneWall

R_BED = 1.0e-3


def _box_walls(side_m):
    return [PlaneWall([0, 0, 0], [1, 0, 0]), PlaneWall([side_m, 0, 0], [-1, 0, 0]),
            PlaneWall([0, 0, 0], [0, 1, 0]), PlaneWall([0, side_m, 0], [0, -1, 0]),
            PlaneWall([0, 0, 0], [0, 0, 1]), PlaneWall([0, 0, side_m], [0, 0, -1])]


def _fibonacci_shell(n, radius_m):
    k = np.arange(n) + 0.5
    x = 1 - 2 * k / n
    phi = math.pi * (1 + 5 ** 0.5) * k
    s = np.sqrt(1 - x * x)
    return radius_m * np.stack([x, s * np.cos(phi), s * np.sin(phi)], axis=1)


def _lattice(spacing_m, counts, origin_m):
    axes = [origin_m[a] + spacing_m * np.arange(counts[a]) for a in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def _box_pile(seed, skin_m):
    """150 frictional beads poured into a box: a pile with sticking contacts on the floor
    and the side walls (smooth plane walls), tilted gravity so the contacts carry shear."""
    rng = np.random.default_rng(seed)
    pos = _lattice(2.2 * R_BED, (6, 5, 5), (1.2 * R_BED,) * 3)
    pos += rng.uniform(-0.05 * R_BED, 0.05 * R_BED, pos.shape)
    radii = R_BED * rng.uniform(0.95, 1.05, len(pos))
    law = ContactLaw(t_c_s=1e-4, restitution=0.5, mu_particle=0.5, mu_wall=0.5)
    eng = Engine(pos, rng.normal(0.0, 0.1, pos.shape), radii, 2500.0, law, 2e-6,
                 gravity_m_s2=(3.0, 2.0, -100.0), walls=_box_walls(13.4 * R_BED), threads=1,
                 skin_m=skin_m)
    eng.run(5000)
    return eng


def _rough_drum(seed, skin_m, omega_rad_s=3.0, steps=6000):
    """About 160 beads in a sphere of radius 12 mm lined with 2,500 fixed wall particles
    (r = 0.5 mm) turning at omega about x: bed-bed and bed-wall contacts with history."""
    rng = np.random.default_rng(seed)
    rw, r_wall = 12 * R_BED, 0.5 * R_BED
    pos = _lattice(2.15 * R_BED, (11, 11, 11), (-10.75 * R_BED,) * 3)
    pos = pos[np.linalg.norm(pos, axis=1) < rw - 1.1 * R_BED]
    pos = pos[pos[:, 2] < -3.0 * R_BED]
    pos += rng.uniform(-0.05 * R_BED, 0.05 * R_BED, pos.shape)
    radii = R_BED * rng.uniform(0.95, 1.05, len(pos))
    wall = ParticleWall(_fibonacci_shell(2500, rw + r_wall), r_wall, omega_rad_s=omega_rad_s)
    law = ContactLaw(t_c_s=2e-4, restitution=0.5, mu_particle=0.5, mu_wall=0.5)
    eng = Engine(pos, rng.normal(0.0, 0.02, pos.shape), radii, 2500.0, law, 4e-6,
                 gravity_m_s2=(0.0, 0.0, -50.0), walls=[wall], threads=1, skin_m=skin_m)
    eng.run(steps)
    return eng


def _history_pairs(eng):
    """Original ids (a, b) of the bed pairs that carry a tangential history, in list order."""
    rows = np.repeat(np.arange(eng.n_particles), np.diff(eng._row_ptr))
    carrying = np.any(eng._hist != 0.0, axis=1)
    return eng._perm[rows[carrying]], eng._perm[eng._pair_j[carrying]]


def _n_swapped(eng, ids_a, ids_b):
    """How many of the pairs (ids_a, ids_b) (old internal order a < b) are now stored as (b, a)."""
    internal = np.empty_like(eng._perm)
    internal[eng._perm] = np.arange(eng.n_particles)
    return int(np.count_nonzero(internal[ids_a] > internal[ids_b]))


def _rebuild_at_skins(eng, skins_m):
    """Rebuild the lists (re-sorting the particles) at the frozen state once per skin; return
    the largest force and torque changes relative to the largest force and torque, and the
    number of history-carrying pairs whose stored order swapped.

    Smaller skins than the engine was built with only shrink the lists (the rough wall's grid
    stays valid), and each new cell width gives a new cell order.
    """
    f0, t0 = eng.frozen_forces()
    f_scale, t_scale = np.abs(f0).max(), np.abs(t0).max()
    assert f_scale > 0 and t_scale > 0
    worst_f = worst_t = 0.0
    swapped = 0
    for skin in skins_m:
        ids_a, ids_b = _history_pairs(eng)
        eng.skin_m = skin
        eng._rebuild()
        swapped += _n_swapped(eng, ids_a, ids_b)
        f1, t1 = eng.frozen_forces()
        worst_f = max(worst_f, np.abs(f1 - f0).max() / f_scale)
        worst_t = max(worst_t, np.abs(t1 - t0).max() / t_scale)
    return worst_f, worst_t, swapped


# Round-off: the rebuilt lists sum the same terms in another order (a few ulps of the
# largest force); the history bug changed forces by 17-85 % and torques by 50-140 %.
ROUND_OFF = 1e-12


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_rebuild_with_resort_leaves_pile_forces_unchanged(seed):
    skin0 = 0.8 * R_BED
    eng = _box_pile(seed, skin0)
    ids_a, _ = _history_pairs(eng)
    assert len(ids_a) > 40  # a pile with many sticking contacts
    assert np.any(eng._sw_hist != 0.0)  # and wall contacts with history
    worst_f, worst_t, swapped = _rebuild_at_skins(
        eng, [skin0, 0.5 * R_BED, 0.3 * R_BED, 0.1 * R_BED, 0.8 * R_BED])
    assert swapped >= 3  # the re-sorts did swap history-carrying pairs
    assert worst_f < ROUND_OFF, f"force changed by {worst_f:.3g} of the largest"
    assert worst_t < ROUND_OFF, f"torque changed by {worst_t:.3g} of the largest"


@pytest.mark.parametrize("seed", [1, 2])
def test_rebuild_with_resort_leaves_rough_wall_forces_unchanged(seed):
    skin0 = 0.6 * R_BED
    eng = _rough_drum(seed, skin0)
    assert eng.n_rebuilds > 3  # the turning wall forced rebuilds during the run
    ids_a, _ = _history_pairs(eng)
    assert len(ids_a) > 40
    n_wall_hist = int(np.count_nonzero(np.any(eng._whist != 0.0, axis=1)))
    assert n_wall_hist > 10  # bed-wall contacts with history
    worst_f, worst_t, swapped = _rebuild_at_skins(
        eng, [skin0, 0.4 * R_BED, 0.2 * R_BED, 0.05 * R_BED])
    assert swapped >= 3
    assert worst_f < ROUND_OFF, f"force changed by {worst_f:.3g} of the largest"
    assert worst_t < ROUND_OFF, f"torque changed by {worst_t:.3g} of the largest"


def test_wall_history_follows_its_bed_particle_through_a_resort():
    """Bed-wall histories are keyed by (bed particle, wall particle); after a re-sort each
    one is found again, unchanged, under the same original ids."""
    eng = _rough_drum(3, 0.6 * R_BED)

    def by_ids(e):
        rows = np.repeat(np.arange(e.n_particles), np.diff(e._wrow_ptr))
        carrying = np.any(e._whist != 0.0, axis=1)
        keys = zip(e._perm[rows[carrying]], e._wall_idx[carrying])
        return dict(zip(keys, map(tuple, e._whist[carrying])))

    before = by_ids(eng)
    assert len(before) > 10
    perm_before = eng._perm.copy()
    eng.skin_m = 0.3 * R_BED
    eng._rebuild()
    assert not np.array_equal(perm_before, eng._perm)  # the particles were re-sorted
    assert by_ids(eng) == before
