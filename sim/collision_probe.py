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

__all__ = ["CollisionProbe", "ProbePair", "probe_binary_collision", "probe_pair",
           "predicted_overlap_ratio", "run_error_estimate", "TimeStepChoice",
           "scene_probe_pairs", "choose_time_step"]

#: Peak overlap over the diameter that sets the probe's approach speed (the relative
#: errors of a linear law do not depend on the speed; this keeps any t_c, size and
#: restitution far from the engine's 10 % overlap guard).
PROBE_OVERLAP_RATIO = 0.02
#: Start phases (fractions of a step) over which the probe averages.
N_PHASES = 8
#: Largest peak overlap over the smaller diameter a probe at a given speed may reach (its
#: speed is lowered to keep it; the engine stops at 10 %).
MAX_PROBE_OVERLAP_RATIO = 0.05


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


@dataclass(frozen=True)
class ProbePair:
    """Who collides in a probe: bead 1 against bead 2 or against a wall.

    Attributes
    ----------
    label : str
        E.g. ``"bed-bed"``, ``"tracer-bed"``, ``"bed-wall"``.
    radius_m, density_kg_m3 : float
        Bead 1 [m], [kg/m^3].
    other_radius_m, other_density_kg_m3 : float
        Bead 2 [m], [kg/m^3] (``wall = "particle"``: the fixed wall particle's radius;
        ``wall = "sphere"``: the sphere's radius; the density is then unused).
    wall : {"", "particle", "sphere"}
        ``""``: two free beads; ``"particle"``: a fixed rough-wall particle (infinite
        mass); ``"sphere"``: the inside of the smooth sphere wall.
    """

    label: str
    radius_m: float
    density_kg_m3: float
    other_radius_m: float
    other_density_kg_m3: float = 0.0
    wall: str = ""


def _mass(radius_m, density_kg_m3):
    return 4.0 / 3.0 * math.pi * radius_m ** 3 * density_kg_m3


def _pair_setup(pair: ProbePair, speed, gap_m, walls_api):
    """Positions, velocities, radii, densities and walls of a probe just before contact."""
    r1, r2 = pair.radius_m, pair.other_radius_m
    if pair.wall == "":
        m1, m2 = _mass(r1, pair.density_kg_m3), _mass(r2, pair.other_density_kg_m3)
        half = gap_m / 2.0
        pos = np.array([[0.0, -r1 - half, 0.0], [0.0, r2 + half, 0.0]])
        vel = np.array([[0.0, speed * m2 / (m1 + m2), 0.0], [0.0, -speed * m1 / (m1 + m2), 0.0]])
        return pos, vel, np.array([r1, r2]), np.array([pair.density_kg_m3,
                                                       pair.other_density_kg_m3]), ()
    if pair.wall == "particle":
        wall = walls_api.ParticleWall(np.zeros((1, 3)), r2, 0.0)
        y0 = -(r1 + r2 + gap_m)
    else:
        wall = walls_api.SphereWall(r2, 0.0)
        y0 = r2 - r1 - gap_m
    return (np.array([[0.0, y0, 0.0]]), np.array([[0.0, speed, 0.0]]), np.array([r1]),
            np.array([pair.density_kg_m3]), (wall,))


def _overlap(pair: ProbePair, p):
    r1, r2 = pair.radius_m, pair.other_radius_m
    if pair.wall == "":
        return r1 + r2 - float(np.linalg.norm(p[1] - p[0]))
    if pair.wall == "particle":                      # the wall particle at the origin
        return r1 + r2 - float(np.linalg.norm(p[0]))
    return float(np.linalg.norm(p[0])) + r1 - r2


def _relative_speed(pair: ProbePair, u):
    """Separation speed after the contact (positive when they part)."""
    if pair.wall == "":
        return float(u[1, 1] - u[0, 1])
    return -float(u[0, 1])


