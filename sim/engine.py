"""The discrete-element engine: spheres, the paper's contact law, walls, gravity.

Loop order of :meth:`Engine.run`, for each step (velocity Verlet with half-kicks)::

    v += dt/2 F(t)/m ;  w += dt/2 T(t)/I           # first half-kick
    x += dt v                                      # drift
    if some particle moved more than skin/2 since the last rebuild
       (lab frame, or rotating frame with a rough wall):
        reorder particles by cell, rebuild the Verlet lists, carry the
        tangential history over
    F, T = contacts(x(t+dt), v(t+dt/2), w(t+dt/2)) + gravity
    v += dt/2 F/m ;  w += dt/2 T/I                 # second half-kick

Velocity-dependent forces (normal damping, tangential spring increment) use the
half-step velocities, the standard DEM practice. Particles are solid spheres
(``I = 2/5 m r**2``); their orientation is not tracked (no force depends on
it). Frictionless laws skip rotation and contact history entirely.

Every few steps (``check_interval``, and at each rebuild) the engine checks for
NaN, for an overlap above 10 % of the smaller diameter and for runaway speeds
(a particle moving more than a tenth of the smallest diameter per step), and
raises :class:`InstabilityError` if it finds one.

Results are bit-identical for identical inputs whatever the number of threads:
each force and torque sum is made by a single thread in a fixed order.
"""

from __future__ import annotations

import math
import time

import numpy as np

from tumblerlab.errors import ConfigError, TumblerError

from .contact import ContactLaw
from .walls import ParticleWall, PlaneWall, SphereWall

__all__ = ["Engine", "InstabilityError"]

#: Largest overlap / smaller diameter before :class:`InstabilityError`.
MAX_OVERLAP_RATIO = 0.10
_STATE_VERSION = 1


class InstabilityError(TumblerError):
    """The simulation blew up (NaN, excessive overlap or runaway speed)."""


