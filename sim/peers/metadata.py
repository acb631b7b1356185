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
from pathlib import Path

from tumblerlab.config import (check_table, choice, dumps_toml, number, read_toml, text)
from tumblerlab.errors import ConfigError, TumblerError
from tumblerlab.trackfile import TrackMetadata

__all__ = ["CASE_FIELDS", "load_metadata", "case_metadata_toml"]

#: The keys of a case-metadata file, declared with their ranges and units (the
#: :class:`~tumblerlab.trackfile.TrackMetadata` fields a file may set), plus ``[extra]``.
CASE_FIELDS = {
    "source": choice("experiment", "simulation", doc="where the tracks come from"),
    "wall_kind": choice("smooth", "rough", doc="tumbler wall"),
    "wall_particle_diameter_m": number(0.0, None, doc="rough-wall particle diameter "
                                       "(0 for smooth)", unit="m"),
    "tumbler_radius_m": number(0.0, None, lo_open=True, doc="inner radius", unit="m"),
    "fill_fraction": number(0.0, 1.0, lo_open=True, hi_open=True, doc="volume fill"),
    "omega_rad_s": number(doc="rotation rate about +x", unit="rad/s"),
    "bed_particle_diameter_m": number(0.0, None, lo_open=True, doc="bed particle diameter",
                                      unit="m"),
    "bed_particle_density_kg_m3": number(0.0, None, lo_open=True, doc="bed particle density",
                                         unit="kg/m^3"),
    "tracer_diameter_m": number(0.0, None, lo_open=True, doc="tracer diameter", unit="m"),
    "tracer_density_kg_m3": number(0.0, None, lo_open=True, doc="tracer density",
                                   unit="kg/m^3"),
    "label": text(doc="the case's name in reports"),
    "producer": text(doc="the program that made the tracks"),
    "package_version": text(doc="its version"),
}

_REQUIRED = tuple(f.name for f in dataclasses.fields(TrackMetadata)
                  if f.default is dataclasses.MISSING
                  and f.default_factory is dataclasses.MISSING)


def load_metadata(path, producer: str) -> TrackMetadata:
    """Read and validate a case-metadata TOML file; the file's text becomes config_text.

    Raises
    ------
    ConfigError
        One line naming the file, the key, the value and what was expected.
    """
    path = Path(path)
    text_, data = read_toml(path, "metadata file")
    extra = data.pop("extra", {})
    if not isinstance(extra, dict):
        raise ConfigError(f"{path}: extra = {extra!r}: expected a table [extra]")
    values = check_table(data, CASE_FIELDS, str(path), required=_REQUIRED)
    values.setdefault("producer", producer)
    meta = TrackMetadata(**values, config_text=text_, extra=extra)
    try:
        return meta.validate(str(path))
    except TumblerError as exc:
        raise ConfigError(str(exc)) from None


def case_metadata_toml(fields: dict, where: str = "case.toml", *, header: str = "") -> str:
    """TOML text of a case-metadata file (the keys of :data:`CASE_FIELDS` in ``fields``,
    checked), which :func:`load_metadata` reads back."""
    doc = {key: fields[key] for key in CASE_FIELDS if fields.get(key) is not None}
    check_table(doc, CASE_FIELDS, where)
    return dumps_toml(doc, where, header=header)
