"""One path: the demo's comparison and the command the tutorial gives write the same numbers.

Small inputs: noisy X-ray-like experiment tracks and simulated tracks whose recorded
velocities are noisy (as the demo's rattling 8 mm beds), so both of the demo's
non-default options change the result when left out.
"""

import shlex

import numpy as np
import pandas as pd

from compare.kinematic import kinematic_metadata, kinematic_track
from tumblerlab.app.cli import main
from tumblerlab.app.pipelines.demo import (DEMO_CIRCULATION, cli_equivalent, demo_report,
                                           expected_verdicts, read_expectations)
from tumblerlab.trackfile import write_track

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def _write(folder):
    rng = np.random.default_rng(5)
    folder.mkdir()
    for source in ("experiment", "simulation"):
        for wall, drift in (("smooth", 0.2e-3), ("rough", 1.5e-3)):
            meta = kinematic_metadata(source=source, wall_kind=wall)
            k = kinematic_track(12, meta=meta, drift_m=rng.normal(drift, 0.5e-3, 13),
                                start_x_m=-0.012, start_rho_m=rng.uniform(0.046, 0.055, 14),
                                sample_rate_hz=30.0, velocities=source == "simulation",
                                noise_m=2e-4 if source == "experiment" else 0.0, rng=rng)
            cols = k.columns()
            if source == "simulation":              # rattling beads: noisy velocities
                for c in ("vx", "vy", "vz"):
                    cols[c] = cols[c] + rng.normal(0, 0.03, len(cols[c]))
            write_track(folder / f"{source}_{wall}.h5", "tracer0", cols, meta)


#: Fewer bootstrap resamples and no trajectory figure than the demo's, on both paths: what
#: is compared is that the two paths give the same numbers, which holds at any setting.
QUICK = {"n_resamples": 200, "segments_per_case": 0}


def test_tutorial_command_reproduces_the_demo(tmp_path):
    tracks = tmp_path / "tracks"
    _write(tracks)
    expectations = read_expectations(ROOT / "data_samples")
    demo = demo_report(tracks, tmp_path / "demo", expected=expectations, report=QUICK)
    command = cli_equivalent(tracks, tmp_path / "cli", report=QUICK)
    assert "--resamples 200" in command and "--segments 0" in command
    assert "--experiment-smoothing-s 0.1" in command and "--no-recorded-velocity" in command
    assert "--bed-tolerance-m-s 0.12" in command
    # the report's section of expected verdicts shows the summary's own verdicts
    text = (tmp_path / "demo" / "report.html").read_text()
    assert "Verdicts against the truth" in text
    for verdict in expected_verdicts(demo.summary, expectations)["verdict"]:
        assert verdict in text
    assert main(shlex.split(command)[1:] + ["--no-progress"]) == 0
    for name in ("summary.csv", "summary_comparisons.csv"):
        a = pd.read_csv(tmp_path / "demo" / name)
        b = pd.read_csv(tmp_path / "cli" / name)
        pd.testing.assert_frame_equal(a, b)
    cases = demo.summary.cases
    assert (cases["n"] >= 10).all()                      # verdicts, not "too few"
    verdicts = set(demo.summary.comparisons["verdict"])
    assert not any(v.startswith("too few") for v in verdicts)
    # without the demo's options the command gives other counts: the flags matter
    assert main(["compare", str(tracks), "-o", str(tmp_path / "plain"), "--no-progress",
                 "--resamples", "200", "--segments", "0"]) in (0, 3)
    plain = pd.read_csv(tmp_path / "plain" / "summary.csv")
    assert not np.array_equal(plain.sort_values("case")["n"].to_numpy(),
                              cases.sort_values("case")["n"].to_numpy())


def test_readme_tutorial_gives_the_demo_options():
    text = (ROOT / "README.md").read_text()
    assert DEMO_CIRCULATION == {"experiment_smoothing_s": 0.1, "use_recorded_velocity": False,
                                "bed_tolerance_m_s": 0.12}
    assert "--experiment-smoothing-s 0.1" in text and "--no-recorded-velocity" in text
    assert "--bed-tolerance-m-s 0.12" in text
