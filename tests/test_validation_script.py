"""Plumbing of bench/validate_paper.py on its tiny smoke scenes (seconds, not physics)."""

import importlib.util
import json
import math
import sys
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def vp():
    spec = importlib.util.spec_from_file_location("validate_paper",
                                                  ROOT / "bench" / "validate_paper.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod            # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_paper_consistency_from_its_own_formulas(vp):
    c = vp.paper_consistency()
    m = 1308.0 * math.pi / 6 * 0.002 ** 3                  # one 2 mm bead [kg]
    gamma = math.log(0.87) / 1e-4
    assert c["gamma_n_1_s"] == pytest.approx(gamma)
    assert c["k_n_pair_2mm_n_m"] == pytest.approx(m / 2 * ((math.pi / 1e-4) ** 2 + gamma ** 2))
    assert 2600 < c["k_n_pair_2mm_n_m"] < 2800               # not the quoted 7.32e4 N/m
    # the quoted k_n and 2 gamma m_eff belong to a pair of 6 mm beads
    assert c["pair_diameter_matching_quoted_k_n_m"] == pytest.approx(6e-3, rel=0.01)
    assert c["damping_2_gamma_meff_at_that_diameter_kg_s"] == pytest.approx(0.206, rel=0.01)


def test_every_scale_has_valid_scenes(vp):
    from sim.scene import load_scene

    for scale, cases in vp.SCALES.items():
        walls = []
        for name, scene_file in cases:
            sc = load_scene(vp.SCENES / scene_file)
            walls.append(sc.wall.kind)
        assert walls[0] == "smooth" and set(walls[1:]) == {"rough"}, scale
    pilot = [load_scene(vp.SCENES / f) for _, f in vp.SCALES["pilot"]]
    for sc in pilot:   # the pilot keeps the paper's physical parameters
        assert sc.contact.collision_time_s == 1e-4 and sc.dt_s == pytest.approx(2e-6)
        assert (sc.contact.restitution, sc.contact.mu_particle, sc.contact.mu_wall) == \
            (0.87, 0.7, 0.7)
        assert sc.tumbler.radius_m == 0.07 and sc.tumbler.fill_fraction == 0.3
        assert sc.output.bed_track_fraction == 1.0


def test_smoke_runs_analyses_and_skips_finished_cases(vp, tmp_path):
    out = tmp_path / "smoke"
    assert vp.main(["--smoke", "-o", str(out), "--duration", "1.0", "--no-progress"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["cases"]) == {"smooth", "rough6"}
    for entry in manifest["cases"].values():
        assert [s["status"] for s in entry["sessions"]] == ["finished"]
        assert entry["wall_s_total"] > 0
    for table in ("runs", "near_wall", "differences", "by_start_x", "by_start_depth",
                  "surface_profile",
                  "angle_of_repose", "bed_slip", "single_tracer", "paper_consistency"):
        assert (out / "tables" / f"{table}.csv").exists(), table
    runs = pd.read_csv(out / "tables" / "runs.csv")
    assert list(runs["case"]) == ["smooth", "rough6"]
    assert (runs["n_bed"] > 100).all() and (runs["tracks"] == runs["n_bed"] + 1).all()
    angles = pd.read_csv(out / "tables" / "angle_of_repose.csv")
    assert angles["angle_com_deg"].between(10, 60).all()      # the bed rises on +y
    summary = (out / "summary.md").read_text()
    assert "Smooth minus rough" in summary and "k_n_pair_2mm_n_m" in summary
    assert (out / "figures" / "surface_profile.png").stat().st_size < 200_000
    # a second call finds both cases finished: no new session, only the analysis again
    assert vp.main(["--smoke", "-o", str(out), "--duration", "1.0", "--no-progress",
                    "--no-figures"]) == 0
    again = json.loads((out / "manifest.json").read_text())
    assert all(len(e["sessions"]) == 1 for e in again["cases"].values())
    # runs made elsewhere are analysed by name, with the same numbers
    other = tmp_path / "elsewhere"
    assert vp.main(["--smoke", "-o", str(other), "--no-progress", "--no-figures", "--runs",
                    f"smooth={out / 'smooth.h5'}", f"rough={out / 'rough6.h5'}"]) == 0
    theirs = pd.read_csv(other / "tables" / "runs.csv")
    assert list(theirs["case"]) == ["smooth", "rough"]
    assert list(theirs["complete_circulations_steady"]) == \
        list(runs["complete_circulations_steady"])
    with pytest.raises(SystemExit):
        vp.main(["-o", str(other), "--runs", str(out / "smooth.h5")])   # no NAME=
