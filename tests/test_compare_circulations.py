"""Circulation splitting against the kinematic model's exact truth."""

import numpy as np
import pytest

from compare.circulations import CirculationOptions, classify_fixed_bed, track_circulations
from compare.kinematic import curve_extremum, kinematic_metadata, kinematic_track
from compare.tracks import load_circulations
from tumblerlab.errors import TumblerError


def matched(result_table, truth, tol_s=0.2):
    """Complete circulations matched to truth rows by start time."""
    comp = result_table[result_table["status"] == "complete"].reset_index(drop=True)
    j = np.searchsorted(comp["start_time_s"].to_numpy(), truth["start_time_s"].to_numpy())
    j = np.clip(j, 0, max(len(comp) - 1, 0))
    rows = []
    for i, (jj, t0) in enumerate(zip(j, truth["start_time_s"])):
        for cand in (jj - 1, jj):
            if 0 <= cand < len(comp) and abs(comp["start_time_s"].iat[cand] - t0) < tol_s:
                rows.append((i, cand))
    ti, ci = (np.array(v, int) for v in zip(*rows)) if rows else (np.zeros(0, int),) * 2
    return truth.iloc[ti].reset_index(drop=True), comp.iloc[ci].reset_index(drop=True)


def varied_track(n=12, seed=0, **kw):
    rng = np.random.default_rng(seed)
    params = dict(drift_m=rng.normal(0.4e-3, 1e-3, n + 1),
                  curvature_m=rng.uniform(2e-3, 8e-3, n + 1),
                  start_rho_m=rng.uniform(0.045, 0.058, n + 2))
    params.update(kw)
    return kinematic_track(n, **params)


@pytest.mark.parametrize("rate_hz, offset_s", [(100.0, 0.0), (97.3, 0.0123), (1000.0, 3e-4),
                                               (29.97, 0.011)])
def test_noiseless_exact(rate_hz, offset_s):
    k = varied_track(sample_rate_hz=rate_hz, t_offset_s=offset_s)
    table = track_circulations(k.to_track()).table
    comp = table[table["status"] == "complete"].reset_index(drop=True)
    assert len(comp) == len(k.truth)                                # exact count
    assert table["status"].iat[-1] == "partial"                    # flagged, not counted
    assert (table["status"] == "partial").sum() == 1
    truth = k.truth
    for col in ("drift_m", "displacement_m", "start_x_m", "start_rho_m", "start_depth_m",
                "start_wall_distance_m"):
        assert np.max(np.abs(comp[col] - truth[col])) < 1e-6, col
    assert np.max(np.abs(comp["start_time_s"] - truth["start_time_s"])) < 1e-9
    assert np.max(np.abs(comp["period_s"] - truth["period_s"])) < 1e-9
    dt = 1.0 / rate_hz
    # entry and exit each resolved to within one sample interval
    assert np.max(np.abs(comp["flowing_time_s"] - truth["flowing_time_s"])) <= 2 * dt
    step = 0.25 * dt                                                 # flow speed x dt
    assert np.max(np.abs(comp["path_length_m"] - truth["path_length_m"])) <= 2.5 * step
    assert np.all(comp["flowing_passes"] == 1)


def test_poleward_sign_on_both_sides_and_high_fill():
    for x0, fill in ((0.03, 0.3), (-0.02, 0.6)):
        meta = kinematic_metadata(fill_fraction=fill)
        k = kinematic_track(6, start_x_m=x0, fill_fraction=fill, drift_m=1e-3,
                            curvature_m=-3e-3, meta=meta, sample_rate_hz=200.0)
        table = track_circulations(k.to_track()).table
        comp = table[table["status"] == "complete"]
        assert len(comp) == 6
        np.testing.assert_allclose(comp["drift_m"], 1e-3, atol=1e-9)   # poleward positive
        # equatorward curvature: the largest excursion is negative
        np.testing.assert_allclose(comp["displacement_m"], curve_extremum(1e-3, -3e-3),
                                   atol=1e-6)
        assert np.all(np.sign(comp["start_x_m"]) == np.sign(x0))


def test_classification_tolerance():
    k = kinematic_track(3, sample_rate_hz=100.0)
    t, p = k.t_s, k.positions_m
    is_bed, speed = classify_fixed_bed(t, p, k.meta.omega_rad_s, 0.02)
    # fixed-bed samples are exactly stationary in the rotating frame
    assert np.nanmin(speed[is_bed]) < 1e-12
    # far from the transitions the flowing layer moves at least 0.1 m/s relative to the bed
    flow_fraction = 1 - is_bed.mean()
    truth_fraction = k.truth["flowing_time_s"].sum() / (t[-1] - t[0])
    assert abs(flow_fraction - truth_fraction) < 0.05


