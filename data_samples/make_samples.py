"""Make the bundled sample recordings: run once, from the repository root.

    python data_samples/make_samples.py

For each wall (smooth, rough) it draws a tracer path with known truth from the
kinematic circulation model (:func:`compare.kinematic_track`: solid-body arcs in
the fixed bed, straight passes down the flowing layer with a prescribed axial
curve and drift), at the reference paper's experimental conditions (14 cm
sphere, 30 % full of 2 mm glass beads, 6.5 rpm, 3 mm tracer with a 2 mm lead
core). The per-circulation drift and curvature are drawn at random around
values like the paper's Fig. 8 (smooth: drift about 0, large curvature; rough:
drift about 4 mm poleward, smaller curvature), and the depth of each pass
varies. The path is rendered by :func:`tracking.render_stack` (cone beam, top
view, Beer-Lambert container, bed and tracer, focal-spot blur, Poisson noise,
gain and flat-field non-uniformity, 8 bit) into a zlib-compressed multi-page
TIFF with its flat and dark frames. The truth is stored beside it as a track
file, with the per-circulation truth table as CSV.

Everything is seeded: running the script again writes identical files.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

#: Sample recording settings (chosen to keep the folder a few MB): the detector
#: is cropped to the half of the tumbler where the tracer travels (x < 0), at
#: 1.2 mm pixels (0.6 mm at the axis), so the 2 mm core spans about 3.3 px.
IMAGE_SHAPE_PX = (200, 128)
PIXEL_SIZE_M = 1.2e-3
#: The tumbler centre's image (u, v) [px]: near the right edge, mid-height.
CENTRE_PX = (124.0, 99.5)
FRAME_RATE_HZ = 8.0
N_CIRCULATIONS = 5
OMEGA_RAD_S = 6.5 * 2 * math.pi / 60

CASES = {
    # wall: (seed, mean drift [m], drift sd [m], mean curvature [m], curvature sd [m])
    "smooth": (11, 0.3e-3, 1.5e-3, 7e-3, 1.5e-3),
    "rough": (12, 4.0e-3, 1.5e-3, 3.5e-3, 1.0e-3),
}


def truth_track(wall: str):
    from compare import kinematic_metadata, kinematic_track

    seed, drift, drift_sd, curv, curv_sd = CASES[wall]
    rng = np.random.default_rng(seed)
    n = N_CIRCULATIONS
    drift_m = rng.normal(drift, drift_sd, n + 1)
    curvature_m = np.abs(rng.normal(curv, curv_sd, n + 1))
    wall_gap_m = rng.uniform(2e-3, 8e-3, n + 2)
    start_x = -0.03
    # distance from the axis at each start: a gap inside the wall at that start's x
    x_starts = start_x - np.concatenate([[0.0], np.cumsum(drift_m)])
    rho = np.sqrt(0.07 ** 2 - x_starts ** 2) - wall_gap_m
    meta = kinematic_metadata(radius_m=0.07, fill_fraction=0.3, omega_rad_s=OMEGA_RAD_S)
    meta.source = "experiment"
    meta.wall_kind = wall
    meta.wall_particle_diameter_m = 2e-3 if wall == "rough" else 0.0
    meta.bed_particle_diameter_m = 2e-3
    meta.bed_particle_density_kg_m3 = 2500.0
    meta.tracer_diameter_m = 3e-3
    meta.tracer_density_kg_m3 = 2500.0
    meta.label = f"{wall} wall, sample recording (truth)"
    meta.producer = "data_samples/make_samples.py (kinematic model)"
    return kinematic_track(n, radius_m=0.07, fill_fraction=0.3, omega_rad_s=OMEGA_RAD_S,
                           start_x_m=start_x, start_rho_m=rho, drift_m=drift_m,
                           curvature_m=curvature_m, flow_speed_m_s=0.15,
                           sample_rate_hz=FRAME_RATE_HZ, lead_in_rad=0.3,
                           trailing_fraction=0.3, meta=meta, rng=rng)


def geometry_text(wall: str) -> str:
    from tracking.geometry import paper_like_geometry

    g = paper_like_geometry(IMAGE_SHAPE_PX, omega_rad_s=OMEGA_RAD_S,
                            frame_rate_hz=FRAME_RATE_HZ, pixel_size_m=PIXEL_SIZE_M,
                            centre_px=CENTRE_PX)
    # the renderer's frames are instantaneous exposures: say so, or the tracker assumes a
    # frame-long exposure and dates each sample half a frame late
    g = g.replace(exposure_s=0.0)
    g = g.replace(case={"wall_kind": wall, "wall_particle_diameter_m":
                        2e-3 if wall == "rough" else 0.0, "fill_fraction": 0.3,
                        "bed_particle_diameter_m": 2e-3, "bed_particle_density_kg_m3": 2500.0,
                        "tracer_density_kg_m3": 2500.0,
                        "label": f"{wall} wall, sample recording"})
    return g.to_toml()


def make(wall: str):
    from tracking import render_stack
    from tracking.forward import RenderSettings
    from tracking.geometry import Geometry
    from tumblerlab.trackfile import write_track

    truth = truth_track(wall)
    text = geometry_text(wall)
    (HERE / f"geometry_{wall}.toml").write_text(text)
    geometry = Geometry.from_toml_text(text, f"geometry_{wall}.toml")
    truth_path = HERE / f"truth_{wall}.h5"
    write_track(truth_path, "tracer", truth.columns(), truth.meta)
    truth.truth.to_csv(HERE / f"truth_{wall}_circulations.csv", index=False,
                       float_format="%.9g")
    path = np.column_stack([truth.t_s, truth.positions_m])
    settings = RenderSettings(bit_depth=8, photons_per_pixel=2.0e4)
    render_stack(path, geometry, HERE / f"xray_{wall}.tif", settings=settings,
                 rng=CASES[wall][0], compression="zlib", progress=True)
    return len(path)


if __name__ == "__main__":
    for wall in CASES:
        n = make(wall)
        print(f"{wall}: {n} frames")
    total = sum(p.stat().st_size for p in HERE.iterdir() if p.is_file())
    print(f"data_samples/: {total / 1e6:.2f} MB in all")
