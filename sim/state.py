"""The run loop's own state: what a checkpoint holds besides the engine.

:class:`RunState` is everything :mod:`sim.run` needs to continue a run exactly where a
checkpoint left it, and nothing else: the phase, the step reached in it, the particle
table of the run, the bed particles whose paths are written, the steady-flow detector,
the output counts committed with the checkpoint, and the results summary so far. It is
versioned (:data:`STATE_VERSION`): a checkpoint of another version is refused rather
than read by guesswork.

In a checkpoint file (:mod:`sim.checkpoint`) the arrays are datasets of the ``/run``
group and the other fields one JSON document (``/run/fields``), with the version in the
group's ``state_version`` attribute. Floats round-trip exactly (JSON ``repr``, float64
datasets).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

import numpy as np

from tumblerlab.errors import TumblerError

__all__ = ["STATE_VERSION", "RunState"]

#: Version of :class:`RunState`'s layout; raise it whenever a field is added, removed,
#: renamed or changes meaning.
STATE_VERSION = 1

_ARRAYS = {"radii_m": np.float64, "densities_kg_m3": np.float64, "tracer_rows": np.int64,
           "bed_track_ids": np.int64}


@dataclass
class RunState:
    """The state of the run loop between two engine calls.

    Attributes
    ----------
    scene_key : str
        The scene as TOML without the keys a resume may change (duration, checkpoint
        interval, title); a resume with another key is refused.
    phase : {"settle", "rotate"}
        Settling with the wall at rest, or rotating.
    step : int
        Steps done in the current phase (the rotating engine starts at step 0, t = 0).
    settle_steps : int
        Steps the settling took (set when it ends; 0 before).
    settled : bool
        Whether the settling criterion was met (False if it stopped at
        ``[settle] max_duration_s``).
    radii_m, densities_kg_m3 : ndarray of shape (N,)
        The particles of the current engine [m], [kg/m^3] (rows of ``/sim/particles``
        once rotating).
    tracer_rows : ndarray of int64, shape (T,)
        Rows of the tracers, in scene order.
    bed_track_ids : ndarray of int64, shape (B,)
        Rows of the bed particles whose paths are written (rotation only; empty before).
    steady : dict or None
        :meth:`sim.observables.SteadyDetector.state` (rotation only).
    counts : dict
        Output rows committed with this state (:meth:`sim.output.RunOutput.counts`).
    results : dict
        The results summary so far (stored in ``/sim`` of the output).
    threads : int or None
        Engine threads of the run that wrote the state.
    """

    scene_key: str
    phase: str
    step: int
    settle_steps: int
    settled: bool
    radii_m: np.ndarray
    densities_kg_m3: np.ndarray
    tracer_rows: np.ndarray
    bed_track_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    steady: dict | None = None
    counts: dict = field(default_factory=dict)
    results: dict = field(default_factory=dict)
    threads: int | None = None

    def write(self, group) -> None:
        """Write the state into an (empty) h5py group.

        Parameters
        ----------
        group : h5py.Group
        """
        group.attrs["state_version"] = STATE_VERSION
        for name, dtype in _ARRAYS.items():
            group.create_dataset(name, data=np.asarray(getattr(self, name), dtype=dtype))
        rest = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name not in _ARRAYS}
        # a dataset, not an attribute: attributes are limited to 64 kB
        group.create_dataset("fields", data=json.dumps(rest))

    @classmethod
    def read(cls, group, where) -> "RunState":
        """Read a state written by :meth:`write`.

        Parameters
        ----------
        group : h5py.Group
        where : str
            The file, for messages.

        Raises
        ------
        TumblerError
            If the state is of another :data:`STATE_VERSION` or incomplete.
        """
        version = int(group.attrs.get("state_version", -1))
        if version != STATE_VERSION:
            raise TumblerError(f"{where}: run state version {version}, this tumblerlab reads "
                               f"version {STATE_VERSION}; the run cannot be resumed: remove "
                               f"the checkpoint and run again without --resume")
        raw = group["fields"][()]
        values = json.loads(raw.decode() if isinstance(raw, bytes) else raw)
        for name, dtype in _ARRAYS.items():
            values[name] = np.asarray(group[name][()], dtype=dtype)
        names = {f.name for f in dataclasses.fields(cls)}
        if set(values) != names:
            raise TumblerError(f"{where}: run state with fields {sorted(set(values) ^ names)} "
                               f"missing or unknown; remove the checkpoint and run again "
                               f"without --resume")
        return cls(**values)