def _speed_for(law, pair: ProbePair, speed_m_s):
    """The probe's approach speed [m/s]: ``speed_m_s``, lowered to keep the peak overlap at
    most :data:`MAX_PROBE_OVERLAP_RATIO` of the smaller diameter (None: the 2 % one)."""
    d = 2.0 * (min(pair.radius_m, pair.other_radius_m) if pair.wall != "sphere"
               else pair.radius_m)
    per_speed = predicted_overlap_ratio(law.t_c_s, law.restitution, 1.0, d)
    if speed_m_s is None:
        return PROBE_OVERLAP_RATIO / per_speed
    return min(float(speed_m_s), MAX_PROBE_OVERLAP_RATIO / per_speed)


def _collide_pair(law, dt_s, pair: ProbePair, threads, phase, speed_m_s=None):
    """Run one head-on collision; (restitution, contact time [s], KE ratio, max overlap).

    The contact begins ``phase`` (in [0, 1)) of a step after the third step.
    """
    from .engine import Engine
    from . import walls as walls_api

    speed = _speed_for(law, pair, speed_m_s)
    gap_m = (2.0 + phase) * speed * dt_s
    pos, vel, rad, rho, walls = _pair_setup(pair, speed, gap_m, walls_api)
    eng = Engine(pos, vel, rad, rho, law, dt_s, gravity_m_s2=(0.0, 0.0, 0.0), walls=walls,
                 threads=threads, check_interval=1)
    ke0 = eng.kinetic_energy_j()
    max_steps = int(20 * law.t_c_s / dt_s) + 100
    t_prev, d_prev = eng.time_s, -gap_m
    t_in = t_out = None
    d_max = 0.0
    for _ in range(max_steps):
        eng.run(1)
        d = _overlap(pair, eng.positions_m)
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
    e_meas = _relative_speed(pair, eng.velocities_m_s) / speed
    d_min = 2.0 * min(rad.min(), pair.other_radius_m)
    return e_meas, t_out - t_in, eng.kinetic_energy_j() / ke0, d_max / d_min


def _collide(law, dt_s, radius_m, density_kg_m3, threads, phase):
    """Two equal beads head-on (see :func:`_collide_pair`)."""
    pair = ProbePair("bed-bed", radius_m, density_kg_m3, radius_m, density_kg_m3)
    return _collide_pair(law, dt_s, pair, threads, phase)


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
    pair = ProbePair("bed-bed", radius_m, density_kg_m3, radius_m, density_kg_m3)
    return probe_pair(t_c_s, restitution, dt_s, pair, threads=threads, n_phases=n_phases)


def probe_pair(t_c_s, restitution, dt_s, pair: ProbePair, *, speed_m_s=None, threads=1,
               n_phases=N_PHASES, energy=True) -> CollisionProbe:
    """:func:`probe_binary_collision` for any pair: unequal beads, or a bead and a wall.

    Parameters
    ----------
    t_c_s, restitution, dt_s : float
        The law and the time step [s].
    pair : ProbePair
    speed_m_s : float, optional
        Normal approach speed [m/s], lowered where the peak overlap would exceed
        :data:`MAX_PROBE_OVERLAP_RATIO`; default: the speed of a 2 % peak overlap. (The
        law is linear: the relative errors do not depend on the speed.)
    threads, n_phases : int
        As in :func:`probe_binary_collision`.
    energy : bool
        Also run the elastic twin (``energy_*`` fields; NaN when False).

    Returns
    -------
    CollisionProbe
    """
    from .contact import ContactLaw

    law = ContactLaw(t_c_s=t_c_s, restitution=restitution, mu_particle=0.0, mu_wall=0.0)
    elastic = ContactLaw(t_c_s=t_c_s, restitution=1.0, mu_particle=0.0, mu_wall=0.0)
    if not (isinstance(n_phases, int) and n_phases >= 1):
        raise ConfigError(f"collision probe: n_phases = {n_phases!r}: expected an integer >= 1")
    phases = (np.arange(n_phases) + 0.5) / n_phases
    runs = np.array([_collide_pair(law, dt_s, pair, threads, ph, speed_m_s) for ph in phases])
    if restitution == 1.0:
        energy_err = runs[:, 0] ** 2 - 1.0
    elif energy:
        energy_err = np.array([_collide_pair(elastic, dt_s, pair, threads, ph, speed_m_s)[2]
                               for ph in phases]) - 1.0
    else:
        energy_err = np.full(n_phases, math.nan)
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
        energy_rel_error=float(energy_err.mean()),
        energy_worst_rel_error=float(np.abs(energy_err).max()),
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


