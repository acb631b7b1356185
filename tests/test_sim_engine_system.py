"""Engine on many-particle systems: conservation, determinism, neighbour lists, walls, guards."""

import math

import numpy as np
import pytest

from sim.contact import ContactLaw
from sim.engine import Engine, InstabilityError
from sim.neighbours import (brute_force_pairs, build_pairs, build_wall_grid, build_wall_pairs,
                            cell_grid, sort_by_cell)
from sim.walls import ParticleWall, PlaneWall, SphereWall
from tumblerlab.errors import ConfigError, TumblerError

NO_GRAVITY = (0.0, 0.0, 0.0)


def random_gas(n, side_m, radii_m, rng, speed_m_s=0.5):
    """Non-overlapping spheres in the box [0, side]^3 with random velocities."""
    radii = np.broadcast_to(np.asarray(radii_m, float), (n,)).copy()
    pos = np.empty((n, 3))
    k = 0
    for _ in range(200 * n):
        if k == n:
            break
        r = radii[k]
        x = rng.uniform(r, side_m - r, 3)
        if k == 0 or np.all(np.linalg.norm(pos[:k] - x, axis=1) > radii[:k] + r):
            pos[k] = x
            k += 1
    assert k == n, "box too small for the gas"
    vel = rng.normal(0.0, speed_m_s, (n, 3))
    return pos, vel, radii


def box_walls(side_m):
    return [PlaneWall([0, 0, 0], [1, 0, 0]), PlaneWall([side_m, 0, 0], [-1, 0, 0]),
            PlaneWall([0, 0, 0], [0, 1, 0]), PlaneWall([0, side_m, 0], [0, -1, 0]),
            PlaneWall([0, 0, 0], [0, 0, 1]), PlaneWall([0, 0, side_m], [0, 0, -1])]


def fibonacci_shell(n, radius_m):
    """``n`` nearly evenly spread points on a sphere of radius ``radius_m``."""
    k = np.arange(n) + 0.5
    x = 1 - 2 * k / n
    phi = math.pi * (1 + 5 ** 0.5) * k
    s = np.sqrt(1 - x * x)
    return radius_m * np.stack([x, s * np.cos(phi), s * np.sin(phi)], axis=1)


def test_momentum_of_an_isolated_frictional_cluster_is_conserved_to_round_off():
    """Tolerance: |delta P| <= 1e-13 of sum m |v| (round-off), over 3000 steps."""
    rng = np.random.default_rng(4)
    r = 1e-3
    g = np.arange(3) * 1.9 * r
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    pos += rng.normal(0, 0.01 * r, pos.shape)
    radii = r * rng.uniform(0.9, 1.1, len(pos))
    vel = rng.normal(0, 0.2, pos.shape)
    spin = rng.normal(0, 50.0, pos.shape)
    law = ContactLaw(t_c_s=1e-4, restitution=0.7, mu_particle=0.5, mu_wall=0.5)
    eng = Engine(pos, vel, radii, rng.uniform(1000, 3000, len(pos)), law, 2e-6,
                 gravity_m_s2=NO_GRAVITY, angular_velocities_rad_s=spin, threads=1)
    m = eng.masses_kg
    p0 = (m[:, None] * eng.velocities_m_s).sum(axis=0)
    scale = np.sum(m * np.linalg.norm(eng.velocities_m_s, axis=1))
    eng.run(3000)
    assert eng.n_rebuilds > 1
    p1 = (m[:, None] * eng.velocities_m_s).sum(axis=0)
    assert np.max(np.abs(p1 - p0)) <= 1e-13 * scale


def test_energy_of_an_elastic_frictionless_gas_does_not_drift():
    """e = 1, mu = 0, 200 particles in a box, 1e5 steps: |E - E0| / E0 < 1e-3 throughout."""
    rng = np.random.default_rng(11)
    side = 0.016
    pos, vel, radii = random_gas(200, side, rng.uniform(0.9e-3, 1.1e-3, 200), rng)
    law = ContactLaw(t_c_s=1e-4, restitution=1.0, mu_particle=0.0, mu_wall=0.0)
    eng = Engine(pos, vel, radii, 2500.0, law, 2e-6, gravity_m_s2=NO_GRAVITY,
                 walls=box_walls(side), threads=1)
    e0 = eng.kinetic_energy_j() + eng.elastic_energy_j()
    worst = 0.0
    collisions_seen = 0
    for _ in range(100):
        eng.run(1000)
        worst = max(worst, abs(eng.kinetic_energy_j() + eng.elastic_energy_j() - e0) / e0)
        collisions_seen += eng.n_contacts()
    assert eng.step_count == 100_000
    assert collisions_seen > 20  # contacts are happening all along
    assert worst < 1e-3


