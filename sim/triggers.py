"""Triggers: when an operation of the run loop fires, as a function of the step.

The run loop (:mod:`sim.run`) holds a list of operations (the output writers, the
settling test), each with a trigger, as HOOMD-blue's ``Simulation`` holds writers with
``hoomd.trigger.Periodic``. The loop advances the engine to the next step at which any
trigger fires (:meth:`Trigger.next_after`), then calls every operation whose trigger
fires at that step. The steps depend only on the scene, so a resumed run stops at the
same steps as an uninterrupted one.

Examples
--------
>>> every_5 = Periodic(5)
>>> [s for s in range(12) if every_5(s)]
[0, 5, 10]
>>> every_5.next_after(7), Periodic(5, phase=2).next_after(7)
(10, 12)
>>> Periodic.from_interval(0.01, 2e-5).period   # 10 ms at a 20 us step
500
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

__all__ = ["Trigger", "Periodic", "interval_steps"]


def interval_steps(interval_s: float, dt_s: float) -> int:
    """A time interval as a whole number of steps (at least 1).

    Parameters
    ----------
    interval_s : float
        Interval [s].
    dt_s : float
        Time step [s].

    Returns
    -------
    int
        ``max(1, round(interval_s / dt_s))``.
    """
    return max(1, int(round(interval_s / dt_s)))


class Trigger(ABC):
    """Base of the triggers: ``trigger(step)`` says whether it fires at ``step``."""

    @abstractmethod
    def __call__(self, step: int) -> bool:
        """Whether the trigger fires at ``step``."""

    @abstractmethod
    def next_after(self, step: int) -> int:
        """The first step after ``step`` at which the trigger fires."""


@dataclass(frozen=True)
class Periodic(Trigger):
    """Fires at ``phase``, ``phase + period``, ``phase + 2 period``, ...

    Parameters
    ----------
    period : int
        Steps between firings (at least 1).
    phase : int, optional
        First step at which it fires (default 0).
    """

    period: int
    phase: int = 0

    def __post_init__(self):
        if int(self.period) < 1 or int(self.phase) < 0:
            raise ValueError(f"Periodic(period={self.period!r}, phase={self.phase!r}): expected "
                             f"period >= 1 and phase >= 0")

    @classmethod
    def from_interval(cls, interval_s: float, dt_s: float, phase: int = 0) -> "Periodic":
        """Every ``interval_s`` of simulated time [s], in whole steps of ``dt_s`` [s]."""
        return cls(interval_steps(interval_s, dt_s), phase)

    def __call__(self, step: int) -> bool:
        return step >= self.phase and (step - self.phase) % self.period == 0

    def next_after(self, step: int) -> int:
        if step < self.phase:
            return self.phase
        return self.phase + ((step - self.phase) // self.period + 1) * self.period
