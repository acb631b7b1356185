"""Which circulations count: one selection of starts by position, in metres.

A circulation's *start* (docs/compare.md) has a folded axial position ``|x|``, a distance
from the wall ``R - |r|`` and a depth below the flat surface at the fill level. The
report's range options, the validation study's near-wall statistics and the single-tracer
analyses all select circulations by these three, through :class:`StartSelection`. The
layers of the slip measure (:mod:`compare.slip`) use the same distance from the wall,
:func:`wall_distance_m`.

Tracers: a tracer larger than the beds touches the wall with its centre further from it,
by its extra radius ``(d_tracer - d_bed) / 2``; :attr:`StartSelection.tracer_extra_radius_m`
widens the wall-distance band by that much for tracer circulations, so that the band holds
the same contact layer for tracers as for beds. Tracers are the tracks whose names begin
with ``tracer`` (:func:`is_tracer_track`; ``sim`` names its tracers ``tracer0``,
``tracer1``, ..., ``tumbler track`` writes ``tracer``).

All lengths in m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from tumblerlab.errors import TumblerError

__all__ = ["StartSelection", "is_tracer_track", "tracer_rows", "wall_distance_m"]

#: Column of each selected quantity in a circulation table.
_COLUMNS = {"abs_x_range_m": "start_abs_x_m", "wall_distance_range_m": "start_wall_distance_m",
            "depth_range_m": "start_depth_m"}


def wall_distance_m(x, y, z, radius_m: float) -> np.ndarray:
    """Distance [m] from the spherical wall, ``R - |r|``, of points ``(x, y, z)`` [m]."""
    x, y, z = (np.asarray(v, float) for v in (x, y, z))
    return radius_m - np.sqrt(x * x + (y * y + z * z))


def is_tracer_track(name) -> bool:
    """Whether a track name is a tracer's (it begins with ``tracer``)."""
    return str(name).startswith("tracer")


def tracer_rows(circ: pd.DataFrame) -> np.ndarray:
    """Boolean mask of the rows of ``circ`` (column ``track``) made by tracers."""
    return circ["track"].map(is_tracer_track).to_numpy(bool)


def _check_range(name, value):
    if value is None:
        return None
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise TumblerError(f"start selection: '{name}' must be two numbers [m], low and "
                           f"high; got {value!r}") from None
    if math.isnan(lo) or math.isnan(hi) or lo > hi:
        raise TumblerError(f"start selection: '{name}' must have low <= high [m]; "
                           f"got {value!r}")
    return (lo, hi)