def test_noise_gaps_and_rate_within_bounds():
    sigma = 2e-4                                      # X-ray-like: 0.2 mm, 30 Hz
    k = varied_track(n=30, seed=3, sample_rate_hz=30.0, t_offset_s=0.017, noise_m=sigma,
                     rng=11, lost_intervals_s=[(10.0, 10.4), (31.0, 31.2)])
    res = track_circulations(k.to_track(), CirculationOptions(smoothing_s=0.15))
    table = res.table
    # circulations touching a lost interval are flagged, the rest are found
    assert 1 <= (table["status"] == "gap").sum() <= 4
    truth, comp = matched(table, k.truth)
    assert len(comp) >= len(k.truth) - 4
    assert (table["status"] == "complete").sum() == len(comp)       # no spurious ones
    err = comp["drift_m"] - truth["drift_m"]
    # two start fits of ~9 samples each: sqrt(2/9) sigma ~ 0.1 mm rms
    assert np.sqrt(np.mean(err ** 2)) < 0.2e-3
    assert np.max(np.abs(err)) < 0.6e-3
    derr = comp["displacement_m"] - truth["displacement_m"]
    assert np.sqrt(np.mean(derr ** 2)) < 0.4e-3
    assert np.max(np.abs(comp["period_s"] - truth["period_s"])) < 0.02
    assert np.max(np.abs(comp["flowing_time_s"] - truth["flowing_time_s"])) < 0.1


def test_load_from_files_groups_cases(tmp_path):
    smooth = kinematic_track(5, meta=kinematic_metadata(wall_kind="smooth"))
    rough = kinematic_track(4, drift_m=4e-3, meta=kinematic_metadata(wall_kind="rough"))
    smooth.write(tmp_path / "a.h5", "tracer0")
    smooth.write(tmp_path / "a.h5", "tracer1", mode="a")
    rough.write(tmp_path / "b.h5", "tracer0")
    data = load_circulations([tmp_path / "a.h5", tmp_path / "b.h5"], segments_per_case=3,
                             rng=0)
    counts = data.complete.groupby("case").size()
    assert sorted(counts.to_dict().values()) == [4, 10]
    assert set(data.segments) == set(counts.index)
    t, p, x0 = data.segments[next(iter(data.segments))][0]
    assert p.shape == (t.size, 3) and abs(p[0, 0] - x0) < 1e-12
    assert set(data.tracks["n_complete"]) == {5, 4}
    assert {"omega_rpm", "wall_kind", "label", "file", "track"} <= set(data.circulations)


def test_bad_input_is_a_tumbler_error(tmp_path):
    with pytest.raises(TumblerError, match="omega_rad_s"):
        k = kinematic_track(2, meta=kinematic_metadata(omega_rad_s=-1.0))
        track_circulations(k.to_track())
    with pytest.raises(TumblerError, match="smoothing_s"):
        CirculationOptions(smoothing_s=-1).validate()
    with pytest.raises(TumblerError):
        load_circulations([tmp_path / "missing.h5"])


def test_hidden_start_is_flagged_not_counted():
    k = kinematic_track(8, sample_rate_hz=100.0)
    t_hide = k.truth["start_time_s"].iat[4]
    near = np.abs(k.t_s - t_hide) < 0.15
    k.positions_m[near] += np.random.default_rng(0).normal(0, 5e-3, (near.sum(), 3))
    table = track_circulations(k.to_track()).table
    assert (table["status"] == "missed_start").sum() == 1
    comp = table[table["status"] == "complete"]
    assert len(comp) == 6
    assert comp["period_s"].max() < 1.1 * k.truth["period_s"].max()


def _slid_back(k, starts_s, angle_rad, after_s):
    """Turn the path back about the axis by ``angle_rad`` from ``after_s`` past each start.

    The slide takes 28 ms (a flowing-layer speed, so those samples class as flowing); the
    bed then turns on, lagging, and catches up over 0.3 s a second later (slow enough to
    stay fixed bed). With ``after_s`` just past a start this is a tracer still sliding at
    the bottom of the layer as it is buried: the azimuth crosses 0 upward a second time.
    """
    def ramp(u):
        u = np.clip(u, 0.0, 1.0)
        return u * u * (3 - 2 * u)

    t = k.t_s
    lag = np.zeros(t.size)
    for ts in starts_s:
        lag += angle_rad * ramp((t - ts - after_s) / 0.028) * (1 - ramp((t - ts - 1.0) / 0.3))
    c, s = np.cos(lag), np.sin(lag)
    y, z = k.positions_m[:, 1].copy(), k.positions_m[:, 2].copy()
    k.positions_m[:, 1] = c * y + s * z
    k.positions_m[:, 2] = -s * y + c * z
    return k


