"""compare: circulations, drift and displacement statistics, and reports from track files.

The public names below are importable from ``compare`` directly; they load their module
on first use, so that ``import compare`` (and ``tumbler --help``) stays fast.

- :mod:`compare.kinematic`: ``kinematic_track``, ``kinematic_metadata`` (synthetic truth)
- :mod:`compare.circulations`: ``CirculationOptions``, ``track_circulations``,
  ``split_circulations``, ``classify_fixed_bed``
- :mod:`compare.tracks`: ``load_circulations``, ``CaseData``, ``case_label``
- :mod:`compare.stats`: ``bootstrap_ci``, ``describe_sample``, ``two_sample``,
  ``case_statistics``, ``pair_cases``, ``compare_pairs``, ``fold_check``
- :mod:`compare.meanfield`: ``VelocityField``, ``field_from_tracks``, ``mean_circulation``,
  ``empty_field``, ``accumulate_field``, ``track_velocities`` (the paper's mean trajectories)
- :mod:`compare.slip`: ``wall_slip`` (the fixed bed's rotation at the wall)
- :mod:`compare.report`: ``ReportOptions``, ``build_report``
- :mod:`compare.selection`: ``StartSelection`` (which starts count), ``wall_distance_m``,
  ``is_tracer_track``, ``tracer_rows``
- :mod:`compare.nearwall`: ``near_wall_statistics``, ``near_wall_differences``,
  ``statistics_by_start_x``, ``statistics_by_start_depth`` (the validation's near-wall tables)
- :mod:`compare.surface`: ``surface_profile``, ``block_means``, ``angle_of_repose``,
  ``layer_topography``, ``layer_thickness_summary``
- :mod:`compare.power`: ``serial_correlation``, ``single_tracer_power``, ``separation_counts``
- :mod:`compare.tracers`: ``tracer_depths``, ``tracer_experiment``
- :mod:`compare.meanpaths`: ``block_fields``, ``mean_trajectories``,
  ``mean_trajectory_differences``, ``MEAN_FIELD``
- :mod:`compare.validation_figures`, :mod:`compare.validation_summary`: their figures and
  Markdown
"""

from tumblerlab.lazy import attach

_EXPORTS = {
    "kinematic": ["kinematic_track", "kinematic_metadata", "KinematicTrack"],
    "circulations": ["CirculationOptions", "CirculationResult", "track_circulations",
                     "split_circulations", "classify_fixed_bed"],
    "tracks": ["load_circulations", "CaseData", "case_label", "CASE_FIELDS"],
    "stats": ["bootstrap_ci", "describe_sample", "two_sample", "case_statistics",
              "pair_cases", "compare_pairs", "fold_check"],
    "meanfield": ["VelocityField", "field_from_tracks", "mean_circulation", "empty_field",
                  "accumulate_field", "track_velocities"],
    "slip": ["wall_slip", "WALL_LAYERS_D"],
    "report": ["ReportOptions", "build_report"],
    "selection": ["StartSelection", "wall_distance_m", "is_tracer_track", "tracer_rows"],
    "nearwall": ["near_wall_statistics", "near_wall_differences", "statistics_by_start_x",
                 "statistics_by_start_depth"],
    "surface": ["surface_profile", "block_means", "angle_of_repose", "layer_topography",
                "layer_thickness_summary"],
    "power": ["serial_correlation", "single_tracer_power", "separation_counts", "MIN_POOL"],
    "tracers": ["tracer_depths", "tracer_experiment"],
    "meanpaths": ["block_fields", "mean_trajectories", "mean_trajectory_differences",
                  "MEAN_FIELD"],
    "validation_figures": ["make_figures", "separation_figure"],
    "validation_summary": ["summary_markdown"],
}

__getattr__, __dir__, __all__ = attach(__name__, _EXPORTS)