def _gas_engine(threads, frictional=True, n=300):
    rng = np.random.default_rng(7)
    side = 0.018
    pos, vel, radii = random_gas(n, side, rng.uniform(0.7e-3, 1.3e-3, n), rng)
    law = ContactLaw(t_c_s=1e-4, restitution=0.8, mu_particle=0.5 if frictional else 0.0,
                     mu_wall=0.4 if frictional else 0.0)
    return Engine(pos, vel, radii, 1300.0, law, 2e-6, walls=box_walls(side), threads=threads)


def test_determinism_same_input_same_arrays_and_thread_count_independent():
    """Bit-identical arrays for two runs at 2 threads, and for 1 vs 2 threads."""
    runs = []
    for threads in (2, 2, 1):
        eng = _gas_engine(threads)
        eng.run(300)
        runs.append((eng.positions_m, eng.velocities_m_s, eng.angular_velocities_rad_s))
    for other in runs[1:]:
        for a, b in zip(runs[0], other):
            assert np.array_equal(a, b)


def test_get_state_from_state_continues_bit_for_bit():
    law = ContactLaw(t_c_s=1e-4, restitution=0.8, mu_particle=0.5, mu_wall=0.4)
    ref = _gas_engine(1)
    ref.run(800)
    part = _gas_engine(1)
    part.run(300)
    state = part.get_state()
    walls = box_walls(0.018)
    resumed = Engine.from_state(state, law, walls, threads=1)
    resumed.run(500)
    assert resumed.step_count == ref.step_count
    assert resumed.time_s == ref.time_s
    for name in ("positions_m", "velocities_m_s", "angular_velocities_rad_s"):
        assert np.array_equal(getattr(resumed, name), getattr(ref, name))
    with pytest.raises(ConfigError, match="walls"):
        Engine.from_state(state, law, walls[:3])


def test_original_order_is_kept_through_reordering():
    rng = np.random.default_rng(3)
    pos, vel, radii = random_gas(150, 0.02, 1e-3, rng, speed_m_s=0.0)
    law = ContactLaw(mu_particle=0.0, mu_wall=0.0)
    eng = Engine(pos, vel, radii, 1000.0, law, 2e-6, gravity_m_s2=NO_GRAVITY, threads=1)
    # no contacts, no gravity: nothing moves, whatever the internal order
    eng.run(10)
    assert not np.array_equal(eng._perm, np.arange(150))  # it did reorder
    assert np.array_equal(eng.positions_m, pos)
    assert np.array_equal(eng.radii_m, radii)


def test_verlet_list_matches_brute_force_for_size_ratio_three():
    rng = np.random.default_rng(5)
    n = 400
    pos = rng.uniform(0, 0.03, (n, 3))
    radii = rng.choice([0.5e-3, 1e-3, 1.5e-3], n)
    skin = 0.2e-3
    grid = cell_grid(pos.min(0), pos.max(0), 2 * radii.max() + skin, 4 * n)
    order, cell_start = sort_by_cell(pos, grid)
    ps, rs = pos[order], radii[order]
    row_ptr, pair_j = build_pairs(ps, rs, skin, grid, cell_start)
    rows = np.repeat(np.arange(n), np.diff(row_ptr))
    got = np.stack([rows, pair_j], 1)
    assert np.all(np.diff(pair_j)[np.diff(rows) == 0] > 0)  # j ascending within rows
    np.testing.assert_array_equal(got, brute_force_pairs(ps, rs, skin))