def test_burial_slide_does_not_split_a_circulation():
    """A start that re-crosses 0 while the tracer is buried counts once, at the last
    crossing (the one the climb follows). Before the re-arm rule this track gave a 0.067 s
    "complete" circulation (as the demo's 4 ms DEM paths did: 0.070 and 0.238 s)."""
    k = kinematic_track(6, sample_rate_hz=250.0)
    starts = k.truth["start_time_s"].to_numpy()
    lag_rad = np.radians(6.0)
    _slid_back(k, starts[3:4], lag_rad, after_s=0.012)
    table = track_circulations(k.to_track()).table
    comp = table[table["status"] == "complete"]
    assert len(comp) == len(k.truth)
    assert comp["period_s"].min() > 1.5
    moved = np.abs(comp["start_time_s"].to_numpy() - starts)
    # every start where it was, but the slid one: at the re-crossing, lag / omega later
    shift_s = lag_rad / k.meta.omega_rad_s
    assert np.all(np.delete(moved, 3) < 1e-3)
    assert abs(moved[3] - shift_s) < 0.01
    # the rule is what makes it: no re-arm angle gives the short one back
    bare = track_circulations(k.to_track(), CirculationOptions(start_rearm_rad=0.0)).table
    assert bare.loc[bare["status"] == "complete", "period_s"].min() < 0.1


def test_missed_start_found_when_every_circulation_has_two_passes():
    """Class flicker gives every circulation two passes (a 3 degree slide 0.1 s after
    each start), so no single-pass period exists to compare with; a start hidden by
    noise is still flagged, because the tracer climbed the bed twice in one circulation."""
    k = kinematic_track(8, sample_rate_hz=250.0)
    starts = k.truth["start_time_s"].to_numpy()
    _slid_back(k, starts, np.radians(3.0), after_s=0.1)
    near = np.abs(k.t_s - starts[4]) < 0.15
    k.positions_m[near] += np.random.default_rng(0).normal(0, 5e-3, (near.sum(), 3))
    table = track_circulations(k.to_track()).table
    assert (table["status"] == "missed_start").sum() == 1
    comp = table[table["status"] == "complete"]
    assert len(comp) == 6
    assert np.all(comp["flowing_passes"] >= 2)
    assert comp["period_s"].max() < 1.1 * k.truth["period_s"].max()


def test_rearm_angle_is_checked():
    with pytest.raises(TumblerError, match="start_rearm_rad"):
        CirculationOptions(start_rearm_rad=2.0).validate()


def reference_measures(res, smoothing_s):
    """Slow, loop-by-loop bookkeeping of the vectorised per-circulation sums."""
    t, p, bed = res.t_s, res.positions_m, res.is_bed
    flow = ~bed
    n = t.size
    dt_med = np.median(np.diff(t))
    k = max(1, int(round(0.5 * smoothing_s / dt_med))) if smoothing_s > 0 else 1
    gap = np.zeros(n, bool)
    gap[:-1] = np.diff(t) > 5 * dt_med
    both = [bool(flow[i] and flow[i + 1] and not gap[i]) for i in range(n - 1)]
    rows = []
    for j, (first, last) in enumerate(res.sample_ranges):
        time_s = length = 0.0
        passes = 0
        for i in range(first - 1, last):
            if bed[i] and flow[i + 1]:
                passes += 1
            if not both[i]:
                continue
            starts_run = i == 0 or not both[i - 1]
            ends_run = i == n - 2 or not both[i + 1]
            w = 0.5 if (starts_run or ends_run) else 1.0
            dt = t[i + 1] - t[i]
            trim = (k - 1) * (int(starts_run) + int(ends_run))
            time_s += max(w * dt - trim * dt, 0.0)
            length += w * np.linalg.norm(p[i + 1] - p[i])
        x0 = res.table["start_x_m"].iat[j]
        offsets = [(p[i, 0] - x0) * np.sign(x0) for i in range(first, last + 1)]
        best = max(offsets, key=abs)
        rows.append((time_s, length, passes, best))
    return rows


@pytest.mark.parametrize("smoothing_s", [0.0, 0.1])
def test_vectorised_sums_match_slow_reference(smoothing_s):
    k = varied_track(n=10, seed=5, sample_rate_hz=60.0, noise_m=1e-4, rng=2,
                     lost_intervals_s=[(6.0, 6.2)])
    res = track_circulations(k.to_track(), CirculationOptions(smoothing_s=smoothing_s))
    ref = reference_measures(res, smoothing_s)
    table = res.table
    assert len(ref) == len(table) >= 8
    for j, (time_s, length, passes, best) in enumerate(ref):
        assert table["flowing_time_s"].iat[j] == pytest.approx(time_s, abs=1e-12)
        assert table["path_length_m"].iat[j] == pytest.approx(length, abs=1e-12)
        assert table["flowing_passes"].iat[j] == passes
        if table["status"].iat[j] == "complete":
            disp = table["displacement_m"].iat[j]
            # the parabola refinement only ever moves the extreme sample outwards, a little
            assert abs(disp) >= abs(best) - 1e-15 or abs(table["drift_m"].iat[j]) > abs(best)
            assert abs(disp - best) < 0.5e-3


