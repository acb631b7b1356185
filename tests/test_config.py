"""tumblerlab.config: one TOML writer for every file the tool writes, one validator style."""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field

import pytest

from tumblerlab import config
from tumblerlab.errors import ConfigError

#: Quotes, a backslash, a newline, a tab, non-ASCII and TOML's own syntax.
NASTY = 'run "A" \\ C:\\data\nline two\t[tumbler] # not a comment = é ß 漢 🙂'


@pytest.mark.parametrize("value", [NASTY, "", "'", '"""', "\\u00e9", "a\r\nb", "\x7f"])
def test_any_string_round_trips(value):
    text = config.dumps_toml({"title": value, "t": {"label": value, "list": [value, "x"]}})
    back = tomllib.loads(text)
    assert back == {"title": value, "t": {"label": value, "list": [value, "x"]}}


def test_floats_round_trip_exactly_and_none_is_left_out():
    values = [0.1, 1e-300, 2.0 / 7.0, -0.0, 1.5707963267948966, 12345678901234.5]
    text = config.dumps_toml({"v": values, "x": 0.30000000000000004, "gone": None,
                              "t": {"gone": None, "kept": 1}})
    back = tomllib.loads(text)
    assert back == {"v": values, "x": 0.30000000000000004, "t": {"kept": 1}}
    assert "gone" not in text


def test_numpy_values_are_written_as_plain_numbers():
    import numpy as np

    text = config.dumps_toml({"a": np.float64(0.1), "n": np.int64(3),
                              "v": np.array([1.5, -2.0]), "ok": np.bool_(True)})
    assert tomllib.loads(text) == {"a": 0.1, "n": 3, "v": [1.5, -2.0], "ok": True}


def test_short_arrays_on_one_line_long_ones_wrapped():
    text = config.dumps_toml({"centre_px": [258.5, 253.0], "many": list(range(60)),
                              "s": ["a, b]", 'c"']})
    assert "centre_px = [258.5, 253.0]\n" in text
    assert 's = ["a, b]", "c\\""]\n' in text
    assert "many = [\n" in text
    assert tomllib.loads(text)["many"] == list(range(60))


def test_header_and_errors_name_the_file(tmp_path):
    text = config.dumps_toml({"a": 1}, header="first\nsecond")
    assert text.startswith("# first\n# second\na = 1")
    with pytest.raises(ConfigError, match=r"^out\.toml: x = nan: .*finite"):
        config.dumps_toml({"x": float("nan")}, "out.toml")
    with pytest.raises(ConfigError, match=r"^out\.toml: t\.v: cannot write a object"):
        config.dumps_toml({"t": {"v": object()}}, "out.toml")
    with pytest.raises(ConfigError, match=r"no such batch file"):
        config.read_toml(tmp_path / "absent.toml", "batch file")
    bad = tmp_path / "bad.toml"
    bad.write_text("a = [1,\n")
    with pytest.raises(ConfigError, match=rf"^{bad}: not valid TOML"):
        config.read_toml(bad)
    good = tmp_path / "good.toml"
    config.write_toml(good, {"title": NASTY})
    assert config.read_toml(good)[1] == {"title": NASTY}


@dataclass
class _Spec:
    radius_m: float = field(default=0.07, metadata=config.number(1e-3, 10.0, unit="m"))
    fill: float = field(default=0.3, metadata=config.number(0.0, 1.0, lo_open=True,
                                                            hi_open=True))
    n: int = field(default=3, metadata=config.integer(1, None))
    kind: str = field(default="smooth", metadata=config.choice("smooth", "rough"))
    on: bool = field(default=True, metadata=config.flag())
    where_m: list | None = field(default=None, metadata=config.vector(3, labels="x, y, z",
                                                                      unit="m"))
    band_m: tuple | None = field(default=None, metadata=config.interval(lo=0.0, unit="m"))
    label: str = field(default="", metadata=config.name())
    internal: str = ""


