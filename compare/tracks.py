"""Cases from track files: read tracks, split them, group the circulations by case.

A *case* is one experimental or simulated condition, identified by the metadata that
define it (:data:`CASE_FIELDS`): source, wall kind and roughness, tumbler radius, fill,
rotation rate and particle sizes. Tracks with equal case fields belong together whatever
file they are in (a DEM run tagging many particles, or several X-ray recordings).
Tracks are read only through :mod:`tumblerlab.trackfile`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from tumblerlab.errors import TumblerError
from tumblerlab.trackfile import TrackMetadata, iter_tracks, list_tracks

from .circulations import (CIRCULATION_COLUMNS, STATUSES, CirculationOptions,
                           track_circulations)

__all__ = ["CASE_FIELDS", "METADATA_COLUMNS", "case_key", "case_tracer_diameter_m",
           "case_label", "CaseData",
           "load_circulations", "metadata_columns", "expand_paths", "alternative_tracks"]

#: Metadata fields whose values define a case.
CASE_FIELDS = ("source", "wall_kind", "wall_particle_diameter_m", "tumbler_radius_m",
               "fill_fraction", "omega_rad_s", "bed_particle_diameter_m", "tracer_diameter_m")


#: Case metadata columns of a circulation table (see :func:`metadata_columns`).
METADATA_COLUMNS = CASE_FIELDS + ("omega_rpm", "bed_particle_density_kg_m3",
                                  "tracer_density_kg_m3", "label")


#: A tracked particle within this relative size of the mean bed diameter is a bed
#: particle: a simulation that tags its polydisperse bed (0.95 d to 1.05 d) forms one case.
BED_SIZE_TOLERANCE = 0.1


def case_key(meta: TrackMetadata) -> tuple:
    """Hashable key of a case; floats rounded to 6 significant digits.

    A tracked particle whose diameter lies within :data:`BED_SIZE_TOLERANCE` of the
    bed's mean diameter counts as a bed particle (key: the bed diameter), so the tagged
    particles of a polydisperse bed form one case, not one case each.
    """
    out = []
    for name in CASE_FIELDS:
        v = case_tracer_diameter_m(meta) if name == "tracer_diameter_m" else getattr(meta, name)
        out.append(float(f"{v:.6g}") if isinstance(v, float) else v)
    return tuple(out)


def case_tracer_diameter_m(meta: TrackMetadata) -> float:
    """The tracked particle's diameter as a case sees it [m]: the bed's mean diameter for
    a bed particle (within :data:`BED_SIZE_TOLERANCE` of it), else its own."""
    d = meta.tracer_diameter_m
    if abs(d / meta.bed_particle_diameter_m - 1) <= BED_SIZE_TOLERANCE:
        return meta.bed_particle_diameter_m
    return d


def case_label(meta: TrackMetadata) -> str:
    """Human label: the metadata's ``label``, else source, wall, fill and rate."""
    if meta.label:
        return meta.label
    wall = "smooth" if meta.wall_kind == "smooth" else \
        f"rough {meta.wall_particle_diameter_m * 1e3:g} mm"
    return (f"{meta.source}, {wall}, fill {meta.fill_fraction:.0%}, "
            f"{meta.omega_rpm:.3g} rpm")


def metadata_columns(meta: TrackMetadata) -> dict:
    """Case metadata as table columns (SI, plus ``omega_rpm`` for reading)."""
    cols = {name: getattr(meta, name) for name in METADATA_COLUMNS[:-1]}
    cols["label"] = case_label(meta)
    return cols


@dataclass
class CaseData:
    """Everything read for the comparison.

    Attributes
    ----------
    circulations : pandas.DataFrame
        One row per circulation of every track: ``file``, ``track``, ``case``
        (the case label), case metadata columns, then the circulation columns of
        :data:`compare.circulations.CIRCULATION_COLUMNS`.
    metadata : dict
        Case label -> :class:`TrackMetadata` of its first track.
    segments : dict
        Case label -> list of ``(t [s], positions [m] (K, 3), start_x_m)`` of sample
        complete circulations (for trajectory figures).
    tracks : pandas.DataFrame
        One row per track: file, track, case, samples, duration, rate, fixed-bed share,
        counts by status, and ``skipped`` (why a track was not analysed, else "").
    warnings : list of str
        Tracks that look wrong (no circulation in a long track, an implausible fixed-bed
        share), one line each.
    examples : dict
        Case label -> ``(track name, CirculationResult)`` of its first track with a
        complete circulation (for the classification figure).
    """

    circulations: pd.DataFrame
    metadata: dict
    segments: dict = field(default_factory=dict)
    tracks: pd.DataFrame = field(default_factory=pd.DataFrame)
    warnings: list = field(default_factory=list)
    examples: dict = field(default_factory=dict)

    @property
    def complete(self) -> pd.DataFrame:
        """Only the complete circulations (those that enter the statistics)."""
        return self.circulations[self.circulations["status"] == "complete"]