# ------------------------------------------------------------------ dt = "auto"

#: The paper's time step, as a divisor of t_c (the speed-up of "auto" is against it).
PAPER_DT_DIVISOR = 50
#: Finest step "auto" tries, as a divisor of t_c.
MAX_AUTO_DIVISOR = 2000


@dataclass(frozen=True)
class TimeStepChoice:
    """What ``[time] time_step_s = "auto"`` chose, and why.

    Attributes
    ----------
    dt_s : float
        The chosen step ``t_c / divisor`` [s].
    divisor : int
        The smallest whole ``n`` (largest ``t_c / n``) whose probes all meet the tolerance.
    tolerance : float
        ``[time] max_collision_error``.
    error : float
        The largest relative error at ``dt_s`` over the pairs, restitution and contact
        time, worst start phase.
    errors : dict
        ``{pair label: {"restitution": worst rel. error, "contact_time": ...,
        "speed_m_s": probe speed}}`` at ``dt_s``.
    paper_error : float
        The same largest error at the paper's ``t_c / 50``.
    speedup_vs_paper : float
        ``divisor_paper / divisor``: steps of ``t_c / 50`` per step of ``dt_s``.
    tried : tuple
        ``(divisor, error)`` of every probe made.
    smallest_divisor : int
        ``n`` of the scene's largest admissible step: ``divisor`` equals it when the
        stability limit, not the tolerance, sets the step.
    """

    dt_s: float
    divisor: int
    tolerance: float
    error: float
    errors: dict
    paper_error: float
    speedup_vs_paper: float
    tried: tuple
    smallest_divisor: int = 10

    def summary(self) -> str:
        """One line: dt, the errors per pair and the speed-up against t_c/50."""
        per = "; ".join(f"{k} e {100 * v['restitution']:.3g} %, t_c {100 * v['contact_time']:.3g} %"
                        for k, v in self.errors.items())
        why = (f"the scene's largest admissible step, whose binary collisions are already within "
               f"{100 * self.tolerance:g} %" if self.divisor == self.smallest_divisor else
               f"the largest step whose binary collisions keep restitution and contact time "
               f"within {100 * self.tolerance:g} %")
        return (f"dt = auto: t_c/{self.divisor} = {self.dt_s:.4g} s, {why} (worst start "
                f"phase: {per}); "
                f"{self.speedup_vs_paper:.3g}x fewer steps than the paper's t_c/50 (error "
                f"there {100 * self.paper_error:.2g} %)")


def scene_probe_pairs(scene) -> list[ProbePair]:
    """The pairs whose collisions ``"auto"`` probes: bed-bed, bed-wall, and tracer-bed for
    each tracer of another size or density than the bed's mean bead."""
    r, rho = scene.bed.diameter_m / 2, scene.bed.density_kg_m3
    pairs = [ProbePair("bed-bed", r, rho, r, rho)]
    if scene.wall.kind == "rough":
        pairs.append(ProbePair("bed-wall", r, rho, scene.wall.particle_diameter_m / 2,
                               0.0, "particle"))
    else:
        pairs.append(ProbePair("bed-wall", r, rho, scene.tumbler.radius_m, 0.0, "sphere"))
    seen = set()
    for tr in scene.tracers:
        key = (tr.diameter_m / 2, tr.density_kg_m3 or rho)
        if key != (r, rho) and key not in seen:
            seen.add(key)
            pairs.append(ProbePair(f"tracer-bed ({tr.name})", key[0], key[1], r, rho))
    return pairs


def scene_impact_speed_m_s(scene) -> float:
    """The speed the probes of ``"auto"`` approach at [m/s]: the larger of the wall speed
    ``omega R`` and the flowing layer's collision speed scale ``sqrt(g d)``."""
    t = scene.tumbler
    return max(t.omega_rad_s * t.radius_m, math.sqrt(t.gravity_m_s2 * scene.bed.diameter_m))