def test_build_converts_and_keeps_defaults():
    s = config.build(_Spec, {"radius_m": 1, "where_m": [0, 0.01, -0.02],
                             "band_m": [0, 0.004], "label": "a.b-c_1"}, "f.toml: [t]")
    assert s.radius_m == 1.0 and isinstance(s.radius_m, float)
    assert s.where_m == [0.0, 0.01, -0.02] and s.band_m == (0.0, 0.004)
    assert s.fill == 0.3 and s.kind == "smooth"


@pytest.mark.parametrize("table, message", [
    ({"radius_m": 0.0}, "f.toml: [t] radius_m = 0.0: expected a number in [0.001, 10] m"),
    ({"radius_m": "big"}, "f.toml: [t] radius_m = 'big': expected a number in [0.001, 10] m"),
    ({"radius_m": True}, "f.toml: [t] radius_m = True: expected a number"),
    ({"fill": 1.0}, "f.toml: [t] fill = 1.0: expected a number in (0, 1)"),
    ({"n": 2.0}, "f.toml: [t] n = 2.0: expected an integer >= 1"),
    ({"n": 0}, "f.toml: [t] n = 0: expected an integer >= 1"),
    ({"kind": "bumpy"}, "f.toml: [t] kind = 'bumpy': expected one of 'smooth', 'rough'"),
    ({"on": 1}, "f.toml: [t] on = 1: expected true or false"),
    ({"where_m": [0, 0]}, "f.toml: [t] where_m = [0, 0]: expected [x, y, z] in m"),
    ({"band_m": [0.004, 0.0]}, "f.toml: [t] band_m = [0.004, 0.0]: expected [low, high] with "
                               "low <= high, low >= 0 m"),
    ({"label": "a b"}, "f.toml: [t] label = 'a b': expected a name of letters, digits"),
    ({"colour": 1}, "f.toml: [t] unknown key 'colour' (allowed: radius_m, fill, n, kind, on, "
                    "where_m, band_m, label, rpm)"),
    ({"internal": "x"}, "f.toml: [t] unknown key 'internal'"),
])
def test_build_errors_are_one_line_naming_file_table_key_value_expected(table, message):
    with pytest.raises(ConfigError) as info:
        config.build(_Spec, table, "f.toml: [t]", extra_keys=("rpm",))
    assert str(info.value).startswith(message)
    assert "\n" not in str(info.value)


def test_check_table_required_and_top_level_keys():
    declared = {"a": config.number(0.0, None, lo_open=True, unit="m"), "b": config.text()}
    assert config.check_table({"a": 2}, declared, "c.toml", required=("a",)) == {"a": 2.0}
    with pytest.raises(ConfigError, match=r"^c\.toml: a is missing: expected a number > 0 m$"):
        config.check_table({"b": "x"}, declared, "c.toml", required=("a",))
    with pytest.raises(ConfigError, match=r"^c\.toml: a = -1: expected a number > 0 m$"):
        config.check_table({"a": -1}, declared, "c.toml")
    with pytest.raises(ConfigError, match=r"^c\.toml: unknown key 'z' \(allowed: a, b\)$"):
        config.check_table({"z": 1}, declared, "c.toml")


# ------------------------------------------------------------------ every file the tool writes

def test_scene_title_round_trips_through_scene_toml():
    from sim.scene import default_scene, parse_scene, scene_to_toml

    scene = dataclasses.replace(default_scene(), title=NASTY)
    back = parse_scene(scene_to_toml(scene), "s.toml")
    assert back.title == NASTY
    assert dataclasses.replace(back, source="") == dataclasses.replace(scene, source="")