@dataclass(frozen=True)
class StartSelection:
    """Circulations whose start lies in given ranges of position (inclusive, in metres).

    Parameters
    ----------
    abs_x_range_m : (float, float), optional
        Range [m] of the start's folded axial position ``|x|`` (the paper's Fig. 8:
        ``(0.025, 0.035)``, starts around ``x = -0.03 m``).
    wall_distance_range_m : (float, float), optional
        Range [m] of the start's distance from the wall ``R - |r|``.
    depth_range_m : (float, float), optional
        Range [m] of the start's depth below the flat surface at the fill level.
    tracer_extra_radius_m : float
        Added to the upper end of ``wall_distance_range_m`` for tracer circulations
        (:func:`is_tracer_track`): a tracer's extra radius over the beds',
        ``(d_tracer - d_bed) / 2`` [m], so that the band holds the same contact layer.

    A range left out (None) selects every start. Build the usual near-wall band from a
    count of bed diameters with :meth:`near_wall`.

    Examples
    --------
    >>> import pandas as pd
    >>> circ = pd.DataFrame({"track": ["bed1", "bed2", "tracer0"],
    ...                      "start_abs_x_m": [0.03, 0.03, 0.03],
    ...                      "start_wall_distance_m": [0.004, 0.008, 0.0065]})
    >>> sel = StartSelection.near_wall(1.5, 0.004, abs_x_range_m=(0.025, 0.035),
    ...                                tracer_diameter_m=0.006)
    >>> sel.wall_distance_range_m, sel.tracer_extra_radius_m
    ((0.0, 0.006), 0.001)
    >>> list(sel.select(circ)["track"])
    ['bed1', 'tracer0']
    """

    abs_x_range_m: tuple | None = None
    wall_distance_range_m: tuple | None = None
    depth_range_m: tuple | None = None
    tracer_extra_radius_m: float = 0.0

    def __post_init__(self):
        for name in _COLUMNS:
            object.__setattr__(self, name, _check_range(name, getattr(self, name)))
        extra = float(self.tracer_extra_radius_m)
        if not (math.isfinite(extra) and extra >= 0):
            raise TumblerError("start selection: 'tracer_extra_radius_m' must be >= 0 [m]; "
                               f"got {self.tracer_extra_radius_m!r}")
        object.__setattr__(self, "tracer_extra_radius_m", extra)

    @classmethod
    def near_wall(cls, wall_layers: float, bed_diameter_m: float, *, abs_x_range_m=None,
                  depth_range_m=None, tracer_diameter_m=None) -> StartSelection:
        """Starts within ``wall_layers`` bed diameters of the wall (and in the other ranges).

        Parameters
        ----------
        wall_layers : float
            Largest distance from the wall, in bed diameters (1.5: the layer touching
            the wall).
        bed_diameter_m : float
            Bed diameter ``d`` [m].
        abs_x_range_m, depth_range_m : (float, float), optional
            As in :class:`StartSelection`.
        tracer_diameter_m : float, optional
            Tracer diameter [m]; the band is wider by ``(d_tracer - d) / 2`` for tracers.
        """
        if not (wall_layers > 0 and bed_diameter_m > 0):
            raise TumblerError("start selection: wall_layers and bed_diameter_m must be > 0; "
                               f"got {wall_layers!r}, {bed_diameter_m!r}")
        extra = 0.5 * ((tracer_diameter_m or bed_diameter_m) - bed_diameter_m)
        return cls(abs_x_range_m=abs_x_range_m, depth_range_m=depth_range_m,
                   wall_distance_range_m=(0.0, wall_layers * bed_diameter_m),
                   tracer_extra_radius_m=max(extra, 0.0))

    def mask(self, circ: pd.DataFrame) -> np.ndarray:
        """Boolean mask of the rows of ``circ`` whose start lies in every range given.

        ``circ`` needs the columns of the ranges given (``start_abs_x_m``,
        ``start_wall_distance_m``, ``start_depth_m``) and, with a tracer extra radius,
        ``track``.
        """
        keep = np.ones(len(circ), bool)
        for name, col in _COLUMNS.items():
            r = getattr(self, name)
            if r is None:
                continue
            if col not in circ:
                raise TumblerError(f"start selection: the circulation table has no column "
                                   f"'{col}' (needed by '{name}')")
            v = circ[col].to_numpy(float)
            hi = r[1]
            if name == "wall_distance_range_m" and self.tracer_extra_radius_m:
                hi = r[1] + np.where(tracer_rows(circ), self.tracer_extra_radius_m, 0.0)
            keep &= (v >= r[0]) & (v <= hi)
        return keep

    def select(self, circ: pd.DataFrame) -> pd.DataFrame:
        """The rows of ``circ`` whose start lies in every range given."""
        return circ[self.mask(circ)]

    def describe(self) -> str:
        """The selection in words, in cm (e.g. for a report's caption)."""
        parts = []
        for name, what in (("abs_x_range_m", "|x|"), ("depth_range_m", "depth"),
                           ("wall_distance_range_m", "distance from the wall")):
            r = getattr(self, name)
            if r is not None:
                parts.append(f"{r[0] * 1e2:g} cm <= start {what} <= {r[1] * 1e2:g} cm")
        return ("complete circulations with " + " and ".join(parts)) if parts \
            else "all complete circulations"
