"""The tumbler run: scene -> particles -> settle -> rotate -> output, resumable.

:func:`run_scene` is the entry point; the work is split in two modules:

- :mod:`sim.build`: the scene turned into particles, contact law, walls and metadata
  (functions of the scene and the seed; re-exported here);
- :mod:`sim.run`: the loop (:class:`sim.run.Run`) over the engine, whose outputs are
  triggered writers (:mod:`sim.writers`, :mod:`sim.triggers`), with the loop state in a
  versioned :class:`sim.state.RunState` that goes into the checkpoint
  (:mod:`sim.checkpoint`). See :mod:`sim.run` for the loop order.

The output is locked while the run writes it (``RUN.h5.lock``,
:class:`tumblerlab.outputs.OutputLock`): a second run writing the same file is refused.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from tumblerlab.errors import TumblerError
from tumblerlab.outputs import OutputLock

from .build import (InitialBed, engine_api, initial_bed, make_contact_law, make_walls,
                    place_tracers, track_metadata, wall_centres)
from .run import CHUNK_PARTICLE_STEPS, Run, RunResult
from .scene import Scene

__all__ = [
    "run_scene",
    "RunResult",
    # building, re-exported from sim.build
    "engine_api",
    "InitialBed",
    "initial_bed",
    "make_contact_law",
    "make_walls",
    "wall_centres",
    "track_metadata",
    "place_tracers",
    "CHUNK_PARTICLE_STEPS",
]


def run_scene(scene: Scene | str | Path, output_path, *, duration_s=None, threads=None,
              resume=False, progress=True, api=None, stop_after_wall_s=None,
              on_warning=None, continue_from=None) -> RunResult:
    """Run a scene, writing ``output_path`` (and ``output_path.checkpoint``).

    Parameters
    ----------
    scene : Scene, or path of a scene file
        Not modified (``duration_s`` applies to a copy).
    output_path : str or Path
        The run's HDF5 output (see :mod:`sim.output`). Locked while the run writes it
        (``output_path.lock``); an existing file is replaced only once the bed is built.
    duration_s : float, optional
        Simulated rotation time [s]; overrides ``[time] duration_s``.
    threads : int, optional
        Engine threads (default: the engine's).
    resume : bool
        Continue from ``output_path.checkpoint``; the scene must be the one
        the run started with (its duration may differ).
    progress : bool
        Show a tqdm progress bar of simulated time, steps/s and ETA.
    api : namespace, optional
        Engine classes (``Engine``, ``ContactLaw``, ``SphereWall``,
        ``ParticleWall``); default :func:`engine_api`.
    stop_after_wall_s : float, optional
        Behave as if interrupted after this much wall time (tests).
    on_warning : callable, optional
        Called with each warning (a result that may not serve: the bed did not settle,
        no tracer) as it arises; all are also in ``RunResult.warnings``.
    continue_from : str or Path, optional
        A checkpoint of this scene's run (any copy of it): write ``output_path`` as the
        run's next part, from the checkpoint's step on (:meth:`sim.run.Run.continue_from`).

    Returns
    -------
    RunResult

    Raises
    ------
    tumblerlab.outputs.OutputLockedError
        Another live process writes ``output_path``.
    tumblerlab.outputs.OutputWriteError
        A write failed (disk full): the message names the last good checkpoint.
    sim.engine.InstabilityError
        The engine became unstable: the message gives the remedy in the scene's keys.
    TumblerError
        Any other problem with the scene, the checkpoint or the options.
    """
    if not isinstance(scene, Scene):
        from .scene import load_scene

        scene = load_scene(Path(scene))
    if duration_s is not None:
        if not (duration_s > 0 and math.isfinite(duration_s)):
            raise TumblerError(f"--duration {duration_s!r}: expected a positive number of "
                               f"seconds")
        scene = dataclasses.replace(
            scene, time=dataclasses.replace(scene.time, duration_s=float(duration_s)))
    api = api or engine_api()
    output_path = Path(output_path)
    with OutputLock(output_path) as lock:
        run = Run(scene, output_path, threads, progress, api, stop_after_wall_s,
                  on_warning=on_warning, took_over=lock.took_over)
        if continue_from is not None:
            return run.continue_from(continue_from)
        return run.resume() if resume else run.start()