def expand_paths(paths):
    """Track files from paths and directories (``*.h5``); raise if none."""
    out = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            found = sorted(p.glob("*.h5"))
            if not found:
                raise TumblerError(f"{p}: directory holds no .h5 track files")
            out.extend(found)
        else:
            out.append(p)
    if not out:
        raise TumblerError("no track files given")
    return out


def load_circulations(paths, options: CirculationOptions | None = None, *,
                      experiment_options: CirculationOptions | None = None,
                      segments_per_case: int = 0, segment_abs_x_range_m=(0.025, 0.035),
                      include_alternatives: bool = False, rng=None,
                      progress: bool = False) -> CaseData:
    """Read track files, split every track into circulations and group them by case.

    Parameters
    ----------
    paths : sequence of str or Path
        Track files (or directories of ``*.h5``).
    options : CirculationOptions, optional
        How to split every track.
    experiment_options : CirculationOptions, optional
        How to split tracks whose source is "experiment" (X-ray: noisy, usually with
        smoothing); default ``options``.
    segments_per_case : int
        How many complete circulations per case to keep as trajectory segments, chosen at
        random (with ``rng``) among those starting at ``|x|`` within
        ``segment_abs_x_range_m``, then the nearest to it. With ``segments_per_case > 0``
        the first track of each case with a complete circulation is kept whole too
        (:attr:`CaseData.examples`).
    segment_abs_x_range_m : (float, float)
        Range [m] of ``|start x|`` for trajectory segments (the paper's Fig. 8 uses
        2.5-3.5 cm).
    include_alternatives : bool
        Also analyse *alternative* tracks (see :func:`alternative_tracks`), which are
        otherwise listed in ``tracks`` as skipped, not pooled with the track they
        duplicate.
    rng : numpy.random.Generator or int, optional
    progress : bool
        Show a tqdm progress bar over tracks.

    Returns
    -------
    CaseData
    """
    rng = np.random.default_rng(rng)
    files = expand_paths(paths)
    tables, metas, track_rows, warnings = [], {}, [], []
    candidates: dict[int, list] = {}
    examples: dict = {}
    case_numbers: dict = {}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(desc="tracks", unit="track")
    for path in files:
        alternatives = alternative_tracks(list_tracks(path)) if not include_alternatives \
            else {}
        for track in iter_tracks(path):
            if track.name in alternatives:
                track_rows.append({"file": str(path), "track": track.name, "case": None,
                                   "samples": len(track.data),
                                   "skipped": f"alternative of '{alternatives[track.name]}'"})
                continue
            where = f"{path}: track '{track.name}'"
            use = experiment_options if (experiment_options is not None and
                                         track.meta.source == "experiment") else options
            res = track_circulations(track, use, where)
            # cases are numbered in order of appearance; labels are chosen at the end
            label = case_numbers.setdefault(case_key(track.meta), len(case_numbers))
            metas.setdefault(label, track.meta)
            table = res.table
            counts = table["status"].value_counts()
            track_rows.append({
                "file": str(path), "track": track.name, "case": label,
                "samples": len(track.data), "duration_s": track.duration_s,
                "sample_rate_hz": track.sample_rate_hz,
                "fixed_bed_fraction": float(np.mean(res.is_bed)) if res.is_bed.size else np.nan,
                "bed_tolerance_m_s": res.bed_tolerance_m_s,
                **{f"n_{s}": int(counts.get(s, 0)) for s in
                   STATUSES},
            })
            warning = _track_warning(track, res, where)
            if warning:
                warnings.append(warning)
            if len(table):
                front = pd.DataFrame({"file": str(path), "track": track.name, "case": label,
                                      **metadata_columns(track.meta)}, index=table.index)
                tables.append(pd.concat([front, table], axis=1))
            if segments_per_case > 0:
                _collect_segments(res, label, candidates, segment_abs_x_range_m,
                                  segments_per_case)
                if label not in examples and np.any(table["status"].to_numpy() == "complete"):
                    examples[label] = (track.name, res)
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    names = _unique_labels(metas)
    if tables:
        circ = pd.concat(tables, ignore_index=True)
        circ["case"] = circ["case"].map(names)
        circ["label"] = circ["case"]
    else:
        circ = pd.DataFrame(columns=["file", "track", "case", *METADATA_COLUMNS,
                                     *CIRCULATION_COLUMNS])
    track_table = pd.DataFrame(track_rows)
    if len(track_table):
        track_table["case"] = track_table["case"].map(names)
        if "skipped" not in track_table:
            track_table["skipped"] = ""
        track_table["skipped"] = track_table["skipped"].fillna("")
    segments = {}
    lo, hi = segment_abs_x_range_m
    for label, items in candidates.items():
        # at random among starts in the range, then the nearest to it
        in_range = [s for s in items if s[3]]
        pick = rng.choice(len(in_range), size=min(segments_per_case, len(in_range)),
                          replace=False)
        chosen = [in_range[i] for i in sorted(pick)]
        outside = sorted((s for s in items if not s[3]),
                         key=lambda s: max(lo - abs(s[2]), abs(s[2]) - hi))
        chosen += outside[:segments_per_case - len(chosen)]
        segments[names[label]] = [s[:3] for s in chosen]
    return CaseData(circ, {names[k]: m for k, m in metas.items()}, segments, track_table,
                    warnings, {names[k]: v for k, v in examples.items()})


