"""Case metadata for imported runs, from a small TOML file.

The file holds the :class:`~tumblerlab.trackfile.TrackMetadata` fields in SI
units, e.g.::

    source = "simulation"
    wall_kind = "rough"
    wall_particle_diameter_m = 0.004
    tumbler_radius_m = 0.07
    fill_fraction = 0.30
    omega_rad_s = 1.5708
    bed_particle_diameter_m = 0.004
    bed_particle_density_kg_m3 = 1308.0
    tracer_diameter_m = 0.004
    tracer_density_kg_m3 = 1308.0
    label = "LIGGGHTS, 4 mm rough"
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

from tumblerlab.errors import ConfigError
from tumblerlab.trackfile import TrackMetadata

__all__ = ["load_metadata"]

_FIELDS = {f.name for f in dataclasses.fields(TrackMetadata)} - {"extra", "config_text",
                                                                 "created_utc"}


def load_metadata(path, producer: str) -> TrackMetadata:
    """Read and validate a case-metadata TOML file; the file's text becomes config_text."""
    path = Path(path)
    try:
        text = path.read_text()
        data = tomllib.loads(text)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such metadata file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    unknown = sorted(set(data) - _FIELDS - {"extra"})
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {unknown}; allowed: {sorted(_FIELDS)}")
    extra = data.pop("extra", {})
    data.setdefault("producer", producer)
    try:
        meta = TrackMetadata(**data, config_text=text, extra=extra)
    except TypeError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    try:
        return meta.validate(str(path))
    except Exception as exc:
        raise ConfigError(str(exc)) from None
