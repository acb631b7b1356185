"""sim: a Numba discrete-element model of the rotating spherical tumbler.

The public names below load their module on first use, so ``import sim`` stays fast
and nothing is compiled until a kernel runs::

    from sim import load_scene, run_scene
    scene = load_scene("scene.toml")           # validated, SI units
    result = run_scene(scene, "run.h5")          # settle, rotate, write tracks

- :mod:`sim.scene`: ``Scene``, ``load_scene``, ``parse_scene``, ``default_scene``,
  ``scene_to_toml``, ``example_scene_text`` (the TOML scene, its fields and ranges)
- :mod:`sim.contact`: ``ContactLaw`` (the paper's linear spring-dashpot with tangential
  history; ``k_n``, ``gamma_n`` exact for the stated restitution and contact time)
- :mod:`sim.engine`: ``Engine``, ``InstabilityError`` (velocity Verlet, Verlet lists,
  smooth and particle-rough rotating walls)
- :mod:`sim.tumbler`: ``run_scene``, ``RunResult`` (scene to run file, checkpoints, resume)
- :mod:`sim.collision_probe`: ``probe_binary_collision``, ``run_error_estimate``
  (the two-bead probe: restitution and contact time error at a time step)
- :mod:`sim.fill`, :mod:`sim.roughwall`, :mod:`sim.observables`: bed filling, rough-wall
  particle layout, surface angle and steady-flow detection
- :mod:`sim.peers`: LIGGGHTS export and LAMMPS/LIGGGHTS dump import
"""

from tumblerlab.lazy import attach

_EXPORTS = {
    "scene": ["Scene", "load_scene", "parse_scene", "default_scene", "scene_to_toml",
              "example_scene_text"],
    "contact": ["ContactLaw"],
    "engine": ["Engine", "InstabilityError"],
    "tumbler": ["run_scene", "RunResult"],
    "collision_probe": ["probe_binary_collision", "run_error_estimate"],
    "fill": ["place_random", "measure_fill", "bed_particle_count"],
    "roughwall": ["rough_wall_centres", "check_wall"],
    "observables": ["surface_angle_com", "surface_angle_fit", "SteadyDetector"],
}

__getattr__, __dir__, __all__ = attach(__name__, _EXPORTS)
