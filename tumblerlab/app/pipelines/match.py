"""``tumbler sim --match TRACK.h5``: the scene that matches an experiment's track file.

The tumbler (radius, fill, rotation rate), the wall (kind, wall-particle size), the bed
(bead size and density) and the tracer (size, density) come from the track file's metadata;
the tracer starts where the track's first complete circulation starts (split by
:func:`compare.track_circulations`); everything else is the example scene's default. The
scene is written through the project's one TOML writer (:func:`tumblerlab.config.dumps_toml`,
via :func:`sim.scene.scene_to_dict`), each value commented with where it came from, and
parsed back (:func:`sim.scene.parse_scene`) before it is returned, so what is printed runs.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from tumblerlab.errors import TumblerError

__all__ = ["MatchedScene", "match_scene", "default_smoothing_s", "rotation_mismatch"]

#: Relative difference between the recorded omega and the rate the recording's fixed bed
#: turns at (``extra.omega_estimate_rad_s`` of an X-ray track) above which
#: ``tumbler sim --match`` warns; the difference must also exceed 3 of the estimate's errors.
OMEGA_MISMATCH_REL = 0.05


@dataclass
class MatchedScene:
    """A scene matched to a track.

    Attributes
    ----------
    text : str
        The commented scene TOML.
    scene : sim.scene.Scene
        The same, parsed.
    sources : dict
        ``"table.key"`` -> where its value came from (the comments).
    start : dict or None
        The first complete circulation's start (time [s], x, y, z [m]), or None.
    warnings : list of str
        One line each (:func:`rotation_mismatch`); ``tumbler sim --match`` prints them.
    """

    text: str
    scene: object
    sources: dict = field(default_factory=dict)
    start: dict | None = None
    warnings: list = field(default_factory=list)


def rotation_mismatch(meta, where: str) -> str | None:
    """A line when the track's omega disagrees with the rotation its recording shows.

    Parameters
    ----------
    meta : tumblerlab.trackfile.TrackMetadata
        The track's metadata; the recording's own rate is ``extra.omega_estimate_rad_s``
        (with ``extra.omega_estimate_err_rad_s``), which ``tumbler track`` writes when it
        fitted the fixed bed's rotation.
    where : str
        Names the file and track in the line.

    Returns
    -------
    str or None
        None when the file holds no estimate or the two agree within
        :data:`OMEGA_MISMATCH_REL` (or 3 errors of the estimate).
    """
    est = meta.extra.get("omega_estimate_rad_s")
    try:
        est = float(est)
    except (TypeError, ValueError):
        return None
    given = meta.omega_rad_s
    if not (math.isfinite(est) and est > 0 and math.isfinite(given) and given > 0):
        return None
    err = float(meta.extra.get("omega_estimate_err_rad_s", 0.0) or 0.0)
    diff = est - given
    if abs(diff) <= max(OMEGA_MISMATCH_REL * given, 3 * err if math.isfinite(err) else 0.0):
        return None
    rpm = 60 / (2 * math.pi)
    err_text = f" +- {err:.2g}" if math.isfinite(err) and err > 0 else ""
    return (f"{where}: recorded omega {given:.4g} rad/s ({given * rpm:.4g} rpm), but the "
            f"recording's fixed bed turns at {est:.4g}{err_text} rad/s ({est * rpm:.4g} rpm), "
            f"{100 * diff / given:+.0f} %: a bed slipping against the wall, or a wrong omega "
            f"in the geometry file; the scene uses the recorded omega")


def default_smoothing_s(track) -> float:
    """Smoothing used to find the start: 0 for a simulation, 2 sample intervals for X-ray."""
    if track.meta.source != "experiment":
        return 0.0
    rate = track.sample_rate_hz
    return 2.0 / rate if rate and math.isfinite(rate) else 0.25


def _first_start(track, smoothing_s):
    from compare import CirculationOptions, track_circulations

    res = track_circulations(track, CirculationOptions(smoothing_s=smoothing_s))
    table = res.table
    complete = table[table["status"] == "complete"]
    if not len(complete):
        return None
    r = complete.iloc[0]
    return {"time_s": float(r["start_time_s"]), "x_m": float(r["start_x_m"]),
            "y_m": float(r["start_y_m"]), "z_m": float(r["start_z_m"]),
            "index": int(r["index"]), "n_complete": int(len(complete))}


def _inside(start, radius_m, tracer_d_m):
    """The start moved towards the centre, if needed, so that the tracer fits the sphere."""
    p = [start["x_m"], start["y_m"], start["z_m"]]
    r = math.sqrt(sum(c * c for c in p))
    limit = radius_m - 0.5 * tracer_d_m - 1e-6
    if r <= limit or r == 0:
        return p, 0.0
    return [c * limit / r for c in p], r - limit


def match_scene(track_path, track_name: str | None = None, *,
                smoothing_s: float | None = None) -> MatchedScene:
    """The scene of ``tumbler sim`` that matches the track ``track_name`` of ``track_path``.

    Parameters
    ----------
    track_path : str or Path
        A track file (X-ray tracking, or any other source).
    track_name : str, optional
        The track (default: the file's first).
    smoothing_s : float, optional
        Smoothing window [s] for finding the first complete circulation (default
        :func:`default_smoothing_s`).

    Raises
    ------
    TumblerError
        A track file that cannot be read, or a value the scene does not allow (named).
    """
    from sim.fill import bed_particle_count
    from sim.scene import example_scene_text, parse_scene, scene_to_dict
    from tumblerlab.config import dumps_toml
    from tumblerlab.frame import froude_number
    from tumblerlab.trackfile import list_tracks, read_track

    path = Path(track_path)
    names = list_tracks(path)
    if not names:
        raise TumblerError(f"{path}: holds no track")
    name = track_name or names[0]
    if name not in names:
        raise TumblerError(f"{path}: no track '{name}' (it holds {', '.join(names)})")
    track = read_track(path, name)
    m = track.meta
    where = f"{path.name}, track '{name}'"
    base = parse_scene(example_scene_text(), "the example scene")
    doc = scene_to_dict(base)
    doc["tracer"] = doc.pop("tracers")[:1]
    src = {}

    def put(table, key, value, why):
        (doc[table] if table else doc)[key] = value
        src[f"{table}.{key}" if table else key] = why

    put("", "title", f"match of {path.name} ({m.source}, {m.wall_kind} wall)",
        f"the track file {path}")
    put("tumbler", "radius_m", m.tumbler_radius_m, f"{where}: tumbler_radius_m")
    put("tumbler", "fill_fraction", m.fill_fraction, f"{where}: fill_fraction")
    mismatch = rotation_mismatch(m, where)
    put("tumbler", "omega_rad_s", m.omega_rad_s,
        f"{where}: omega_rad_s ({m.omega_rpm:.4g} rpm; Froude number "
        f"{froude_number(m.omega_rad_s, m.tumbler_radius_m):.3g})"
        + ("; WARNING: the recording's fixed bed turns at "
           f"{float(m.extra['omega_estimate_rad_s']):.4g} rad/s" if mismatch else ""))
    put("wall", "kind", m.wall_kind, f"{where}: wall_kind")
    put("wall", "particle_diameter_m", m.wall_particle_diameter_m,
        f"{where}: wall_particle_diameter_m")
    put("bed", "diameter_m", m.bed_particle_diameter_m, f"{where}: bed_particle_diameter_m")
    put("bed", "density_kg_m3", m.bed_particle_density_kg_m3,
        f"{where}: bed_particle_density_kg_m3")
    tracer = doc["tracer"][0]
    tracer["name"] = "tracer0"
    tracer["diameter_m"] = m.tracer_diameter_m
    tracer["density_kg_m3"] = m.tracer_density_kg_m3
    src["tracer.diameter_m"] = f"{where}: tracer_diameter_m"
    src["tracer.density_kg_m3"] = f"{where}: tracer_density_kg_m3"
    doc["time"]["time_step_s"] = 0.0
    src["time.time_step_s"] = "the default: 0 selects collision_time_s / 50"
    duration = track.duration_s
    if duration and math.isfinite(duration) and duration > 0:
        put("time", "duration_s", float(duration), f"{where}: the track's length")
    s = default_smoothing_s(track) if smoothing_s is None else float(smoothing_s)
    start = _first_start(track, s)
    if start is not None:
        pos, moved = _inside(start, m.tumbler_radius_m, m.tracer_diameter_m)
        tracer["start_position_m"] = pos
        why = (f"{where}: start of its first complete circulation (circulation "
               f"{start['index']}, t = {start['time_s']:.4g} s; smoothing {s:g} s)")
        if moved:
            why += f", moved {moved * 1e3:.2g} mm towards the centre to fit the sphere"
        src["tracer.start_position_m"] = why
    else:
        tracer.pop("start_position_m", None)
        src["tracer.start_position_m"] = (f"{where}: no complete circulation found "
                                          f"(smoothing {s:g} s), so the tracer starts at "
                                          f"random in the bed")
    n_bed = bed_particle_count(m.tumbler_radius_m, m.fill_fraction, m.bed_particle_diameter_m,
                               base.bed.diameter_spread, base.bed.packing_fraction,
                               math.pi / 6 * m.tracer_diameter_m ** 3)
    header = (f"tumblerlab scene matching {path} (track '{name}'), written by "
              f"tumbler sim --match.\nValues marked 'from' come from the track file; every "
              f"other value is the example scene's default (tumbler sim --example).\n"
              f"About {n_bed:,} bed particles at this size (sim.fill.bed_particle_count, "
              f"packing {base.bed.packing_fraction:g}).\n"
              f"Run it with:  tumbler sim THIS.toml -o RUN.h5")
    plain = dumps_toml(doc, "the matched scene", header=header)
    text = _comment(plain, src)
    if start is None:
        text += ("# start_position_m: no complete circulation in the track "
                 "(the tracer starts at random)\n")
    scene = parse_scene(text, f"the scene matched to {path}")
    return MatchedScene(text, scene, src, start, [mismatch] if mismatch else [])


def _comment(text: str, sources: dict) -> str:
    """Append ``# from ...`` to each line that sets a key of ``sources``."""
    out, table = [], ""
    for line in text.splitlines():
        head = re.match(r"^\s*\[\[?([^\]]+)\]\]?\s*$", line)
        if head:
            table = head.group(1).strip()
        else:
            kv = re.match(r"^([A-Za-z0-9_]+)\s*=", line)
            if kv:
                key = f"{table}.{kv.group(1)}" if table else kv.group(1)
                if key in sources:
                    why = sources[key]
                    line = f"{line}   # {why if why.startswith('the default') else 'from ' + why}"
        out.append(line)
    return "\n".join(out) + "\n"