def test_liggghts_case_toml_with_a_quoted_title_imports(tmp_path):
    """The bug of issue 18: a title with '"' made the exported case.toml invalid."""
    from sim.peers.export import case_toml
    from sim.peers.metadata import load_metadata
    from sim.scene import default_scene

    scene = dataclasses.replace(default_scene(), title=NASTY)
    path = tmp_path / "case.toml"
    path.write_text(case_toml(scene), encoding="utf-8")
    meta = load_metadata(path, producer="test")
    assert meta.label == f"LIGGGHTS, smooth wall ({NASTY})"
    assert meta.source == "simulation" and meta.tumbler_radius_m == 0.07
    assert meta.producer == "test"


def test_case_metadata_errors_name_file_key_value(tmp_path):
    from sim.peers.metadata import case_metadata_toml, load_metadata

    fields = dict(source="experiment", wall_kind="rough", wall_particle_diameter_m=0.004,
                  tumbler_radius_m=0.07, fill_fraction=0.3, omega_rad_s=1.57,
                  bed_particle_diameter_m=0.004, bed_particle_density_kg_m3=1308.0,
                  tracer_diameter_m=0.004, tracer_density_kg_m3=1308.0, label=NASTY)
    path = tmp_path / "case.toml"
    path.write_text(case_metadata_toml(fields), encoding="utf-8")
    assert load_metadata(path, "t").label == NASTY
    for old, new, words in [("fill_fraction = 0.3", "fill_fraction = 3",
                             "fill_fraction = 3: expected a number in (0, 1)"),
                            ("wall_kind = \"rough\"", "wall_kind = \"ridged\"",
                             "wall_kind = 'ridged': expected one of 'smooth', 'rough'"),
                            ("tumbler_radius_m = 0.07\n", "", "tumbler_radius_m is missing"),
                            ("source = ", "colour = 1\nsource = ", "unknown key 'colour'")]:
        path.write_text(case_metadata_toml(fields).replace(old, new), encoding="utf-8")
        with pytest.raises(ConfigError) as info:
            load_metadata(path, "t")
        assert str(info.value).startswith(f"{path}: ") and words in str(info.value)


def test_geometry_label_round_trips_and_errors_name_the_table():
    from tracking.geometry import Geometry, paper_like_geometry

    g = paper_like_geometry((256, 256))
    g = g.replace(case=dict(g.case, label=NASTY))
    back = Geometry.from_toml_text(g.to_toml(), "g.toml")
    assert back.case == g.case and back.pixel_size_m == g.pixel_size_m
    assert back.centre_px == g.centre_px and back.beam_direction == g.beam_direction
    text = g.to_toml().replace("fill_fraction = 0.3", "fill_fraction = 1.5")
    with pytest.raises(ConfigError, match=r"^g\.toml: \[case\] fill_fraction = 1\.5: expected "
                                          r"a number in \(0, 1\)$"):
        Geometry.from_toml_text(text, "g.toml")
    text = g.to_toml().replace("image_mirrored = false", "image_mirrored = 0")
    with pytest.raises(ConfigError, match=r"^g\.toml: \[geometry\] image_mirrored = 0: "
                                          r"expected true or false$"):
        Geometry.from_toml_text(text, "g.toml")


def test_liggghts_deck_files_round_trip_a_nasty_title(tmp_path):
    """`tumbler sim --to-liggghts`: the deck's scene.toml and case.toml both parse back."""
    from sim.peers.export import export_to_liggghts
    from sim.peers.metadata import load_metadata
    from sim.scene import load_scene, parse_scene

    scene = parse_scene(config.dumps_toml({
        "seed": 3, "title": NASTY, "tumbler": {"radius_m": 0.025, "fill_fraction": 0.1},
        "bed": {"diameter_m": 0.004}, "contact": {"collision_time_s": 1e-3},
        "time": {"duration_s": 0.01}, "settle": {"max_duration_s": 0.01}}))
    export_to_liggghts(scene, tmp_path)
    again = load_scene(tmp_path / "scene.toml")
    assert again.title == NASTY
    assert dataclasses.replace(again, source="") == dataclasses.replace(scene, source="")
    assert NASTY in load_metadata(tmp_path / "case.toml", "t").label