def _unique_labels(metas: dict) -> dict:
    """Case key -> label: the metadata's labels, made distinct where cases share one.

    Scene variants often share a label (a DEM run labels its output after the scene's
    title); such cases get the generated description appended, e.g.
    ``"standard case [simulation, smooth, fill 30%, 10 rpm]"``, then the tracer
    diameter and radius, then a number, until every label is distinct.
    """
    def generated(meta, detail):
        text = case_label(dataclasses.replace(meta, label=""))
        if detail >= 1:
            if abs(meta.tracer_diameter_m / meta.bed_particle_diameter_m - 1) \
                    <= BED_SIZE_TOLERANCE:
                text += ", bed particles"
            else:
                text += f", tracer {meta.tracer_diameter_m * 1e3:.3g} mm"
        if detail >= 2:
            text += f", R = {meta.tumbler_radius_m:g} m"
        return text

    names = {k: case_label(m) for k, m in metas.items()}
    for detail in range(3):
        clash = _clashing(names)
        if not clash:
            return names
        for k in clash:
            base = metas[k].label
            names[k] = f"{base} [{generated(metas[k], detail)}]" if base \
                else generated(metas[k], detail)
    for i, k in enumerate(sorted(_clashing(names), key=str)):
        names[k] = f"{names[k]} #{i + 1}"
    return names


def _clashing(names: dict) -> list:
    seen: dict = {}
    for k, label in names.items():
        seen.setdefault(label, []).append(k)
    return [k for ks in seen.values() if len(ks) > 1 for k in ks]


def alternative_tracks(names) -> dict:
    """Tracks that are another estimate of a track in the same file: name -> base name.

    A track named ``<base>.<suffix>`` is an alternative of ``<base>`` when ``<base>`` is
    in the file too (``tumbler track`` writes ``tracer.size_depth``, the depth from size
    alone, beside the final ``tracer``). Pooling both would count every circulation twice.
    """
    present = set(names)
    out = {}
    for name in names:
        base = name.rsplit(".", 1)[0] if "." in name else None
        if base and base in present:
            out[name] = base
    return out


def _track_warning(track, res, where):
    """One line if a track's split looks wrong, else ''."""
    turn_s = 2 * np.pi / track.meta.omega_rad_s
    n_complete = int(np.sum(res.table["status"].to_numpy() == "complete"))
    share = float(np.mean(res.is_bed)) if res.is_bed.size else float("nan")
    hint = ("noisy data needs --smoothing-s; else check omega_rad_s and the bed "
            f"tolerance ({res.bed_tolerance_m_s:.3g} m/s)")
    if track.duration_s > 3 * turn_s and n_complete == 0:
        return (f"{where}: no complete circulation in {track.duration_s:.3g} s "
                f"(fixed-bed share {share:.0%}); {hint}")
    if track.duration_s > turn_s and not 0.3 <= share <= 0.97:
        return f"{where}: implausible fixed-bed share {share:.0%}; {hint}"
    return ""


def _collect_segments(res, label, candidates, x_range, per_case, cap_factor=20):
    """Keep candidate trajectory segments (bounded number per case)."""
    pool = candidates.setdefault(label, [])
    cap = max(per_case * cap_factor, per_case)
    lo, hi = x_range
    for i in np.flatnonzero(res.table["status"].to_numpy() == "complete"):
        if len(pool) >= cap:
            break
        t, p = res.segment(int(i))
        x0 = float(res.table["start_x_m"].iat[i])
        pool.append((t, p, x0, lo <= abs(x0) <= hi))