def choose_time_step(scene, smallest_divisor: int) -> TimeStepChoice:
    """The largest ``dt = t_c / n`` (whole ``n >= smallest_divisor``) whose probes all meet
    ``[time] max_collision_error``.

    Every pair of :func:`scene_probe_pairs` is probed at the scene's law and impact speed
    (:func:`scene_impact_speed_m_s`) over :data:`N_PHASES` start phases; the error of a
    step is the largest relative error of the restitution and of the contact time over
    the pairs and phases. The errors fall as ``n**-2``: ``n`` is predicted from the probe
    at ``smallest_divisor``, raised until it meets the tolerance and lowered while
    ``n - 1`` still does.

    Parameters
    ----------
    scene : sim.scene.Scene
        Its ``[contact]``, ``[bed]``, ``[wall]``, ``[[tracer]]`` and ``[time]
        max_collision_error`` are read.
    smallest_divisor : int
        ``n`` of the scene's largest admissible step (``t_c / 10``, or the damping limit).

    Raises
    ------
    ConfigError
        When even ``t_c / MAX_AUTO_DIVISOR`` misses the tolerance.
    """
    c, tol = scene.contact, scene.time.max_collision_error
    pairs = scene_probe_pairs(scene)
    speed = scene_impact_speed_m_s(scene)
    cache = {}

    def probes(n):
        if n not in cache:
            cache[n] = {p.label: probe_pair(c.collision_time_s, c.restitution,
                                            c.collision_time_s / n, p, speed_m_s=speed,
                                            energy=False) for p in pairs}
        return cache[n]

    def error(n):
        return max(max(p.restitution_worst_rel_error, p.contact_time_worst_rel_error)
                   for p in probes(n).values())

    lo = n = int(smallest_divisor)          # lo: a divisor known to miss the tolerance
    while error(n) > tol:
        if n >= MAX_AUTO_DIVISOR:
            raise ConfigError(f"[time] max_collision_error = {tol:g}: not met even at "
                              f"dt = t_c/{MAX_AUTO_DIVISOR} (error {error(n):.3g}); expected a "
                              f"larger tolerance")
        lo, n = n, min(MAX_AUTO_DIVISOR, max(n + 1, _predicted_divisor(n, error(n), tol)))
    while n - lo > 1:                       # n meets it; bisect (model-guided) down to lo + 1
        m = min(n - 1, max(lo + 1, _predicted_divisor(n, error(n), tol)))
        if error(m) <= tol:
            n = m
        else:
            lo = m
    at = probes(n)
    errors = {k: {"restitution": p.restitution_worst_rel_error,
                  "contact_time": p.contact_time_worst_rel_error,
                  "speed_m_s": _speed_for(_law_of(c), _pair_named(pairs, k), speed)}
              for k, p in at.items()}
    return TimeStepChoice(
        dt_s=c.collision_time_s / n, divisor=n, tolerance=tol, error=error(n), errors=errors,
        paper_error=error(PAPER_DT_DIVISOR), speedup_vs_paper=PAPER_DT_DIVISOR / n,
        tried=tuple(sorted((k, error(k)) for k in cache)), smallest_divisor=int(smallest_divisor))


def _predicted_divisor(n, error, tol):
    """The divisor at which an error ``error`` at ``t_c / n``, falling as ``n**-2``, meets
    ``tol`` (rounded up)."""
    return math.ceil(n * math.sqrt(error / tol) - 1e-9)


def _law_of(contact):
    """A frictionless :class:`sim.contact.ContactLaw` of a scene's ``[contact]``."""
    from .contact import ContactLaw

    return ContactLaw(t_c_s=contact.collision_time_s, restitution=contact.restitution,
                      mu_particle=0.0, mu_wall=0.0)


def _pair_named(pairs, label):
    """The pair of ``pairs`` labelled ``label``."""
    return next(p for p in pairs if p.label == label)