def test_wall_particle_pairs_match_brute_force_at_any_angle():
    rng = np.random.default_rng(8)
    wall = fibonacci_shell(3000, 0.0105)
    wall_r = np.full(len(wall), 0.4e-3)
    bed = rng.normal(size=(300, 3))
    bed *= (rng.uniform(0.0, 0.0102, 300) / np.linalg.norm(bed, axis=1))[:, None]
    bed_r = np.full(300, 1e-3)
    skin = 0.15e-3
    grid = build_wall_grid(wall, wall_r, bed_r.max() + wall_r.max() + skin)
    for angle in (0.0, 0.7, 4.0):
        row_ptr, idx = build_wall_pairs(bed, bed_r, skin, angle, grid)
        c, s = math.cos(angle), math.sin(angle)
        rot = grid.centres_m @ np.array([[1, 0, 0], [0, c, s], [0, -s, c]])  # lab positions
        d = np.linalg.norm(bed[:, None] - rot[None], axis=-1)
        expected = np.nonzero(d < bed_r[:, None] + grid.radii_m[None] + skin)
        rows = np.repeat(np.arange(300), np.diff(row_ptr))
        np.testing.assert_array_equal(np.stack([rows, idx]), np.stack(expected))
        assert len(idx) > 50


def test_rough_rotating_wall_contacts_are_all_found():
    """Particles tumbling in a rotating rough shell: every real contact is in the engine's lists."""
    rw, r_wall, r = 0.012, 0.5e-3, 1e-3
    omega = 3.0
    wall = ParticleWall(fibonacci_shell(2500, rw + r_wall), r_wall, omega_rad_s=omega)
    # a layer of beads just above the bottom of the shell
    pts = fibonacci_shell(400, rw - r - 2e-5)
    pts = pts[pts[:, 2] < -0.6 * rw]
    keep = [0]
    for k in range(1, len(pts)):
        if np.all(np.linalg.norm(pts[keep] - pts[k], axis=1) > 2 * r):
            keep.append(k)
    pos = pts[keep]
    law = ContactLaw(t_c_s=1e-4, restitution=0.2, mu_particle=0.5, mu_wall=0.5)
    eng = Engine(pos, np.zeros_like(pos), r, 2500.0, law, 2e-6, walls=[wall], threads=1)
    for _ in range(5):
        eng.run(4000)
        x = eng.positions_m
        a = omega * eng.time_s
        c, s = math.cos(a), math.sin(a)
        lab = wall.centres_m @ np.array([[1, 0, 0], [0, c, s], [0, -s, c]])
        n_wall = int(np.sum(np.linalg.norm(x[:, None] - lab[None], axis=-1) < r + r_wall))
        dp = np.linalg.norm(x[:, None] - x[None], axis=-1)
        n_pairs = int(np.sum(np.triu(dp < 2 * r, 1)))
        assert eng.n_contacts() == n_wall + n_pairs
    assert n_wall > len(pos) // 3  # the bed lies on the wall
    # the rotating rough wall drags the bed: mean spin about +x is positive
    assert np.mean(eng.angular_velocities_rad_s[:, 0]) > 0
    assert eng.max_overlap_ratio() < 0.02


def test_smooth_rotating_sphere_wall_drags_a_resting_particle():
    """A particle at the bottom of a turning smooth sphere is dragged towards +y."""
    law = ContactLaw(t_c_s=1e-4, restitution=0.5, mu_particle=0.5, mu_wall=0.5)
    rw, r = 0.05, 2e-3
    eng = Engine([[0, 0, -(rw - r) + 1e-7]], [[0, 0, 0]], r, 2500.0, law, 2e-6,
                 walls=[SphereWall(rw, omega_rad_s=2.0)], threads=1)
    eng.run(20000)
    assert eng.velocities_m_s[0, 1] > 0.0
    assert eng.positions_m[0, 1] > 0.0


def test_excessive_overlap_raises_instability_error():
    law = ContactLaw()
    eng = Engine([[0, 0, 0], [1.4e-3, 0, 0]], np.zeros((2, 3)), 1e-3, 1000.0, law, 2e-6,
                 gravity_m_s2=NO_GRAVITY, threads=1)
    assert eng.max_overlap_ratio() == pytest.approx(0.3)
    with pytest.raises(InstabilityError, match=r"overlap of (29\.9|30)"):
        eng.run(1)
    assert issubclass(InstabilityError, TumblerError)


def test_runaway_speed_raises_instability_error():
    law = ContactLaw()
    eng = Engine([[0, 0, 0]], [[1e4, 0, 0]], 1e-3, 1000.0, law, 2e-6, threads=1)
    with pytest.raises(InstabilityError, match="runaway speed"):
        eng.run(5)


