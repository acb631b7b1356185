"""The scene file: a TOML description of one tumbler simulation, in SI units.

A scene has one table per concept (``[tumbler]``, ``[wall]``, ``[bed]``,
``[contact]``, ``[time]``, ``[settle]``, ``[steady]``, ``[output]``,
``[checkpoint]``) and one ``[[tracer]]`` table per tracer particle, plus a
top-level ``seed``. Every key has a default: the defaults are the standard
case of d'Ortona et al. (2015) -- a 0.07 m sphere, 30 % full of 2 mm beads
(uniform 0.95 d to 1.05 d) of density 1308 kg/m^3, e = 0.87, mu = 0.7,
t_c = 1e-4 s, dt = t_c / 50, 15 rpm, g = 9.81 m/s^2 -- with one 3 mm,
density-matched tracer started at random in the bed.

Every value is validated: a wrong type, a value out of range or an unknown
key raises :class:`tumblerlab.errors.ConfigError` naming the file, the key,
the value and what was expected. :func:`resolve_scene` returns a
:class:`Scene` in which every field is explicit; :func:`scene_to_toml` writes
it back as TOML text that parses to the same scene (the output file stores
this text). :func:`example_scene_text` is the commented default scene that
``tumbler sim --example`` prints.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from tumblerlab import config
from tumblerlab.config import (build, check_value, choice, dumps_toml, flag, integer, number,
                               text, vector)
from tumblerlab.errors import ConfigError
from tumblerlab.frame import froude_number, rad_s_to_rpm, rpm_to_rad_s

__all__ = [
    "Scene",
    "TumblerSpec",
    "WallSpec",
    "BedSpec",
    "ContactSpec",
    "TimeSpec",
    "SettleSpec",
    "SteadySpec",
    "TracerSpec",
    "OutputSpec",
    "CheckpointSpec",
    "WALL_PARTICLE_DIAMETER_RANGE_M",
    "time_step_limit_s",
    "load_scene",
    "parse_scene",
    "resolve_scene",
    "scene_to_toml",
    "example_scene_text",
    "quick_scene_text",
    "default_scene",
]

#: Allowed diameters of rough-wall particles [m] (the paper's 0.25 mm to 6 mm).
WALL_PARTICLE_DIAMETER_RANGE_M = (0.25e-3, 6e-3)


@dataclass
class TumblerSpec:
    """``[tumbler]``: the spherical container and its rotation."""

    radius_m: float = field(default=0.07, metadata=number(1e-3, 10.0, doc="inner radius R", unit="m"))
    fill_fraction: float = field(default=0.30, metadata=number(0.02, 0.8, doc="volume fill"))
    omega_rad_s: float = field(default=float(rpm_to_rad_s(15.0)),
                               metadata=number(0.0, 100.0, lo_open=True, doc="rotation rate about +x",
                                             unit="rad/s"))
    gravity_m_s2: float = field(default=9.81, metadata=number(0.0, 1000.0, lo_open=True,
                                                            doc="gravity, along -z", unit="m/s^2"))


@dataclass
class WallSpec:
    """``[wall]``: a smooth sphere, or a monolayer of fixed particles (rough)."""

    kind: str = field(default="smooth", metadata=choice("smooth", "rough",
                                                                doc="wall model"))
    particle_diameter_m: float = field(default=0.0, metadata=number(
        0.0, WALL_PARTICLE_DIAMETER_RANGE_M[1], doc="rough-wall particle diameter d_w "
        "(0 for smooth)", unit="m"))
    backing_shell: bool = field(default=True, metadata=flag(
        doc="rough wall: a smooth shell at R + d_w behind the monolayer"))


@dataclass
class BedSpec:
    """``[bed]``: the flowing particles."""

    diameter_m: float = field(default=2e-3, metadata=number(1e-5, 1.0, lo_open=True,
                                                          doc="mean diameter d", unit="m"))
    diameter_spread: float = field(default=0.05, metadata=number(
        0.0, 0.5, hi_open=True, doc="diameters uniform in [(1-s) d, (1+s) d]"))
    density_kg_m3: float = field(default=1308.0, metadata=number(1.0, 1e5, doc="density",
                                                               unit="kg/m^3"))
    packing_fraction: float = field(default=0.60, metadata=number(
        0.3, 0.74, doc="solid fraction assumed to turn the fill into a particle count"))


@dataclass
class ContactSpec:
    """``[contact]``: the linear spring-dashpot model with Coulomb friction."""

    collision_time_s: float = field(default=1e-4, metadata=number(1e-8, 1.0, lo_open=True,
                                                                doc="collision time t_c", unit="s"))
    restitution: float = field(default=0.87, metadata=number(0.01, 1.0, doc="restitution e"))
    mu_particle: float = field(default=0.7, metadata=number(0.0, 10.0, doc="particle friction"))
    mu_wall: float = field(default=0.7, metadata=number(0.0, 10.0, doc="wall friction"))
    ks_over_kn: float = field(default=2.0 / 7.0, metadata=number(
        0.0, 1.0, lo_open=True, doc="tangential over normal stiffness"))


@dataclass
class TimeSpec:
    """``[time]``: integration step and the length of the rotating phase."""

    time_step_s: float = field(default=0.0, metadata=number(
        0.0, 1.0, words=("auto",), unit="s",
        doc="integration step dt (0: collision_time_s / 50; \"auto\": the largest "
            "collision_time_s / n whose binary collisions meet max_collision_error)"))
    duration_s: float = field(default=10.0, metadata=number(
        0.0, 1e7, lo_open=True, doc="simulated time of rotation after settling", unit="s"))
    max_collision_error: float = field(default=1e-3, metadata=number(
        1e-5, 0.1, doc="time_step_s = \"auto\": largest relative error of the binary "
        "collision's restitution and contact time (any start phase) the chosen dt may make"))
    allow_large_time_step: bool = field(default=False, metadata=flag(
        doc="accept dt above the stability limit, up to the engine's collision_time_s / 5 "
            "(the run's error estimate shows what it costs)"))


@dataclass
class SettleSpec:
    """``[settle]``: the bed falls at rest before the tumbler turns.

    The bed counts as settled once the time exceeds the free-fall time across
    the sphere, ``sqrt(4 R / g)``, and the rms speed of the bed is below
    ``rms_speed_m_s``; settling stops at ``max_duration_s`` regardless.
    """

    rms_speed_m_s: float = field(default=0.005, metadata=number(
        0.0, 10.0, lo_open=True, doc="rms bed speed below which the bed is settled", unit="m/s"))
    check_interval_s: float = field(default=0.01, metadata=number(
        0.0, 10.0, lo_open=True, doc="how often the criterion is checked", unit="s"))
    max_duration_s: float = field(default=3.0, metadata=number(
        0.0, 1e4, lo_open=True, doc="longest settling", unit="s"))


@dataclass
class SteadySpec:
    """``[steady]``: when the flow counts as steady.

    The kinetic energy and the free-surface angle are averaged over
    consecutive windows of ``window_s``; the flow is steady at the end of the
    first window whose means differ from the previous window's by less than
    ``ke_rel_tol`` (relative) and ``angle_tol_rad``.
    """

    window_s: float = field(default=0.5, metadata=number(0.0, 1e4, lo_open=True,
                                                       doc="averaging window", unit="s"))
    ke_rel_tol: float = field(default=0.05, metadata=number(0.0, 1.0, lo_open=True,
                                                          doc="relative drift of kinetic energy"))
    angle_tol_rad: float = field(default=0.00873, metadata=number(
        0.0, 1.0, lo_open=True, doc="drift of the free-surface angle", unit="rad"))


@dataclass
class TracerSpec:
    """``[[tracer]]``: one tracked particle with its own size and density."""

    name: str = field(default="tracer0", metadata=config.name(doc="track name"))
    diameter_m: float = field(default=3e-3, metadata=number(1e-5, 1.0, lo_open=True,
                                                          doc="tracer diameter", unit="m"))
    density_kg_m3: float = field(default=0.0, metadata=number(
        0.0, 1e5, doc="tracer density (0: the bed's, density-matched)", unit="kg/m^3"))
    start_position_m: list | None = field(default=None, metadata=vector(
        3, labels="x, y, z", unit="m",
        doc="where the tracer starts when rotation begins (absent: random)"))


@dataclass
class OutputSpec:
    """``[output]``: what the run writes, and how often (simulated seconds)."""

    tracer_interval_s: float = field(default=0.01, metadata=number(
        0.0, 1e4, lo_open=True, doc="tracer sample interval", unit="s"))
    bed_track_fraction: float = field(default=0.0, metadata=number(
        0.0, 1.0, doc="share of bed particles whose paths are written"))
    bed_track_interval_s: float = field(default=0.05, metadata=number(
        0.0, 1e4, lo_open=True, doc="bed-path sample interval", unit="s"))
    snapshot_interval_s: float = field(default=0.0, metadata=number(
        0.0, 1e6, doc="interval of snapshots of all particles (0: none)", unit="s"))
    diagnostics_interval_s: float = field(default=0.01, metadata=number(
        0.0, 1e4, lo_open=True, doc="interval of the diagnostics", unit="s"))
    record_settling: bool = field(default=False, metadata=flag(
        doc="also write diagnostics while the bed settles"))


@dataclass
class CheckpointSpec:
    """``[checkpoint]``: periodic checkpoints, in wall-clock seconds."""

    interval_wall_s: float = field(default=300.0, metadata=number(
        0.0, 1e6, lo_open=True, doc="wall-clock time between checkpoints", unit="s"))


@dataclass
class Scene:
    """A fully resolved scene: every field explicit, SI units."""

    seed: int = field(default=1, metadata=integer(0, 2 ** 63, hi_open=True,
                                                  doc="seed of every random choice"))
    title: str = field(default="standard case", metadata=text(doc="a name for the run"))
    tumbler: TumblerSpec = field(default_factory=TumblerSpec)
    wall: WallSpec = field(default_factory=WallSpec)
    bed: BedSpec = field(default_factory=BedSpec)
    contact: ContactSpec = field(default_factory=ContactSpec)
    time: TimeSpec = field(default_factory=TimeSpec)
    settle: SettleSpec = field(default_factory=SettleSpec)
    steady: SteadySpec = field(default_factory=SteadySpec)
    tracers: list = field(default_factory=lambda: [TracerSpec()])
    output: OutputSpec = field(default_factory=OutputSpec)
    checkpoint: CheckpointSpec = field(default_factory=CheckpointSpec)
    source: str = ""
    #: What ``[time] time_step_s = "auto"`` chose (:class:`sim.collision_probe.TimeStepChoice`);
    #: None for a step given as a number. Not a key of the file: the resolved scene holds
    #: the chosen number.
    time_step_choice: object = field(default=None, compare=False, repr=False)

    @property
    def dt_s(self) -> float:
        """Integration time step [s]."""
        return self.time.time_step_s

    @property
    def wall_particle_diameter_m(self) -> float:
        """Rough-wall particle diameter [m]; 0 for a smooth wall."""
        return self.wall.particle_diameter_m if self.wall.kind == "rough" else 0.0


_SECTIONS = {
    "tumbler": TumblerSpec, "wall": WallSpec, "bed": BedSpec, "contact": ContactSpec,
    "time": TimeSpec, "settle": SettleSpec, "steady": SteadySpec, "output": OutputSpec,
    "checkpoint": CheckpointSpec,
}
_TOP_KEYS = ("seed", "title")


# ------------------------------------------------------------------ parsing

def load_scene(path) -> Scene:
    """Read, validate and resolve a scene file.

    Parameters
    ----------
    path : str or Path
        TOML scene file.

    Returns
    -------
    Scene

    Raises
    ------
    ConfigError
        Naming the file and key for a TOML syntax error, an unknown key, a
        wrong type or a value out of range.
    """
    path = Path(path)
    text, data = config.read_toml(path, "scene file")
    if not data:
        raise ConfigError(f"{path}: the scene file is empty (no table or key); write the scene "
                          f"into it (tumbler sim --example > {path.name} gives the standard "
                          f"case to edit)")
    scene = resolve_scene(data, str(path))
    scene.source = str(path)
    return scene


def parse_scene(text: str, where: str = "<scene>") -> Scene:
    """Parse scene TOML text (``where`` names it in messages); see :func:`load_scene`."""
    scene = resolve_scene(config.parse_toml(text, where), where)
    scene.source = where
    return scene


def default_scene() -> Scene:
    """The standard case with every default, resolved."""
    return resolve_scene({}, "<defaults>")


def resolve_scene(data: dict, where: str = "<scene>") -> Scene:
    """Validate a parsed scene mapping and fill in every default.

    Parameters
    ----------
    data : dict
        The mapping ``tomllib`` returns.
    where : str
        Name of the source, used in error messages.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: the scene must be a TOML table")
    known = set(_SECTIONS) | set(_TOP_KEYS) | {"tracer"}
    for key in data:
        if key not in known:
            raise ConfigError(f"{where}: unknown key '{key}' (allowed at the top level: "
                              f"{', '.join(sorted(known))})")
    scene = Scene()
    top = {f.name: f.metadata for f in dataclasses.fields(Scene)}
    for key in _TOP_KEYS:
        if key in data:
            setattr(scene, key, check_value(top[key], data[key], f"{where}:", key))
    for name, cls in _SECTIONS.items():
        table = data.get(name, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: '{name}' must be a table [{name}]")
        table = dict(table)
        if name == "tumbler":
            table = _tumbler_rate(table, where)
        setattr(scene, name, build(cls, table, f"{where}: [{name}]",
                                   extra_keys=("rpm",) if cls is TumblerSpec else ()))
    if "tracer" in data:
        tracers = data["tracer"]
        if not isinstance(tracers, list) or not all(isinstance(t, dict) for t in tracers):
            raise ConfigError(f"{where}: 'tracer' must be an array of tables [[tracer]]")
        scene.tracers = [build(TracerSpec, t, f"{where}: [[tracer]] #{i + 1}")
                         for i, t in enumerate(tracers)]
    _check_scene(scene, where)
    return scene


#: ``[tumbler] rpm``, the rotation rate at the edge (it becomes ``omega_rad_s``).
_RPM = number(0.0, 1000.0, lo_open=True, unit="rpm", doc="rotation rate")


def _tumbler_rate(table, where):
    """Accept the rotation rate as ``omega_rad_s`` or, at the edge, as ``rpm``."""
    if "rpm" in table:
        if "omega_rad_s" in table:
            raise ConfigError(f"{where}: [tumbler] give the rotation rate once: either "
                              f"omega_rad_s or rpm, not both")
        rpm = check_value(_RPM, table.pop("rpm"), f"{where}: [tumbler]", "rpm")
        table["omega_rad_s"] = float(rpm_to_rad_s(rpm))
    return table


def time_step_limit_s(collision_time_s: float, restitution: float):
    """Largest time step [s] a scene accepts, and the limit's name.

    ``collision_time_s / 10``, and for strong damping (``e < exp(-1.25) = 0.29``)
    ``collision_time_s / (8 |ln e|)``: a quarter of the damping time
    ``1 / (2 |gamma_n|)``. At ``e = 0.01`` and ``dt = t_c/10`` the restitution
    comes out 0.40 (measured by ``tumbler study``'s collision probe); at the
    damping limit (``t_c/37``) within 0.002.
    """
    by_contact = collision_time_s / 10.0
    ln_e = abs(math.log(restitution))
    if ln_e > 0 and collision_time_s / (8.0 * ln_e) < by_contact:
        return (collision_time_s / (8.0 * ln_e),
                f"collision_time_s / (8 |ln e|) (strong damping, e = {restitution:g})")
    return by_contact, "collision_time_s / 10"


def _check_scene(scene: Scene, where: str):
    """Checks that involve several fields; fills derived defaults."""
    R = scene.tumbler.radius_m
    d = scene.bed.diameter_m
    fr = froude_number(scene.tumbler.omega_rad_s, R, scene.tumbler.gravity_m_s2)
    if fr >= 1.0:
        raise ConfigError(f"{where}: [tumbler] omega_rad_s = {scene.tumbler.omega_rad_s:g} "
                          f"({rad_s_to_rpm(scene.tumbler.omega_rad_s):.4g} rpm) centrifuges "
                          f"the bed: expected a Froude number omega^2 R / g < 1, got {fr:.3g}")
    if d * (1 + scene.bed.diameter_spread) > R / 3:
        raise ConfigError(f"{where}: [bed] diameter_m = {d:g}: expected the largest bed "
                          f"particle below R / 3 = {R / 3:g} m")
    wall = scene.wall
    if wall.kind == "rough":
        lo, hi = WALL_PARTICLE_DIAMETER_RANGE_M
        if not lo <= wall.particle_diameter_m <= hi:
            raise ConfigError(f"{where}: [wall] particle_diameter_m = {wall.particle_diameter_m!r}:"
                              f" a rough wall needs a number in [{lo:g}, {hi:g}] m")
        if wall.particle_diameter_m > R / 4:
            raise ConfigError(f"{where}: [wall] particle_diameter_m = {wall.particle_diameter_m:g}"
                              f": expected at most R / 4 = {R / 4:g} m")
    elif wall.particle_diameter_m != 0.0:
        raise ConfigError(f"{where}: [wall] particle_diameter_m = {wall.particle_diameter_m!r}: "
                          f"a smooth wall has no particles; expected 0 or kind = \"rough\"")
    c = scene.contact
    if scene.time.time_step_s == 0.0:
        scene.time.time_step_s = c.collision_time_s / 50.0
    dt_max, why = time_step_limit_s(c.collision_time_s, c.restitution)
    if scene.time.allow_large_time_step:
        dt_max, why = c.collision_time_s / 5.0, "collision_time_s / 5 (the engine's limit)"
    if scene.time.time_step_s == "auto":
        _choose_time_step(scene, dt_max, where)
    if scene.time.time_step_s > dt_max * (1 + 1e-12):
        raise ConfigError(f"{where}: [time] time_step_s = {scene.time.time_step_s:g}: expected "
                          f"at most {why} = {dt_max:g} s (0 selects collision_time_s / 50; "
                          f"allow_large_time_step = true accepts up to collision_time_s / 5)")
    dt = scene.time.time_step_s
    out = scene.output
    for key in ("tracer_interval_s", "bed_track_interval_s", "diagnostics_interval_s"):
        if getattr(out, key) < dt:
            raise ConfigError(f"{where}: [output] {key} = {getattr(out, key):g}: expected at "
                              f"least the time step {dt:g} s")
    if 0.0 < out.snapshot_interval_s < dt:
        raise ConfigError(f"{where}: [output] snapshot_interval_s = {out.snapshot_interval_s:g}:"
                          f" expected 0 (none) or at least the time step {dt:g} s")
    if scene.settle.check_interval_s < dt:
        raise ConfigError(f"{where}: [settle] check_interval_s = "
                          f"{scene.settle.check_interval_s:g}: expected at least the time step "
                          f"{dt:g} s")
    if scene.steady.window_s < out.diagnostics_interval_s * 4:
        raise ConfigError(f"{where}: [steady] window_s = {scene.steady.window_s:g}: expected at "
                          f"least 4 diagnostics intervals ({4 * out.diagnostics_interval_s:g} s)")
    names = set()
    for i, tr in enumerate(scene.tracers):
        w = f"{where}: [[tracer]] #{i + 1}"
        if tr.name in names:
            raise ConfigError(f"{w} name = {tr.name!r}: tracer names must be unique")
        names.add(tr.name)
        if tr.name.startswith("bed_"):
            raise ConfigError(f"{w} name = {tr.name!r}: names starting with 'bed_' are kept for "
                              f"bed-particle paths")
        if tr.density_kg_m3 == 0.0:
            tr.density_kg_m3 = scene.bed.density_kg_m3
        if tr.diameter_m > R / 3:
            raise ConfigError(f"{w} diameter_m = {tr.diameter_m:g}: expected below R / 3 = "
                              f"{R / 3:g} m")
        if tr.start_position_m is not None:
            x, y, z = tr.start_position_m
            reach = math.sqrt(x * x + y * y + z * z) + tr.diameter_m / 2
            if reach > R:
                raise ConfigError(f"{w} start_position_m = {tr.start_position_m}: the tracer "
                                  f"must lie inside the sphere (|r| + d/2 <= {R:g} m)")


def _choose_time_step(scene: Scene, dt_max_s: float, where: str):
    """``[time] time_step_s = "auto"``: the collision probe's choice, at most ``dt_max_s``."""
    from .collision_probe import choose_time_step

    smallest = math.ceil(scene.contact.collision_time_s / dt_max_s - 1e-9)
    try:
        choice = choose_time_step(scene, smallest)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    scene.time.time_step_s = choice.dt_s
    scene.time_step_choice = choice


# ------------------------------------------------------------------ writing

def scene_to_toml(scene: Scene) -> str:
    """The fully resolved scene as TOML text (parses back to an equal scene).

    Written by :func:`tumblerlab.config.dumps_toml`: floats round-trip exactly and
    every string (the title) is escaped.
    """
    doc = scene_to_dict(scene)
    doc["tracer"] = doc.pop("tracers")
    return dumps_toml(doc, scene.source or "<scene>",
                      header="tumblerlab scene, fully resolved (SI units)")


def scene_to_dict(scene: Scene) -> dict:
    """Plain nested dict of the resolved scene (without ``source``)."""
    out = dataclasses.asdict(scene)
    out.pop("source", None)
    out.pop("time_step_choice", None)
    return out


def example_scene_text() -> str:
    """The commented default scene (the packaged ``sim/example_scene.toml``)."""
    return resources.files("sim").joinpath("example_scene.toml").read_text()


def quick_scene_text() -> str:
    """A commented scene that runs in a minute or two (the packaged ``sim/quick_scene.toml``:
    8 mm beads, soft contacts, ``dt = "auto"``), for a first try."""
    return resources.files("sim").joinpath("quick_scene.toml").read_text()
