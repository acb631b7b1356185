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


def _step_with_forced_rebuild(eng):
    """One step in which the displacement check triggers a rebuild (with a re-sort) after
    the drift."""
    eng._ref_pos += 1.0  # every particle looks as if it had moved 1.7 m since the last rebuild
    eng.skin_m *= 0.6  # a new cell width: a new order
    rebuilds, perm = eng.n_rebuilds, eng._perm.copy()
    eng.run(1)
    assert eng.n_rebuilds == rebuilds + 1
    assert not np.array_equal(perm, eng._perm)


@pytest.mark.parametrize("make", [lambda: _box_pile(4, 0.3 * R_BED),
                                  lambda: _rough_drum(4, 0.3 * R_BED, steps=3000)],
                         ids=["box-pile", "rough-drum"])
def test_a_rebuild_in_the_middle_of_a_step_leaves_the_step_unchanged(make):
    """The rebuild comes after the drift, which predicted the end-of-step velocities used by
    the normal damping; the re-sort must carry them with the particles (it once left them in
    the old order, so that each particle was damped with another particle's velocity)."""
    eng = make()
    law, walls = eng.law, eng.walls
    twin = Engine.from_state(eng.get_state(), law, walls, threads=1)
    _step_with_forced_rebuild(eng)
    twin.run(1)
    assert twin.n_rebuilds == eng.n_rebuilds - 1  # the twin kept its lists
    np.testing.assert_array_equal(eng.positions_m, twin.positions_m)  # the drift is the same
    f, f_twin = eng.forces_n, twin.forces_n
    t, t_twin = eng.torques_n_m, twin.torques_n_m
    assert np.abs(f - f_twin).max() < ROUND_OFF * np.abs(f_twin).max()
    assert np.abs(t - t_twin).max() < ROUND_OFF * np.abs(t_twin).max()


def test_rebuilds_do_not_kick_a_rotating_pile():
    """A turning rough drum with a small pile (the wall's turn forces a rebuild every ~60
    steps, each re-sorting the particles): a rebuild is not a physical event, so the change
    of the contact forces and torques from one step to the next must have the same
    distribution at steps with a rebuild as at the other steps.

    Statistic, pooled over 3 piles of ~160 beads and 1,000 steps each (~55 rebuild steps):
    per step, the largest change of a particle's contact force (torque) over the largest
    contact force (torque). Measured with the fixed engine: ratio of the rebuild steps' to the
    other steps' median 0.8-1.1 (force) and 0.8-1.3 (torque), of the 90th percentiles
    0.7-1.1 (torque). With the history not negated on a swap: torque medians 1.3-3.7 times,
    90th percentiles 1.8-5.5 times; with the end-of-step velocities left in the old order:
    force medians 5-11 times. Tolerance: 1.6 on the median ratios, 2.5 on the 90th
    percentiles' (the rebuild steps are ~55 samples).
    """
    at_rebuild, other = [], []
    for seed in (1, 2, 3):
        eng = _rough_drum(seed, 0.1 * R_BED, steps=4000)
        weight = eng.masses_kg[:, None] * eng.gravity_m_s2
        f_prev, t_prev = eng.forces_n - weight, eng.torques_n_m
        for _ in range(1000):
            rebuilds = eng.n_rebuilds
            eng.run(1)
            f, t = eng.forces_n - weight, eng.torques_n_m
            jump = (np.abs(f - f_prev).max() / np.abs(f).max(),
                    np.abs(t - t_prev).max() / np.abs(t).max())
            (at_rebuild if eng.n_rebuilds > rebuilds else other).append(jump)
            f_prev, t_prev = f, t
    at_rebuild, other = np.array(at_rebuild), np.array(other)
    assert len(at_rebuild) >= 30
    median_ratio = np.median(at_rebuild, axis=0) / np.median(other, axis=0)
    p90_ratio = np.percentile(at_rebuild, 90, axis=0) / np.percentile(other, 90, axis=0)
    assert median_ratio[0] < 1.6, f"force jumps at rebuilds: {median_ratio[0]:.2f} x the others"
    assert median_ratio[1] < 1.6, f"torque jumps at rebuilds: {median_ratio[1]:.2f} x the others"
    assert p90_ratio[1] < 2.0, f"torque jumps at rebuilds (p90): {p90_ratio[1]:.2f} x the others"