def test_noisy_track_without_smoothing_is_warned(tmp_path):
    k = kinematic_track(6, sample_rate_hz=100.0, noise_m=1.5e-3, rng=0)
    k.write(tmp_path / "noisy.h5", "tracer0")
    data = load_circulations([tmp_path / "noisy.h5"])
    assert len(data.warnings) == 1 and "--smoothing-s" in data.warnings[0]
    assert "noisy.h5" in data.warnings[0]
    clean = kinematic_track(6, sample_rate_hz=100.0)
    clean.write(tmp_path / "clean.h5", "tracer0")
    assert load_circulations([tmp_path / "clean.h5"]).warnings == []


def test_track_lost_throughout_and_too_short():
    k = kinematic_track(3, lost_intervals_s=[(-1.0, 100.0)])
    res = track_circulations(k.to_track())
    assert len(res.table) == 0 and res.t_s.size == 0
    short = kinematic_track(0, trailing_fraction=0.2)          # no start is ever seen...
    table = track_circulations(short.to_track()).table
    assert (table["status"] == "complete").sum() == 0          # ...or only a partial one


@pytest.mark.parametrize("rate_hz", [100.0, 29.97])
def test_recorded_velocities_classify_instantaneously(rate_hz):
    k = varied_track(sample_rate_hz=rate_hz, t_offset_s=0.004, velocities=True)
    with_v = track_circulations(k.to_track()).table
    without = track_circulations(k.to_track(), CirculationOptions(
        use_recorded_velocity=False)).table
    truth = k.truth
    dt = 1.0 / rate_hz
    for table in (with_v, without):
        comp = table[table["status"] == "complete"].reset_index(drop=True)
        assert len(comp) == len(truth)
        assert np.max(np.abs(comp["drift_m"] - truth["drift_m"])) < 1e-6
        assert np.max(np.abs(comp["displacement_m"] - truth["displacement_m"])) < 1e-6
    comp = with_v[with_v["status"] == "complete"].reset_index(drop=True)
    # exact classes: the entry and the exit each within half an interval on average
    err = comp["flowing_time_s"] - truth["flowing_time_s"]
    assert np.max(np.abs(err)) <= 1.0 * dt
    assert abs(np.mean(err)) <= 0.25 * dt


def test_cases_sharing_a_label_are_told_apart(tmp_path):
    for rpm in (10.0, 15.0):
        meta = kinematic_metadata(omega_rad_s=rpm * np.pi / 30, label="standard case")
        kinematic_track(3, omega_rad_s=rpm * np.pi / 30, meta=meta).write(
            tmp_path / f"r{rpm:g}.h5", "tracer0")
    same = kinematic_metadata(label="standard case")               # 15 rpm again
    kinematic_track(3, meta=same).write(tmp_path / "again.h5", "tracer0")
    data = load_circulations(sorted(tmp_path.glob("*.h5")), segments_per_case=1, rng=0)
    assert sorted(data.metadata) == ["standard case [simulation, smooth, fill 30%, 10 rpm]",
                                     "standard case [simulation, smooth, fill 30%, 15 rpm]"]
    counts = data.complete.groupby("case").size().to_dict()
    assert sorted(counts.values()) == [3, 6]
    assert set(data.tracks["case"]) == set(data.metadata) == set(data.segments)
    assert (data.circulations["label"] == data.circulations["case"]).all()


def test_alternative_tracks_are_not_pooled(tmp_path):
    k = kinematic_track(4)
    k.write(tmp_path / "x.h5", "tracer")
    k.write(tmp_path / "x.h5", "tracer.size_depth", mode="a")
    k.write(tmp_path / "x.h5", "other", mode="a")
    data = load_circulations([tmp_path / "x.h5"])
    assert (data.complete["track"] == "tracer.size_depth").sum() == 0
    assert len(data.complete) == 8                                   # tracer + other
    skipped = data.tracks.set_index("track")["skipped"]
    assert skipped["tracer.size_depth"] == "alternative of 'tracer'" and skipped["other"] == ""
    assert len(load_circulations([tmp_path / "x.h5"], include_alternatives=True).complete) == 12


def test_short_losses_are_bridged_long_ones_are_gaps():
    k = kinematic_track(6, sample_rate_hz=100.0,
                        lost_intervals_s=[(2.9, 2.915), (7.0, 7.5)])  # 2 samples; 0.5 s
    table = track_circulations(k.to_track()).table
    assert (table["status"] == "gap").sum() == 1
    assert (table["status"] == "complete").sum() == 5
