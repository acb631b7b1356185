"""The run loop's operations: writers of tracks, snapshots and diagnostics, the settling test.

Each operation has a :class:`~sim.triggers.Trigger` and is called by the loop of
:mod:`sim.run` with a :class:`Now` (the engine at the current step) whenever its trigger
fires, as HOOMD-blue calls ``hoomd.write`` operations on ``hoomd.trigger.Periodic``.
Writers only buffer into a :class:`sim.output.RunOutput`; the loop flushes the buffer at
every checkpoint. An operation returns True to end the current phase (the settling test
does, once the bed has settled).
"""

from __future__ import annotations

import math
import time
from functools import cached_property

import numpy as np

from .fill import is_settled
from .observables import surface_angle_com
from .triggers import Trigger

__all__ = ["Now", "PathWriter", "SnapshotWriter", "DiagnosticsWriter", "SettleTest",
           "bed_rms_speed_m_s"]


class Now:
    """The engine at one step, read once for every operation that fires there.

    Parameters
    ----------
    engine : sim.engine.Engine
    step : int
        Step of the current phase.

    Attributes
    ----------
    positions_m, velocities_m_s : ndarray of shape (N, 3)
        Read from the engine on first use.
    """

    def __init__(self, engine, step: int):
        self.engine = engine
        self.step = int(step)
        self.t_s = float(engine.time_s)

    @cached_property
    def positions_m(self):
        return self.engine.positions_m

    @cached_property
    def velocities_m_s(self):
        return self.engine.velocities_m_s


def bed_rms_speed_m_s(velocities_m_s, tracer_rows) -> float:
    """Root-mean-square speed [m/s] of the bed particles (tracers left out); 0 if none."""
    bed = np.ones(len(velocities_m_s), bool)
    bed[np.asarray(tracer_rows, np.int64)] = False
    v = np.asarray(velocities_m_s)[bed]
    return math.sqrt(float(np.mean(np.einsum("ij,ij->i", v, v)))) if v.size else 0.0


class PathWriter:
    """Samples the paths of some particles (the tracers, or the chosen bed particles).

    Parameters
    ----------
    trigger : Trigger
    output : sim.output.RunOutput
    set_name : str
        The output's track set (``"tracers"`` or ``"beds"``).
    names : list of str
        Track names, sorted, one per row.
    rows : array_like of int
        Engine rows of the particles, in ``names`` order.
    """

    def __init__(self, trigger: Trigger, output, set_name, names, rows):
        self.trigger = trigger
        self.output = output
        self.set_name = set_name
        self.names = list(names)
        self.rows = np.asarray(rows, np.int64)

    def __call__(self, now: Now):
        if self.names:
            self.output.add_samples(self.set_name, self.names, now.t_s, now.step,
                                    now.positions_m[self.rows], now.velocities_m_s[self.rows])


class SnapshotWriter:
    """Writes a snapshot of every particle (positions, velocities, spins).

    Parameters
    ----------
    trigger : Trigger
    output : sim.output.RunOutput
    """

    def __init__(self, trigger: Trigger, output):
        self.trigger = trigger
        self.output = output

    def __call__(self, now: Now):
        self.output.add_snapshot(now.t_s, now.step, now.positions_m, now.velocities_m_s,
                                 now.engine.angular_velocities_rad_s)


class DiagnosticsWriter:
    """One row of ``/sim/diagnostics``, and what depends on it.

    Columns: time, phase, kinetic energy, largest overlap / diameter, contacts, steps/s
    since the previous row (wall clock), rms speed and free-surface angle of the bed
    (tracers left out). The largest overlap seen is kept in ``results``; while rotating,
    the steady-flow detector is fed and the progress bar shows the rate and the angle.

    Parameters
    ----------
    trigger : Trigger
    output : sim.output.RunOutput
    phase_code : int
        0 settling, 1 rotating.
    radii_m : ndarray of shape (N,)
    tracer_rows : ndarray of int
    results : dict
        The run's results; ``max_overlap_ratio_seen`` is updated.
    steady : sim.observables.SteadyDetector, optional
    bar : progress bar, optional
        Anything with ``set_postfix_str``.
    """

    def __init__(self, trigger: Trigger, output, phase_code: int, radii_m, tracer_rows,
                 results: dict, steady=None, bar=None):
        self.trigger = trigger
        self.output = output
        self.phase_code = int(phase_code)
        self.radii_m = np.asarray(radii_m, float)
        self.bed = np.ones(len(self.radii_m), bool)
        self.bed[np.asarray(tracer_rows, np.int64)] = False
        self.results = results
        self.steady = steady
        self.bar = bar
        self.start(0)

    def start(self, step: int):
        """Count the rate (steps/s) of the next row from ``step``, now."""
        self._wall = time.perf_counter()
        self._step = int(step)

    def __call__(self, now: Now):
        eng = now.engine
        wall = time.perf_counter()
        wall_dt, steps_done = wall - self._wall, now.step - self._step
        pos, vel = now.positions_m, now.velocities_m_s
        v = vel[self.bed]
        rms = math.sqrt(float(np.mean(np.einsum("ij,ij->i", v, v)))) if v.size else 0.0
        angle = surface_angle_com(pos[self.bed], self.radii_m[self.bed]) if self.bed.any() \
            else 0.0
        row = dict(t_s=now.t_s, phase=self.phase_code,
                   kinetic_energy_j=float(eng.kinetic_energy_j()),
                   max_overlap_ratio=float(eng.max_overlap_ratio()),
                   n_contacts=int(eng.n_contacts()),
                   steps_per_s=steps_done / wall_dt if wall_dt > 0 else float("nan"),
                   rms_speed_m_s=rms, surface_angle_rad=angle)
        self.output.add_diagnostics(**row)
        self.results["max_overlap_ratio_seen"] = max(
            self.results.get("max_overlap_ratio_seen", 0.0), row["max_overlap_ratio"])
        if self.steady is not None:
            self.steady.add(now.t_s, row["kinetic_energy_j"], row["surface_angle_rad"])
        if self.bar is not None:
            self.bar.set_postfix_str(f"{row['steps_per_s']:.3g} steps/s, angle "
                                     f"{math.degrees(row['surface_angle_rad']):.1f} deg",
                                     refresh=False)
        self.start(now.step)


class SettleTest:
    """Ends the settling once the bed is at rest (``sim.fill.is_settled``).

    The bed is settled once the time exceeds ``floor_s`` (the free-fall time across the
    sphere) and its rms speed is below ``rms_speed_m_s``.

    Parameters
    ----------
    trigger : Trigger
        When to test (``[settle] check_interval_s``); the loop also tests at the last
        settling step.
    dt_s : float
        Time step [s].
    floor_s : float
        Shortest settling [s].
    rms_speed_m_s : float
        Criterion [m/s].
    tracer_rows : ndarray of int

    Attributes
    ----------
    settled : bool
        Whether the criterion was met.
    """

    def __init__(self, trigger: Trigger, dt_s: float, floor_s: float, rms_speed_m_s: float,
                 tracer_rows):
        self.trigger = trigger
        self.dt_s = dt_s
        self.floor_s = floor_s
        self.rms_speed_m_s = rms_speed_m_s
        self.tracer_rows = np.asarray(tracer_rows, np.int64)
        self.settled = False

    def __call__(self, now: Now) -> bool:
        v = now.velocities_m_s
        bed = np.ones(len(v), bool)
        bed[self.tracer_rows] = False
        self.settled = bool(is_settled(v[bed], now.step * self.dt_s, self.floor_s,
                                       self.rms_speed_m_s))
        return self.settled
