"""Binary-collision probe: what a time step costs in restitution and contact time.

Two equal spheres meet head-on, without gravity or friction, in
:class:`sim.engine.Engine`, stepped one step at a time. The contact law of
:mod:`sim.contact` gives, for every pair, a contact of duration exactly ``t_c``
and a normal restitution exactly ``e`` (the linear spring-dashpot, unclamped),
so any difference measured here is the integration error of the time step
``dt``. An elastic twin collision (``e = 1``) measures the energy balance of the
integrator across a contact: the relative change of kinetic energy between
before and after, which is exactly zero for the continuous law.

The contact start and end are the zero crossings of the overlap, interpolated
linearly between the two steps that bracket each; the interpolation error is
of order ``(dt / t_c)**2`` of ``t_c``, below the integration error measured.

The error depends on where between two steps the contact begins: the
damping force jumps to ``c_n v_n`` at first touch, and the step that first
sees the overlap applies it for a whole step. Averaged over that phase the
error is second order in ``dt``; its worst case is first order (about
``0.25 dt / t_c`` in restitution at ``e = 0.87``). The probe therefore repeats
the collision at :data:`N_PHASES` evenly spaced start phases and reports the
mean and the worst relative error.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from tumblerlab.errors import ConfigError

__all__ = ["CollisionProbe", "probe_binary_collision", "predicted_overlap_ratio",
           "run_error_estimate"]

#: Peak overlap over the diameter that sets the probe's approach speed (the relative
#: errors of a linear law do not depend on the speed; this keeps any t_c, size and
#: restitution far from the engine's 10 % overlap guard).
PROBE_OVERLAP_RATIO = 0.02
#: Start phases (fractions of a step) over which the probe averages.
N_PHASES = 8


@dataclass(frozen=True)
class CollisionProbe:
    """Outcome of one binary-collision probe.

    Attributes
    ----------
    t_c_s, dt_s : float
        Nominal collision time and the time step [s].
    restitution_nominal, restitution_measured : float
        ``e`` of the law and the measured ratio of separation to approach speed.
    restitution_rel_error : float
        ``e_measured / e - 1`` (``e_measured`` the mean over the start phases).
    restitution_worst_rel_error : float
        Largest ``|e / e_nominal - 1|`` over the start phases.
    contact_time_s : float
        Measured duration of the contact [s] (mean over the phases).
    contact_time_rel_error, contact_time_worst_rel_error : float
        ``contact_time_s / t_c - 1`` and its largest magnitude over the phases.
    energy_rel_error, energy_worst_rel_error : float
        Elastic twin (``e = 1``): ``KE_after / KE_before - 1``, mean and largest
        magnitude over the phases.
    max_overlap_ratio : float
        Largest overlap over the diameter during the probe's contact.
    """

    t_c_s: float
    dt_s: float
    restitution_nominal: float
    restitution_measured: float
    restitution_rel_error: float
    restitution_worst_rel_error: float
    contact_time_s: float
    contact_time_rel_error: float
    contact_time_worst_rel_error: float
    energy_rel_error: float
    energy_worst_rel_error: float
    max_overlap_ratio: float

    def as_dict(self) -> dict:
        """Plain dict (JSON-ready floats)."""
        return {k: float(v) for k, v in asdict(self).items()}


def _crossing(t0, d0, t1, d1):
    return t0 + (t1 - t0) * (-d0) / (d1 - d0)


def _collide(law, dt_s, radius_m, density_kg_m3, threads, phase):
    """Run one head-on collision; (restitution, contact time [s], KE ratio, max overlap).

    The contact begins ``phase`` (in [0, 1)) of a step after the third step.
    """
    from .engine import Engine

    speed = PROBE_OVERLAP_RATIO / predicted_overlap_ratio(law.t_c_s, law.restitution, 1.0,
                                                          2.0 * radius_m)
    v = speed / 2.0
    gap_m = (2.0 + phase) * speed * dt_s
    half = radius_m + gap_m / 2.0
    pos = np.array([[0.0, -half, 0.0], [0.0, half, 0.0]])
    vel = np.array([[0.0, v, 0.0], [0.0, -v, 0.0]])
    eng = Engine(pos, vel, radius_m, density_kg_m3, law, dt_s, gravity_m_s2=(0.0, 0.0, 0.0),
                 threads=threads, check_interval=1)
    ke0 = eng.kinetic_energy_j()
    max_steps = int(20 * law.t_c_s / dt_s) + 100
    t_prev, d_prev = eng.time_s, -gap_m
    t_in = t_out = None
    d_max = 0.0
    for _ in range(max_steps):
        eng.run(1)
        p = eng.positions_m
        d = 2.0 * radius_m - float(np.linalg.norm(p[1] - p[0]))
        t = eng.time_s
        if t_in is None and d > 0:
            t_in = _crossing(t_prev, d_prev, t, d)
        elif t_in is not None and d <= 0:
            t_out = _crossing(t_prev, d_prev, t, d)
            break
        d_max = max(d_max, d)
        t_prev, d_prev = t, d
    if t_out is None:
        raise ConfigError(f"collision probe: the contact did not end within {max_steps} steps "
                          f"(t_c = {law.t_c_s:g} s, dt = {dt_s:g} s)")
    u = eng.velocities_m_s
    e_meas = float(u[1, 1] - u[0, 1]) / speed
    return e_meas, t_out - t_in, eng.kinetic_energy_j() / ke0, d_max / (2 * radius_m)


def probe_binary_collision(t_c_s, restitution, dt_s, *, radius_m=1e-3,
                           density_kg_m3=1308.0, threads=1,
                           n_phases=N_PHASES) -> CollisionProbe:
    """Measure restitution, contact time and energy balance of one binary collision.

    Parameters
    ----------
    t_c_s : float
        Collision time of the law [s].
    restitution : float
        Normal restitution ``e`` in (0, 1].
    dt_s : float
        Time step [s], at most ``t_c / 5`` (the engine's limit).
    radius_m, density_kg_m3 : float
        Size [m] and density [kg/m^3] of the two spheres (the relative errors do
        not depend on them: the law scales ``k_n`` with the pair's mass).
    threads : int
        Engine threads (the probe has two particles: 1 is fastest).
    n_phases : int
        Start phases of the contact within a step averaged over (>= 1).

    Returns
    -------
    CollisionProbe

    Examples
    --------
    The paper's law (``t_c = 1e-4 s``, ``e = 0.87``) at ``dt = t_c/50``: restitution and
    contact time within 0.1 % of the law's (the exact values of the continuous law):

    >>> probe = probe_binary_collision(1e-4, 0.87, 2e-6, n_phases=2)
    >>> abs(probe.restitution_rel_error) < 1e-3, abs(probe.contact_time_rel_error) < 1e-3
    (True, True)
    """
    from .contact import ContactLaw

    law = ContactLaw(t_c_s=t_c_s, restitution=restitution, mu_particle=0.0, mu_wall=0.0)
    elastic = ContactLaw(t_c_s=t_c_s, restitution=1.0, mu_particle=0.0, mu_wall=0.0)
    if not (isinstance(n_phases, int) and n_phases >= 1):
        raise ConfigError(f"collision probe: n_phases = {n_phases!r}: expected an integer >= 1")
    phases = (np.arange(n_phases) + 0.5) / n_phases
    runs = np.array([_collide(law, dt_s, radius_m, density_kg_m3, threads, ph)
                     for ph in phases])
    if restitution == 1.0:
        energy = runs[:, 0] ** 2 - 1.0
    else:
        energy = np.array([_collide(elastic, dt_s, radius_m, density_kg_m3, threads, ph)[2]
                           for ph in phases]) - 1.0
    e_err = runs[:, 0] / restitution - 1.0
    t_err = runs[:, 1] / t_c_s - 1.0
    return CollisionProbe(
        t_c_s=float(t_c_s), dt_s=float(dt_s), restitution_nominal=float(restitution),
        restitution_measured=float(runs[:, 0].mean()),
        restitution_rel_error=float(runs[:, 0].mean() / restitution - 1.0),
        restitution_worst_rel_error=float(np.abs(e_err).max()),
        contact_time_s=float(runs[:, 1].mean()),
        contact_time_rel_error=float(runs[:, 1].mean() / t_c_s - 1.0),
        contact_time_worst_rel_error=float(np.abs(t_err).max()),
        energy_rel_error=float(energy.mean()), energy_worst_rel_error=float(np.abs(energy).max()),
        max_overlap_ratio=float(runs[:, 3].max()))


def predicted_overlap_ratio(t_c_s, restitution, speed_m_s, diameter_m) -> float:
    """Peak overlap over the diameter of a head-on impact at ``speed_m_s`` (closed form).

    The damped oscillator ``delta'' + 2|gamma| delta' + w0^2 delta = 0`` with
    ``delta'(0) = speed`` peaks at ``speed / w_d exp(-|gamma| t*) sin(w_d t*)``,
    ``w_d = pi / t_c``, ``tan(w_d t*) = w_d / |gamma|``.

    Parameters
    ----------
    t_c_s, restitution : float
        Law parameters.
    speed_m_s : float
        Normal approach speed [m/s].
    diameter_m : float
        The smaller diameter [m].
    """
    wd = math.pi / t_c_s
    g = abs(math.log(restitution)) / t_c_s
    t_star = math.atan2(wd, g) / wd
    return speed_m_s / wd * math.exp(-g * t_star) * math.sin(wd * t_star) / diameter_m


def run_error_estimate(t_c_s, restitution, dt_s, *, radius_m, density_kg_m3,
                       max_overlap_ratio, wall_s, steps) -> dict:
    """The error estimate a ``tumbler sim`` output carries next to its run time.

    Parameters
    ----------
    t_c_s, restitution, dt_s : float
        The run's collision time [s], restitution and time step [s].
    radius_m, density_kg_m3 : float
        Bed-particle radius [m] and density [kg/m^3] of the probe.
    max_overlap_ratio : float
        Largest overlap over the smaller diameter recorded during the run.
    wall_s : float
        Wall-clock time of the run [s].
    steps : int
        Time steps taken.

    Returns
    -------
    dict
        ``dt_over_t_c``; ``probe`` (:class:`CollisionProbe` at ``dt`` over 4
        start phases, as a dict); ``probe_2dt`` (at ``2 dt``, when ``2 dt <= t_c/5``) and
        ``observed_order`` (``log2`` of the restitution-error ratio, about 2);
        ``energy_balance_residual`` (the elastic probe's mean
        ``KE_after/KE_before - 1``); ``max_overlap_ratio``; ``wall_s``;
        ``steps``; ``steps_per_s``.
    """
    probe = probe_binary_collision(t_c_s, restitution, dt_s, radius_m=radius_m,
                                   density_kg_m3=density_kg_m3, n_phases=4)
    out = {"dt_over_t_c": dt_s / t_c_s, "probe": probe.as_dict()}
    if 2 * dt_s <= t_c_s / 5:
        coarse = probe_binary_collision(t_c_s, restitution, 2 * dt_s, radius_m=radius_m,
                                        density_kg_m3=density_kg_m3, n_phases=4)
        out["probe_2dt"] = coarse.as_dict()
        ratio = abs(coarse.restitution_rel_error) / max(abs(probe.restitution_rel_error), 1e-300)
        out["observed_order"] = math.log2(ratio) if ratio > 0 else math.nan
    out.update(energy_balance_residual=probe.energy_rel_error,
               max_overlap_ratio=float(max_overlap_ratio), wall_s=float(wall_s),
               steps=int(steps), steps_per_s=steps / wall_s if wall_s > 0 else math.nan)
    return out