@pytest.mark.parametrize("kwargs, field", [
    (dict(positions_m=np.zeros((2, 2))), "positions_m"),
    (dict(radii_m=-1.0), "radii_m"),
    (dict(velocities_m_s=np.full((2, 3), np.nan)), "velocities_m_s"),
    (dict(dt_s=1e-4), "dt_s"),
    (dict(walls=["sphere"]), "walls"),
    (dict(threads=0), "threads"),
])
def test_bad_input_raises_config_error_naming_the_field(kwargs, field):
    args = dict(positions_m=[[0, 0, 0], [0.01, 0, 0]], velocities_m_s=np.zeros((2, 3)),
                radii_m=1e-3, densities_kg_m3=1000.0, law=ContactLaw(), dt_s=2e-6)
    args.update(kwargs)
    with pytest.raises(ConfigError, match=field):
        Engine(**args)


def _history_by_ids(eng):
    """Each history-carrying pair's displacement, keyed by (lower id, higher id).

    The engine stores the displacement of the pair's first particle (internal order)
    relative to the second; it is turned to the id order here (negated where the
    internal order is the reverse of the id order), so that a re-sort that swaps a
    pair shows up as a changed sign unless the engine negated it too.
    """
    rows = np.repeat(np.arange(eng.n_particles), np.diff(eng._row_ptr))
    a, b = eng._perm[rows], eng._perm[eng._pair_j]
    ids = np.stack([np.minimum(a, b), np.maximum(a, b)], 1)
    hist = np.where((a < b)[:, None], eng._hist, -eng._hist)
    nz = np.any(eng._hist != 0, axis=1)
    return {tuple(k): tuple(h) for k, h in zip(ids[nz], hist[nz])}


def test_tangential_history_survives_rebuilds_and_reordering():
    rng = np.random.default_rng(9)
    side = 0.015
    pos, vel, radii = random_gas(120, side, rng.uniform(0.8e-3, 1.2e-3, 120), rng, 0.05)
    law = ContactLaw(t_c_s=1e-4, restitution=0.5, mu_particle=0.5, mu_wall=0.5)
    eng = Engine(pos, vel, radii, 2500.0, law, 2e-6, walls=box_walls(side), threads=1)
    eng.run(20000)  # a settled heap with persistent contacts
    before = _history_by_ids(eng)
    assert len(before) > 10
    perm = eng._perm.copy()
    eng._pos += rng.normal(0, 1e-9, eng._pos.shape)  # same contacts
    eng.skin_m *= 0.5  # a new cell width: a new cell order
    eng._rebuild()
    assert not np.array_equal(perm, eng._perm)
    assert _history_by_ids(eng) == before


def test_frictionless_scenes_do_not_spin():
    rng = np.random.default_rng(1)
    pos, vel, radii = random_gas(60, 0.01, 1e-3, rng)
    spin = rng.normal(0, 10.0, pos.shape)
    law = ContactLaw(mu_particle=0.0, mu_wall=0.0)
    eng = Engine(pos, vel, radii, 2500.0, law, 2e-6, walls=box_walls(0.01),
                 angular_velocities_rad_s=spin, threads=1)
    eng.run(2000)
    assert eng.n_rebuilds > 1
    np.testing.assert_array_equal(eng.angular_velocities_rad_s, spin)
    assert eng.get_state()["hist"].shape == (0, 3)


def test_state_round_trip_with_a_rotating_rough_wall():
    rw, r_wall, r = 0.012, 0.5e-3, 1e-3
    wall = ParticleWall(fibonacci_shell(2500, rw + r_wall), r_wall, omega_rad_s=3.0)
    pts = fibonacci_shell(300, rw - r - 2e-5)
    pts = pts[pts[:, 2] < -0.7 * rw]
    law = ContactLaw(t_c_s=1e-4, restitution=0.3, mu_particle=0.5, mu_wall=0.5)

    def make():
        return Engine(pts, np.zeros_like(pts), r, 2500.0, law, 2e-6, walls=[wall], threads=1,
                      time_s=0.25)

    ref = make()
    ref.run(3000)
    part = make()
    part.run(1700)
    resumed = Engine.from_state(part.get_state(), law, [wall], threads=1)
    resumed.run(1300)
    assert ref.n_rebuilds > 1 and ref.n_contacts() > 0
    assert resumed.time_s == ref.time_s
    assert np.array_equal(resumed.positions_m, ref.positions_m)
    assert np.array_equal(resumed.angular_velocities_rad_s, ref.angular_velocities_rad_s)
