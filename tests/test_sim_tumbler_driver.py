"""The tumbler driver (settle -> rotate -> output -> checkpoint/resume) on a stand-in engine.

The stand-in implements the engine contract (sim.engine.Engine & co.) with
plain numpy, frictionless, for a few dozen particles: it lets these tests check
the driver -- schedules, output layout, track metadata, checkpoint and
bit-for-bit resume -- independently of the real engine, whose physics is
tested in test_sim_tumbler_physics.py.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

from sim.checkpoint import DIGEST_ATTR, checkpoint_path, content_digest, load_checkpoint
from sim.output import read_diagnostics, read_results, read_snapshot
from sim.scene import parse_scene
from sim.state import RunState
from sim.tumbler import run_scene
from tumblerlab.errors import TumblerError
from tumblerlab.trackfile import iter_tracks, list_tracks, read_track


class FakeLaw:
    def __init__(self, t_c_s, restitution, mu_particle, mu_wall, ks_over_kn):
        self.t_c_s = t_c_s
        self.gamma_n = math.log(restitution) / t_c_s

    def normal_stiffness(self, m_eff):
        return m_eff * ((math.pi / self.t_c_s) ** 2 + self.gamma_n ** 2)


class FakeSphereWall:
    def __init__(self, radius_m, omega_rad_s):
        self.radius_m, self.omega_rad_s = radius_m, omega_rad_s


class FakeParticleWall:
    def __init__(self, centres_m, radii_m, omega_rad_s):
        self.centres_m = np.asarray(centres_m, float)
        self.radii_m = np.asarray(radii_m, float)
        self.omega_rad_s = omega_rad_s


class FakeEngine:
    """Frictionless spring-dashpot DEM, O(N^2), semi-implicit Euler."""

    def __init__(self, positions_m, velocities_m_s, radii_m, densities_kg_m3, law, dt_s,
                 gravity_m_s2=(0.0, 0.0, -9.81), walls=(), angular_velocities_rad_s=None,
                 threads=None, skin_m=None, time_s=0.0):
        self.x = np.array(positions_m, float)
        self.v = np.array(velocities_m_s, float)
        self.r = np.array(radii_m, float)
        self.m = 4 / 3 * np.pi * self.r ** 3 * np.asarray(densities_kg_m3, float)
        self.w = np.zeros_like(self.x) if angular_velocities_rad_s is None else \
            np.array(angular_velocities_rad_s, float)
        self.law, self.dt, self.g = law, dt_s, np.asarray(gravity_m_s2, float)
        self.walls = walls
        self.time_s, self.step_count = float(time_s), 0
        self._overlap = 0.0
        self._contacts = 0

    def _forces(self):
        x, v, r, m = self.x, self.v, self.r, self.m
        f = m[:, None] * self.g
        d = x[:, None, :] - x[None, :, :]
        dist = np.linalg.norm(d, axis=2) + np.eye(len(x))
        overlap = r[:, None] + r[None, :] - dist
        np.fill_diagonal(overlap, -1)
        i, j = np.nonzero(overlap > 0)
        self._contacts = len(i) // 2
        self._overlap = float(np.max(overlap[i, j] / (2 * np.minimum(r[i], r[j])), initial=0))
        if len(i):
            n = d[i, j] / dist[i, j][:, None]
            meff = m[i] * m[j] / (m[i] + m[j])
            vn = np.einsum("ij,ij->i", v[i] - v[j], n)
            fn = self.law.normal_stiffness(meff) * overlap[i, j] + 2 * self.law.gamma_n * meff * vn
            np.add.at(f, i, fn[:, None] * n)
        for wall in self.walls:
            if isinstance(wall, FakeSphereWall):
                rr = np.linalg.norm(x, axis=1)
                ov = rr + r - wall.radius_m
                k = ov > 0
                if np.any(k):
                    n = -x[k] / rr[k][:, None]
                    vw = np.zeros((k.sum(), 3))
                    vw[:, 1] = -wall.omega_rad_s * x[k, 2]
                    vw[:, 2] = wall.omega_rad_s * x[k, 1]
                    vn = np.einsum("ij,ij->i", v[k] - vw, n)
                    fn = self.law.normal_stiffness(m[k]) * ov[k] + 2 * self.law.gamma_n * m[k] * vn
                    f[k] += fn[:, None] * n
                    self._overlap = max(self._overlap, float(np.max(ov[k] / (2 * r[k]))))
        return f

    def run(self, n_steps):
        for _ in range(int(n_steps)):
            self.v += self._forces() / self.m[:, None] * self.dt
            self.x += self.v * self.dt
            self.step_count += 1
            self.time_s += self.dt

    positions_m = property(lambda self: self.x.copy())
    velocities_m_s = property(lambda self: self.v.copy())
    angular_velocities_rad_s = property(lambda self: self.w.copy())
    radii_m = property(lambda self: self.r.copy())
    masses_kg = property(lambda self: self.m.copy())

    def kinetic_energy_j(self):
        return 0.5 * float(np.sum(self.m * np.sum(self.v ** 2, axis=1)))

    def max_overlap_ratio(self):
        return self._overlap

    def n_contacts(self):
        return self._contacts

    timings_s = {}

    def get_state(self):
        return {"x": self.x.copy(), "v": self.v.copy(), "w": self.w.copy(), "r": self.r.copy(),
                "m": self.m.copy(), "dt": self.dt, "g": self.g.copy(), "time_s": self.time_s,
                "step_count": self.step_count}

    @classmethod
    def from_state(cls, state, law, walls, threads=None):
        eng = cls.__new__(cls)
        eng.x, eng.v, eng.w = state["x"].copy(), state["v"].copy(), state["w"].copy()
        eng.r, eng.m, eng.dt, eng.g = state["r"].copy(), state["m"].copy(), state["dt"], state["g"]
        eng.law, eng.walls = law, walls
        eng.time_s, eng.step_count = state["time_s"], state["step_count"]
        eng._overlap, eng._contacts = 0.0, 0
        return eng


FAKE = SimpleNamespace(Engine=FakeEngine, ContactLaw=FakeLaw, SphereWall=FakeSphereWall,
                       ParticleWall=FakeParticleWall)

TINY = """
seed = 7
title = "tiny"
[tumbler]
radius_m = 0.02
fill_fraction = 0.15
rpm = 30.0
[bed]
diameter_m = 0.004
[contact]
collision_time_s = 0.005
mu_particle = 0.0
mu_wall = 0.0
[time]
duration_s = 0.2
[settle]
rms_speed_m_s = 0.05
check_interval_s = 0.01
max_duration_s = 0.3
[steady]
window_s = 0.05
[output]
tracer_interval_s = 0.002
bed_track_fraction = 0.25
bed_track_interval_s = 0.01
snapshot_interval_s = 0.1
diagnostics_interval_s = 0.005
[[tracer]]
name = "tracer0"
diameter_m = 0.005
[[tracer]]
name = "tracerB"
diameter_m = 0.003
density_kg_m3 = 2000.0
start_position_m = [0.0, 0.0, -0.012]
"""


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("run") / "run.h5"
    scene = parse_scene(TINY, "tiny.toml")
    result = run_scene(scene, path, api=FAKE, progress=False)
    return path, result, scene


def test_run_finishes_and_writes_tracks_readable_by_trackfile(tiny_run):
    path, result, scene = tiny_run
    assert result.status == "finished"
    names = list_tracks(path)
    assert "tracer0" in names and "tracerB" in names
    bed = [n for n in names if n.startswith("bed_")]
    assert len(bed) == round(0.25 * result.results["n_bed"])
    tr = read_track(path, "tracer0")
    # 0.2 s at 2 ms: samples at t = 0, 0.002, ..., 0.2
    assert len(tr.data) == 101
    assert np.allclose(np.diff(tr.data["t"]), 0.002)
    assert tr.meta.source == "simulation" and tr.meta.producer == "tumblerlab.sim"
    assert tr.meta.tracer_diameter_m == 0.005
    assert tr.meta.omega_rad_s == pytest.approx(math.pi)
    assert "[tumbler]" in tr.meta.config_text
    trb = read_track(path, "tracerB")
    assert trb.meta.tracer_density_kg_m3 == 2000.0 and trb.meta.tracer_diameter_m == 0.003
    # tracer B starts where the scene put it
    assert np.allclose(trb.data[["x", "y", "z"]].to_numpy()[0], [0, 0, -0.012])
    for track in iter_tracks(path):
        xyz = track.data[["x", "y", "z"]].to_numpy()
        assert np.all(np.linalg.norm(xyz, axis=1) < 0.02)
    bt = read_track(path, bed[0])
    assert len(bt.data) == 21
    with h5py.File(path, "r") as f:   # chunks sized to the run, not 4096 rows per column
        assert f["sets"]["beds"]["t"].chunks == (64,)
        assert f["sets"]["tracers"]["t"].chunks == (101,)
        assert f["sets"]["beds"]["x"].shape == (21, len(bed))     # one dataset per column
        assert len(f["tracks"]) == 0
    assert bt.meta.tracer_diameter_m == pytest.approx(2 * read_snapshot(path, 0)["radii_m"][
        bt.meta.extra["particle_id"]])


def test_output_holds_scene_diagnostics_snapshots_provenance(tiny_run):
    path, result, scene = tiny_run
    with h5py.File(path, "r") as f:
        toml_text = f["sim"].attrs["scene_toml"]
        prov = dict(f["sim"]["provenance"].attrs)
        snaps = f["sim"]["snapshots"]
        assert snaps["positions_m"].shape[0] == 3  # t = 0, 0.1, 0.2
        assert snaps["positions_m"].shape[1] == result.results["n_bed"] + 2
    resolved = parse_scene(toml_text)
    assert resolved.tumbler.radius_m == 0.02 and resolved.seed == 7
    assert prov["producer"] == "tumblerlab.sim" and "numba" in prov
    diag = read_diagnostics(path)
    assert len(diag) == 41 and set(diag["phase"]) == {1}
    assert np.all(diag["kinetic_energy_j"] >= 0) and np.all(diag["n_contacts"] >= 0)
    res = read_results(path)
    assert res["settle"]["duration_s"] >= math.sqrt(4 * 0.02 / 9.81) - 1e-9
    assert 0 < res["settle"]["fill_fraction_reached"] < 0.5
    assert res["n_bed_nominal"] >= res["n_bed"]
    snap = read_snapshot(path, 2)
    tr = read_track(path, "tracer0")
    row = int(tr.meta.extra["particle_id"])
    assert np.array_equal(snap["positions_m"][row], tr.data[["x", "y", "z"]].to_numpy()[-1])


def test_interrupted_run_resumes_bit_for_bit(tiny_run, tmp_path):
    path_full, _, _ = tiny_run
    path = tmp_path / "cut.h5"
    scene = parse_scene(TINY, "tiny.toml")
    scene.checkpoint.interval_wall_s = 1e-6   # checkpoint at every chunk
    first = run_scene(scene, path, api=FAKE, progress=False, stop_after_wall_s=0.0)
    assert first.status == "interrupted"
    engine_state, state = load_checkpoint(checkpoint_path(path))
    assert state.phase in ("settle", "rotate")
    n_resumes = 0
    for k in range(60):   # keep interrupting, a little later each time, until it finishes
        again = parse_scene(TINY, "tiny.toml")
        again.checkpoint.interval_wall_s = 1e-6
        res = run_scene(again, path, api=FAKE, progress=False, resume=True,
                        stop_after_wall_s=0.2 * (1 + k))
        n_resumes += 1
        if res.status == "finished":
            break
    assert res.status == "finished" and n_resumes >= 2
    for name in ("tracer0", "tracerB"):
        a = read_track(path_full, name).data
        b = read_track(path, name).data
        assert a.shape == b.shape
        assert np.array_equal(a.to_numpy(), b.to_numpy())
    assert len(read_diagnostics(path)) == len(read_diagnostics(path_full))


def test_resume_refuses_another_scene_and_extends_duration(tiny_run, tmp_path):
    path, _, _ = tiny_run
    import shutil

    copy = tmp_path / "copy.h5"
    shutil.copy(path, copy)
    shutil.copy(checkpoint_path(path), checkpoint_path(copy))
    other = parse_scene(TINY.replace("seed = 7", "seed = 8"), "other.toml")
    with pytest.raises(TumblerError, match="different scene"):
        run_scene(other, copy, api=FAKE, progress=False, resume=True)
    longer = run_scene(parse_scene(TINY, "tiny.toml"), copy, api=FAKE, progress=False,
                       resume=True, duration_s=0.25)
    assert longer.status == "finished"
    tr = read_track(copy, "tracer0")
    assert len(tr.data) == 126 and tr.data["t"].iloc[-1] == pytest.approx(0.25)


def _rewrite_scene_key(ckpt, change):
    """Replace the scene key stored in a checkpoint by ``change(key)`` (as an older
    tumblerlab would have written it: the content checksum is recomputed)."""
    with h5py.File(ckpt, "r+") as f:
        state = RunState.read(f["run"], str(ckpt))
        state.scene_key = change(state.scene_key)
        del f["run"]
        state.write(f.create_group("run"))
        f.attrs[DIGEST_ATTR] = content_digest(f)


def test_resume_accepts_a_checkpoint_from_before_a_new_scene_option(tiny_run, tmp_path):
    """A key written before an option existed means its default, not another scene."""
    import shutil

    path, _, _ = tiny_run
    copy = tmp_path / "old.h5"
    shutil.copy(path, copy)
    shutil.copy(checkpoint_path(path), checkpoint_path(copy))
    _, state = load_checkpoint(checkpoint_path(copy))
    assert "allow_large_time_step" in state.scene_key
    _rewrite_scene_key(checkpoint_path(copy), lambda key: "\n".join(
        line for line in key.splitlines() if not line.startswith("allow_large_time_step")))
    longer = run_scene(parse_scene(TINY, "tiny.toml"), copy, api=FAKE, progress=False,
                       resume=True, duration_s=0.25)
    assert longer.status == "finished"
    # ... but an explicit non-default value of that option is another scene
    shutil.copy(path, copy)
    shutil.copy(checkpoint_path(path), checkpoint_path(copy))
    _rewrite_scene_key(checkpoint_path(copy), lambda key: key.replace(
        "allow_large_time_step = false", "allow_large_time_step = true"))
    with pytest.raises(TumblerError, match="different scene"):
        run_scene(parse_scene(TINY, "tiny.toml"), copy, api=FAKE, progress=False, resume=True)


def test_resume_ignores_the_title_and_keys_written_with_one(tiny_run, tmp_path):
    """A retitled scene is the same physics; a checkpoint keyed with another title resumes."""
    import shutil

    path, _, _ = tiny_run
    copy = tmp_path / "retitled.h5"
    shutil.copy(path, copy)
    shutil.copy(checkpoint_path(path), checkpoint_path(copy))
    _, state = load_checkpoint(checkpoint_path(copy))
    assert 'title = ""' in state.scene_key
    _rewrite_scene_key(checkpoint_path(copy), lambda key: key.replace(
        'title = ""', 'title = "an old title"'))
    retitled = parse_scene(TINY.replace('title = "tiny"', 'title = "a new title"'),
                           "retitled.toml")
    longer = run_scene(retitled, copy, api=FAKE, progress=False, resume=True,
                       duration_s=0.25)
    assert longer.status == "finished"
    assert len(read_track(copy, "tracer0").data) == 126


def test_resume_without_checkpoint_is_a_user_error(tmp_path):
    with pytest.raises(TumblerError, match="no checkpoint"):
        run_scene(parse_scene(TINY, "tiny.toml"), tmp_path / "none.h5", api=FAKE,
                  progress=False, resume=True)


def test_rough_walls_are_the_monolayer_and_a_backing_shell():
    from sim.tumbler import make_walls, wall_centres

    scene = parse_scene(
        TINY.replace("[bed]", '[wall]\nkind = "rough"\nparticle_diameter_m = 0.003\n[bed]'),
        "rough.toml")
    walls = make_walls(scene, 1.5, FAKE)
    assert isinstance(walls[0], FakeParticleWall) and isinstance(walls[1], FakeSphereWall)
    assert walls[1].radius_m == pytest.approx(0.02 + 0.003) and walls[1].omega_rad_s == 1.5
    c = wall_centres(scene)
    assert np.allclose(np.linalg.norm(walls[0].centres_m, axis=1), 0.02 + 0.0015)
    assert np.array_equal(walls[0].centres_m, c) and np.all(walls[0].radii_m == 0.0015)
    scene.wall.backing_shell = False
    assert len(make_walls(scene, 1.5, FAKE)) == 1
    smooth = parse_scene(TINY, "tiny.toml")
    (sphere,) = make_walls(smooth, 0.0, FAKE)
    assert sphere.radius_m == 0.02 and sphere.omega_rad_s == 0.0


def test_checkpoint_round_trips_large_states_exactly(tmp_path):
    from sim.checkpoint import save_checkpoint

    rng = np.random.default_rng(0)
    engine = {"pos": rng.normal(size=(70_000, 3)), "perm": np.arange(70_000, dtype=np.int64),
              "step_count": 12, "time0_s": 0.1, "frictional": True, "name": "x", "none": None,
              "scalar": np.float64(2.5)}
    state = RunState(scene_key="seed = 1\n", phase="rotate", step=7, settle_steps=300,
                     settled=True, radii_m=rng.uniform(size=70_000),
                     densities_kg_m3=np.full(70_000, 1308.0),
                     tracer_rows=np.array([0, 1]), bed_track_ids=np.array([5, 9]),
                     steady={"windows": [[0.5, 1e-3, 0.4]]}, counts={"diagnostics": 3},
                     results={"n_bed": 69_998, "x": 0.1 + 0.2}, threads=None)
    path = tmp_path / "c.h5"
    save_checkpoint(path, engine, state)
    e2, s2 = load_checkpoint(path)
    assert np.array_equal(e2["pos"], engine["pos"]) and e2["perm"].dtype == np.int64
    assert e2["step_count"] == 12 and isinstance(e2["step_count"], int)
    assert e2["time0_s"] == 0.1 and e2["frictional"] is True and e2["name"] == "x"
    assert e2["none"] is None and e2["scalar"] == 2.5
    assert np.array_equal(s2.radii_m, state.radii_m) and s2.tracer_rows.dtype == np.int64
    assert s2.results["x"] == 0.1 + 0.2 and s2.step == 7 and s2.settle_steps == 300
    assert s2.steady == state.steady and s2.counts == state.counts and s2.threads is None
    assert list(s2.bed_track_ids) == [5, 9] and s2.phase == "rotate" and s2.settled is True


def test_every_sim_dataset_has_a_checksum_and_a_flipped_bit_is_refused(tiny_run, tmp_path):
    """/sim datasets carry fletcher32 as the tracks do (issue 23): a bit flipped in the
    stored diagnostics or a snapshot is refused in one line naming file and dataset."""
    path = tiny_run[0]
    with h5py.File(path, "r") as f:
        datasets = []
        f["sim"].visititems(lambda name, node: datasets.append(node)
                            if isinstance(node, h5py.Dataset) else None)
        assert {d.name for d in datasets} >= {"/sim/diagnostics/t_s", "/sim/particles/radii_m",
                                               "/sim/snapshots/positions_m"}
        assert all(d.fletcher32 for d in datasets), [d.name for d in datasets
                                                     if not d.fletcher32]
        offsets = {name: f[name].id.get_chunk_info(0).byte_offset + 8
                   for name in ("sim/diagnostics/kinetic_energy_j",
                                "sim/snapshots/positions_m")}
    for name, offset in offsets.items():
        copy = tmp_path / "copy.h5"
        copy.write_bytes(path.read_bytes())
        with open(copy, "r+b") as fh:
            fh.seek(offset)
            b = fh.read(1)
            fh.seek(offset)
            fh.write(bytes([b[0] ^ 0x01]))
        read = read_diagnostics if "diagnostics" in name else \
            (lambda p: read_snapshot(p, 0))
        with pytest.raises(TumblerError) as exc:
            read(copy)
        msg = str(exc.value)
        assert msg.startswith(f"{copy}: dataset /{name}: file damaged") and "\n" not in msg
    read_diagnostics(path)                       # the intact file reads
    read_snapshot(path, 0)