def _as_array(value, shape, name, dtype=np.float64):
    try:
        arr = np.array(value, dtype=dtype, order="C")
    except (TypeError, ValueError):
        raise ConfigError(f"Engine: {name}: expected numbers of shape {shape}") from None
    if arr.ndim == 0 and len(shape) == 1:
        arr = np.full(shape, arr.item(), dtype=dtype)
    if arr.shape != tuple(shape):
        raise ConfigError(f"Engine: {name}: expected shape {tuple(shape)}; got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"Engine: {name}: expected finite values; got NaN or inf")
    return arr


def _encode_walls(walls):
    kinds, pars, pwalls = [], [], []
    for k, w in enumerate(walls):
        if isinstance(w, SphereWall):
            kinds.append(0)
            pars.append([w.radius_m, w.omega_rad_s, 0.0, 0.0, 0.0, 0.0])
        elif isinstance(w, PlaneWall):
            kinds.append(1)
            pars.append(list(w.point_m) + list(w.normal))
        elif isinstance(w, ParticleWall):
            pwalls.append(w)
        else:
            raise ConfigError(f"Engine: walls[{k}]: expected a SphereWall, PlaneWall or "
                              f"ParticleWall; got {type(w).__name__}")
    sw_kind = np.array(kinds, dtype=np.int64)
    sw_par = np.array(pars, dtype=np.float64).reshape(len(kinds), 6)
    if pwalls:
        omegas = {w.omega_rad_s for w in pwalls}
        if len(omegas) > 1:
            raise ConfigError(f"Engine: walls: all ParticleWalls must turn at the same "
                              f"omega_rad_s; got {sorted(omegas)}")
        centres = np.concatenate([w.centres_m for w in pwalls])
        radii = np.concatenate([w.radii_m for w in pwalls])
        w_omega = pwalls[0].omega_rad_s
    else:
        centres = np.empty((0, 3))
        radii = np.empty(0)
        w_omega = 0.0
    return sw_kind, sw_par, centres, radii, w_omega


class Engine:
    """DEM of spheres with the paper's contact law (see :mod:`sim.contact`).

    Parameters
    ----------
    positions_m : array_like of shape (N, 3)
        Centres [m], tumbler frame.
    velocities_m_s : array_like of shape (N, 3)
        Velocities [m/s].
    radii_m : array_like of shape (N,) or float
        Radii [m].
    densities_kg_m3 : array_like of shape (N,) or float
        Material densities [kg/m^3]; masses are ``4/3 pi r**3 rho``.
    law : ContactLaw
        Contact parameters.
    dt_s : float
        Time step [s]; at most ``t_c / 5`` (the paper uses ``t_c / 50``).
    gravity_m_s2 : array_like of shape (3,)
        Gravitational acceleration [m/s^2].
    walls : sequence of SphereWall, PlaneWall, ParticleWall
        Any number of walls (all ParticleWalls must share one ``omega``).
    angular_velocities_rad_s : array_like of shape (N, 3), optional
        Initial spins [rad/s]; zero by default.
    threads : int, optional
        Numba threads used by :meth:`run` (default: all available).
    skin_m : float, optional
        Verlet skin [m]; default 0.15 mean diameters.
    time_s : float
        Time of the initial state [s] (the rough wall's angle is ``omega t``).
    check_interval : int
        Steps between two instability checks (also checked at every rebuild).
    profile : bool, optional
        Split the step time between forces and integration in
        :attr:`timings_s` (costs about a microsecond per step); default on
        for N >= 4000.

    Attributes
    ----------
    timings_s : dict
        Wall-clock seconds spent by :meth:`run`: ``"neighbour_search"``
        (reordering, list rebuilds, history transfer), ``"forces"`` (pair
        forces, gather, walls, gravity and the closing half-kick), of which
        ``"pair_forces"`` the pair pass alone, ``"integration"`` (opening
        half-kick, drift, displacement check) when profiling, otherwise
        ``"unsplit_steps"`` (forces and integration together).
    n_rebuilds : int
        Neighbour-list rebuilds so far.

    Notes
    -----
    Wall particles are never in the bed's neighbour list: a grid over them is
    built once in the rotating frame and queried at every rebuild.
    """

    def __init__(self, positions_m, velocities_m_s, radii_m, densities_kg_m3, law, dt_s,
                 gravity_m_s2=(0.0, 0.0, -9.81), walls=(), angular_velocities_rad_s=None,
                 threads=None, skin_m=None, time_s=0.0, check_interval=1000, profile=None):
        try:
            pos = np.array(positions_m, dtype=np.float64, order="C")
        except (TypeError, ValueError):
            raise ConfigError("Engine: positions_m: expected numbers of shape (N, 3)") from None
        if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] == 0:
            raise ConfigError(f"Engine: positions_m: expected shape (N, 3) with N >= 1; "
                              f"got {pos.shape}")
        n = pos.shape[0]
        pos = _as_array(pos, (n, 3), "positions_m")
        vel = _as_array(velocities_m_s, (n, 3), "velocities_m_s")
        rad = _as_array(radii_m, (n,), "radii_m")
        rho = _as_array(densities_kg_m3, (n,), "densities_kg_m3")
        if np.any(rad <= 0):
            raise ConfigError("Engine: radii_m: expected radii greater than zero [m]")
        if np.any(rho <= 0):
            raise ConfigError("Engine: densities_kg_m3: expected densities greater than zero")
        angv = (np.zeros((n, 3)) if angular_velocities_rad_s is None
                else _as_array(angular_velocities_rad_s, (n, 3), "angular_velocities_rad_s"))
        if not isinstance(law, ContactLaw):
            raise ConfigError(f"Engine: law: expected a ContactLaw; got {type(law).__name__}")
        dt = float(dt_s)
        if not (dt > 0 and math.isfinite(dt)) or dt > law.t_c_s / 5:
            raise ConfigError(f"Engine: dt_s: expected a time step in (0, t_c/5 = "
                              f"{law.t_c_s / 5:g}] s (the paper uses t_c/50); got {dt_s!r}")
        g = _as_array(gravity_m_s2, (3,), "gravity_m_s2")
        skin = 0.15 * 2.0 * float(rad.mean()) if skin_m is None else float(skin_m)
        if not (skin > 0 and math.isfinite(skin)):
            raise ConfigError(f"Engine: skin_m: expected a skin greater than zero [m]; got {skin_m!r}")
        mass = 4.0 / 3.0 * math.pi * rad ** 3 * rho
        self._setup(law, walls, threads, check_interval, profile)
        self.dt_s = dt
        self.skin_m = skin
        self.gravity_m_s2 = g
        self._time0 = float(time_s)
        self._step = 0
        self._perm = np.arange(n, dtype=np.int64)
        self._pos, self._vel, self._angv = pos, vel, angv
        self._rad, self._rho, self._mass = rad, rho, mass
        self._force = np.zeros((n, 3))
        self._torque = np.zeros((n, 3))
        self._sw_hist = np.zeros((len(self._sw_kind), n if self._fric else 0, 3))
        self._derive_masses()
        self._row_ptr = np.zeros(n + 1, dtype=np.int64)
        self._pair_j = np.empty(0, dtype=np.int32)
        self._hist = np.zeros((0, 3))
        self._wrow_ptr = np.zeros(n + 1, dtype=np.int64)
        self._wall_idx = np.empty(0, dtype=np.int32)
        self._whist = np.zeros((0, 3))
        self._build_wall_grid()
        self._rebuild()
        self._initial_forces()

    # ------------------------------------------------------------------ setup
    def _setup(self, law, walls, threads, check_interval, profile):
        import numba

        self.law = law
        self.walls = tuple(walls)
        self._fric = not law.frictionless
        (self._sw_kind, self._sw_par, self._wall_centres, self._wall_radii,
         self._w_omega) = _encode_walls(self.walls)
        max_threads = numba.config.NUMBA_NUM_THREADS
        if threads is None:
            threads = max_threads
        if int(threads) != threads or not 1 <= int(threads) <= max_threads:
            raise ConfigError(f"Engine: threads: expected an integer in [1, {max_threads}]; "
                              f"got {threads!r}")
        self.threads = int(threads)
        if int(check_interval) < 1:
            raise ConfigError(f"Engine: check_interval: expected an integer >= 1; got {check_interval!r}")
        self.check_interval = int(check_interval)
        self._profile = profile
        self.timings_s = {"neighbour_search": 0.0, "forces": 0.0, "integration": 0.0,
                          "unsplit_steps": 0.0, "pair_forces": 0.0}
        self.n_rebuilds = 0
        self._mid_step = False

    def _derive_masses(self):
        self._inv_m = 1.0 / self._mass
        self._inv_i = 1.0 / (0.4 * self._mass * self._rad ** 2)
        self._min_diameter = 2.0 * float(self._rad.min())

    @staticmethod
    def _transpose(n, row_ptr, pair_j):
        """Start of each particle's ``j``-side pairs, and each pair's slot in that order."""
        from .neighbours import transpose_pairs

        col_ptr, col_pair = transpose_pairs(n, row_ptr, pair_j)
        col_slot = np.empty_like(col_pair)
        col_slot[col_pair] = np.arange(col_pair.shape[0], dtype=col_pair.dtype)
        return col_ptr, col_slot

    def _alloc_pair_scratch(self):
        """Per-pair work arrays, in the order of the ``j``-side gather (transposed list).

        Each pair writes its force, torque term and half overlap, and its
        contact flag, to its slot; the gather then reads them sequentially.
        """
        p = self._pair_j.shape[0]
        self._pout = np.zeros((p, 8 if self._fric else 3))
        self._touch = np.zeros(p, dtype=np.uint8)

    def _alloc_scratch(self, n):
        """Per-step work arrays (fully rewritten every step, never part of the state)."""
        if getattr(self, "_vpred", None) is None or self._vpred.shape[0] != n:
            self._vpred = np.zeros((n, 3))
            self._frow = np.zeros((n, 3))
            self._trow = np.zeros((n, 3))

    def _build_wall_grid(self):
        from .neighbours import build_wall_grid

        if self._wall_centres.shape[0]:
            cutoff = float(self._rad.max() + self._wall_radii.max() + self.skin_m)
            self._wgrid = build_wall_grid(self._wall_centres, self._wall_radii, cutoff)
            self._wpos = self._wgrid.centres_m
            self._wrad = self._wgrid.radii_m
        else:
            self._wgrid = None
            self._wpos = np.zeros((0, 3))
            self._wrad = np.zeros(0)

    def _angle(self, step):
        return self._w_omega * (self._time0 + step * self.dt_s)

    # -------------------------------------------------------------- rebuilds
    def _rebuild(self, step=None):
        """Reorder by cell and rebuild the lists at the positions of ``step``."""
        from .neighbours import (build_pairs, build_wall_pairs, carry_pair_history,
                                 carry_wall_history, cell_grid, sort_by_cell)

        t_start = time.perf_counter()
        step = self._step if step is None else step
        n = self._pos.shape[0]
        lo = self._pos.min(axis=0)
        hi = self._pos.max(axis=0)
        grid = cell_grid(lo, hi, 2.0 * float(self._rad.max()) + self.skin_m,
                         4 * n + 64)
        order, cell_start = sort_by_cell(self._pos, grid)
        new_index = np.empty(n, dtype=np.int64)
        new_index[order] = np.arange(n, dtype=np.int64)
        for name in ("_pos", "_vel", "_angv", "_force", "_torque", "_rad", "_rho", "_mass",
                     "_inv_m", "_inv_i", "_perm"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name)[order]))
        if getattr(self, "_vpred", None) is not None and self._vpred.shape[0] == n:
            # A rebuild in the middle of a step comes after the drift, which predicted the
            # end-of-step velocities that the force pass still needs (normal damping).
            self._vpred = np.ascontiguousarray(self._vpred[order])
        if self._fric and self._sw_hist.shape[0]:
            self._sw_hist = np.ascontiguousarray(self._sw_hist[:, order])
        row_ptr, pair_j = build_pairs(self._pos, self._rad, self.skin_m, grid, cell_start)
        if self._fric:
            hist = np.zeros((pair_j.shape[0], 3))
            carry_pair_history(self._row_ptr, self._pair_j, self._hist, new_index, row_ptr,
                               pair_j, hist)
            self._hist = hist
        self._row_ptr, self._pair_j = row_ptr, pair_j
        self._col_ptr, self._col_slot = self._transpose(n, row_ptr, pair_j)
        self._alloc_pair_scratch()
        angle = self._angle(step)
        if self._wgrid is not None:
            wrow_ptr, wall_idx = build_wall_pairs(self._pos, self._rad, self.skin_m, angle,
                                                  self._wgrid)
            if self._fric:
                whist = np.zeros((wall_idx.shape[0], 3))
                carry_wall_history(self._wrow_ptr, self._wall_idx, self._whist, new_index,
                                   wrow_ptr, wall_idx, whist)
                self._whist = whist
            self._wrow_ptr, self._wall_idx = wrow_ptr, wall_idx
            c, s = math.cos(angle), math.sin(angle)
            self._ref_rot = np.empty_like(self._pos)
            self._ref_rot[:, 0] = self._pos[:, 0]
            self._ref_rot[:, 1] = c * self._pos[:, 1] + s * self._pos[:, 2]
            self._ref_rot[:, 2] = -s * self._pos[:, 1] + c * self._pos[:, 2]
        else:
            self._wrow_ptr = np.zeros(n + 1, dtype=np.int64)
            self._ref_rot = np.zeros((0, 3))
        self._ref_pos = self._pos.copy()
        self._chunk_max = np.zeros((n + 255) // 256)
        self._alloc_scratch(n)
        self.n_rebuilds += 1
        self.timings_s["neighbour_search"] += time.perf_counter() - t_start

    def _kernel_walls(self, angle):
        return (self._sw_kind, self._sw_par, self._sw_hist, self._wrow_ptr, self._wall_idx,
                self._wpos, self._wrad, self._w_omega, math.cos(angle), math.sin(angle),
                self._whist)

    def _initial_forces(self):
        from ._kernels import compute_forces

        law = self.law
        gx, gy, gz = (float(v) for v in self.gravity_m_s2)
        sw_kind, sw_par, sw_hist, wrow, widx, wpos, wrad, wom, c, s, whist = \
            self._kernel_walls(self._angle(self._step))
        compute_forces(self._pos, self._vel, self._angv, self._force, self._torque, self._frow,
                       self._trow, self._rad,
                       self._mass, self._inv_m, self._inv_i, self._row_ptr, self._pair_j,
                       self._col_ptr, self._col_slot, self._pout, self._touch, self._hist,
                       gx, gy, gz, sw_kind, sw_par, sw_hist, wrow, widx, wpos, wrad, wom, c, s,
                       whist, law.stiffness_per_mass, law.damping_per_mass, law.ks_over_kn,
                       law.mu_particle, law.mu_wall, self._fric)

    # ------------------------------------------------------------------- run
    def run(self, n_steps, progress=False):
        """Advance ``n_steps`` time steps.

        Parameters
        ----------
        n_steps : int
            Number of steps (>= 0).
        progress : bool
            Show a tqdm progress bar.

        Raises
        ------
        InstabilityError
            On NaN, an overlap above 10 % of the smaller diameter, or a runaway
            speed, found at the periodic check.
        """
        import numba

        from ._kernels import advance

        n_steps = int(n_steps)
        if n_steps < 0:
            raise ConfigError(f"Engine.run: n_steps: expected an integer >= 0; got {n_steps}")
        law = self.law
        gx, gy, gz = (float(v) for v in self.gravity_m_s2)
        timed = self._profile if self._profile is not None else self._pos.shape[0] >= 4000
        timings = np.zeros(3)
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=n_steps, unit="step", desc="DEM")
        previous_threads = numba.get_num_threads()
        numba.set_num_threads(self.threads)
        t_run = time.perf_counter()
        rebuild_time0 = self.timings_s["neighbour_search"]
        try:
            remaining = n_steps
            since_check = 0
            while remaining > 0:
                chunk = min(remaining, self.check_interval - since_check)
                done, mid = advance(
                    chunk, self._mid_step, self._step, self._time0, self.dt_s,
                    0.25 * self.skin_m ** 2,
                    self._pos, self._vel, self._vpred, self._angv, self._force, self._torque,
                    self._frow, self._trow, self._rad,
                    self._mass, self._inv_m, self._inv_i, self._ref_pos, self._ref_rot,
                    self._wgrid is not None, self._chunk_max,
                    self._row_ptr, self._pair_j, self._col_ptr, self._col_slot, self._pout,
                    self._touch, self._hist, gx, gy, gz, self._sw_kind, self._sw_par,
                    self._sw_hist, self._wrow_ptr, self._wall_idx, self._wpos, self._wrad,
                    self._w_omega, self._whist, law.stiffness_per_mass, law.damping_per_mass,
                    law.ks_over_kn, law.mu_particle, law.mu_wall, self._fric, timed, timings)
                self._step += done
                remaining -= done
                since_check += done
                if bar is not None:
                    bar.update(done)
                self._mid_step = bool(mid)
                if mid:
                    self._check_finite(self._step + 1)
                    self._rebuild(self._step + 1)
                    self._check(self._step + 1)
                    since_check = 0
                elif since_check >= self.check_interval:
                    self._check(self._step)
                    since_check = 0
            if n_steps:
                self._check(self._step)
        finally:
            numba.set_num_threads(previous_threads)
            if bar is not None:
                bar.close()
            elapsed = time.perf_counter() - t_run
            rebuild = self.timings_s["neighbour_search"] - rebuild_time0
            if timed:
                self.timings_s["forces"] += timings[0]
                self.timings_s["integration"] += timings[1]
                self.timings_s["pair_forces"] += timings[2]
            else:
                self.timings_s["unsplit_steps"] += elapsed - rebuild

    # ------------------------------------------------------------ diagnostics
    def _check_finite(self, step):
        if not (np.all(np.isfinite(self._pos)) and np.all(np.isfinite(self._vel))):
            bad = self._perm[~np.all(np.isfinite(self._pos) & np.isfinite(self._vel), axis=1)]
            raise InstabilityError(
                f"DEM blew up at step {step} (t = {self._time0 + step * self.dt_s:.6g} s): "
                f"non-finite position or velocity of particle(s) {bad[:5].tolist()}; "
                f"reduce dt_s (now {self.dt_s:g} s) or check the initial overlaps")

    def _check(self, step):
        self._check_finite(step)
        ratio = self._max_overlap(step)
        t = self._time0 + step * self.dt_s
        if ratio > MAX_OVERLAP_RATIO:
            raise InstabilityError(
                f"DEM unstable at step {step} (t = {t:.6g} s): an overlap of {100 * ratio:.1f} % "
                f"of the smaller diameter (limit {100 * MAX_OVERLAP_RATIO:.0f} %); reduce dt_s "
                f"or the speeds, or decrease t_c_s (a stiffer contact overlaps less)")
        vmax = float(np.sqrt(np.max(np.einsum("ij,ij->i", self._vel, self._vel))))
        if vmax * self.dt_s > 0.1 * self._min_diameter:
            raise InstabilityError(
                f"DEM unstable at step {step} (t = {t:.6g} s): runaway speed {vmax:.3g} m/s "
                f"(a particle moves more than a tenth of the smallest diameter per step)")

    def _max_overlap(self, step):
        from ._kernels import max_overlap_ratio

        angle = self._angle(step)
        return float(max_overlap_ratio(self._pos, self._rad, self._row_ptr, self._pair_j,
                                       self._sw_kind, self._sw_par, self._wrow_ptr,
                                       self._wall_idx, self._wpos, self._wrad,
                                       math.cos(angle), math.sin(angle)))

    def max_overlap_ratio(self):
        """Largest overlap / smaller diameter over the current contacts (walls included)."""
        return self._max_overlap(self._step)

    def n_contacts(self):
        """Number of current contacts: particle pairs, smooth-wall and wall-particle contacts."""
        from ._kernels import count_contacts

        angle = self._angle(self._step)
        return int(count_contacts(self._pos, self._rad, self._row_ptr, self._pair_j,
                                  self._sw_kind, self._sw_par, self._wrow_ptr, self._wall_idx,
                                  self._wpos, self._wrad, math.cos(angle), math.sin(angle)))

    def kinetic_energy_j(self):
        """Translational plus rotational kinetic energy [J]."""
        m = self._mass
        e = 0.5 * np.sum(m * np.einsum("ij,ij->i", self._vel, self._vel))
        e += 0.5 * np.sum(0.4 * m * self._rad ** 2 * np.einsum("ij,ij->i", self._angv, self._angv))
        return float(e)

    def elastic_energy_j(self):
        """Energy stored in the normal and tangential contact springs [J]."""
        from ._kernels import elastic_energy

        angle = self._angle(self._step)
        law = self.law
        return float(elastic_energy(self._pos, self._rad, self._mass, self._row_ptr,
                                    self._pair_j, self._sw_kind, self._sw_par, self._wrow_ptr,
                                    self._wall_idx, self._wpos, self._wrad, math.cos(angle),
                                    math.sin(angle), law.stiffness_per_mass, law.ks_over_kn,
                                    self._hist, self._sw_hist, self._whist, self._fric))

    def frozen_forces(self):
        """Forces [N] and torques [N m] at the current state, without changing it.

        Recomputed from the positions, velocities, spins and contact histories
        (the damping uses the current velocities; no spring is advanced), on
        copies of the histories. Returns ``(forces, torques)``, each of shape
        (N, 3) in the original particle order. A neighbour-list rebuild must not
        change them beyond round-off.
        """
        from ._kernels import compute_forces

        law = self.law
        gx, gy, gz = (float(v) for v in self.gravity_m_s2)
        sw_kind, sw_par, sw_hist, wrow, widx, wpos, wrad, wom, c, s, whist = \
            self._kernel_walls(self._angle(self._step))
        n = self._pos.shape[0]
        force = np.zeros((n, 3))
        torque = np.zeros((n, 3))
        compute_forces(self._pos, self._vel.copy(), self._angv.copy(), force, torque,
                       np.zeros((n, 3)), np.zeros((n, 3)), self._rad,
                       self._mass, self._inv_m, self._inv_i, self._row_ptr, self._pair_j,
                       self._col_ptr, self._col_slot, np.zeros_like(self._pout),
                       np.zeros_like(self._touch), self._hist.copy(),
                       gx, gy, gz, sw_kind, sw_par, sw_hist.copy(), wrow, widx, wpos, wrad, wom,
                       c, s, whist.copy(), law.stiffness_per_mass, law.damping_per_mass,
                       law.ks_over_kn, law.mu_particle, law.mu_wall, self._fric)
        return self._original(force), self._original(torque)

    def potential_energy_j(self):
        """Gravitational potential energy ``-sum m g . x`` [J]."""
        return float(-np.sum(self._mass * (self._pos @ self.gravity_m_s2)))

    # ------------------------------------------------------------ accessors
    def _original(self, arr):
        out = np.empty_like(arr)
        out[self._perm] = arr
        return out

    @property
    def n_particles(self) -> int:
        return self._pos.shape[0]

    @property
    def step_count(self) -> int:
        """Steps done since the initial state given to the constructor."""
        return self._step

    @property
    def time_s(self) -> float:
        """Current time [s] (``time_s`` of the constructor + steps * dt)."""
        return self._time0 + self._step * self.dt_s

    @property
    def positions_m(self):
        """Copy of the centres [m], shape (N, 3), in the original particle order."""
        return self._original(self._pos)

    @property
    def velocities_m_s(self):
        """Copy of the velocities [m/s], shape (N, 3), original order."""
        return self._original(self._vel)

    @property
    def angular_velocities_rad_s(self):
        """Copy of the spins [rad/s], shape (N, 3), original order."""
        return self._original(self._angv)

    @property
    def radii_m(self):
        """Copy of the radii [m], shape (N,), original order."""
        return self._original(self._rad)

    @property
    def masses_kg(self):
        """Copy of the masses [kg], shape (N,), original order."""
        return self._original(self._mass)

    @property
    def forces_n(self):
        """Copy of the total forces [N] at the current step (gravity included), original order."""
        return self._original(self._force)

    @property
    def torques_n_m(self):
        """Copy of the contact torques [N m] at the current step, original order."""
        return self._original(self._torque)

    # ---------------------------------------------------------------- state
    _STATE_ARRAYS = ("_pos", "_vel", "_angv", "_force", "_torque", "_rad", "_rho", "_perm",
                     "_sw_hist", "_row_ptr", "_pair_j", "_hist", "_wrow_ptr", "_wall_idx",
                     "_whist", "_ref_pos", "_ref_rot")

    def get_state(self):
        """Everything needed to continue bit for bit, as a dict of arrays and scalars.

        Arrays are in the engine's internal (cell-sorted) order; ``perm`` maps
        an internal index to the original particle id. Pass the dict to
        :meth:`from_state` with the same law and walls.
        """
        state = {name[1:]: getattr(self, name).copy() for name in self._STATE_ARRAYS}
        state.update(
            version=_STATE_VERSION, step_count=self._step, time0_s=self._time0, dt_s=self.dt_s,
            skin_m=self.skin_m, gravity_m_s2=self.gravity_m_s2.copy(),
            check_interval=self.check_interval, n_rebuilds=self.n_rebuilds,
            n_wall_particles=int(self._wall_centres.shape[0]), n_smooth_walls=len(self._sw_kind),
            frictional=self._fric)
        return state

    @classmethod
    def from_state(cls, state, law, walls=(), threads=None, profile=None):
        """Rebuild an engine from :meth:`get_state` (same law and walls as when saved).

        With the same thread count (in fact, any thread count) the continued
        run is identical to one that never stopped.
        """
        try:
            if int(state["version"]) != _STATE_VERSION:
                raise ConfigError(f"Engine.from_state: state version {state['version']} is not "
                                  f"supported (expected {_STATE_VERSION})")
            eng = cls.__new__(cls)
            eng._setup(law, walls, threads, int(state["check_interval"]), profile)
            if eng._fric != bool(state["frictional"]):
                raise ConfigError("Engine.from_state: law: the state was saved with a "
                                  f"{'frictional' if state['frictional'] else 'frictionless'} law")
            if (int(state["n_wall_particles"]) != eng._wall_centres.shape[0]
                    or int(state["n_smooth_walls"]) != len(eng._sw_kind)):
                raise ConfigError("Engine.from_state: walls: not the walls the state was saved with "
                                  f"(expected {int(state['n_smooth_walls'])} smooth walls and "
                                  f"{int(state['n_wall_particles'])} wall particles)")
            for name in cls._STATE_ARRAYS:
                setattr(eng, name, np.ascontiguousarray(state[name[1:]]).copy())
            eng.dt_s = float(state["dt_s"])
            eng.skin_m = float(state["skin_m"])
            eng.gravity_m_s2 = np.asarray(state["gravity_m_s2"], dtype=np.float64).copy()
            eng._time0 = float(state["time0_s"])
            eng._step = int(state["step_count"])
            eng.n_rebuilds = int(state["n_rebuilds"])
        except KeyError as exc:
            raise ConfigError(f"Engine.from_state: state: missing entry {exc.args[0]!r}") from None
        n = eng._pos.shape[0]
        eng._mass = 4.0 / 3.0 * math.pi * eng._rad ** 3 * eng._rho
        eng._derive_masses()
        eng._build_wall_grid()
        eng._col_ptr, eng._col_slot = eng._transpose(n, eng._row_ptr, eng._pair_j)
        eng._alloc_pair_scratch()
        eng._chunk_max = np.zeros((n + 255) // 256)
        eng._alloc_scratch(n)
        return eng
