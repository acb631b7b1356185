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
}

__getattr__, __dir__, __all__ = attach(__name__, _EXPORTS)
