#!/usr/bin/env python3
"""Fit the radar simulator's rendering parameters to the real Oxford radar on the real lidar map.

The real sample in ../shared/data/oxford-radar-sample is a co-registered radar + lidar pair with
ground truth. The script reads it as a session (converted into a temporary folder, or `--session`
for one converted already), builds the simulator's scene from its lidar (`sim.realism`), runs the
simulator's radar geometry (stages 1-3) at the real radar poses once, and fits the rendering
parameters FITTED inside physical BOUNDS with Nelder-Mead on common random numbers against what
`sim.realism.compare` measures: the BEV correlation of rendered and real scans, the noise floor
per range band, intensity percentiles and range profile within the lidar's reach, the azimuth
blur of point returns and the speckle's spread; with a penalty unless surface returns stand at
least 25 dB above the noise (a fit must not hide the scene in noise). It writes the result into
radar_lidar_loc/sim/presets/radar_model.yaml (the file the simulator reads).

The real scans are calibration data for the simulator's physics only: no localizer threshold and
no network is tuned or trained on them.

Usage: .venv/bin/python scripts/calibrate_radar.py [--data DIR | --session S] [--start YAML] [--iters N] [--dry-run]
       .venv/bin/python scripts/calibrate_radar.py --images docs   (side-by-side PNGs and world maps only)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import textwrap
from pathlib import Path

import numpy as np
import yaml
from scipy.optimize import minimize

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from radar_lidar_loc.radar import PolarScan  # noqa: E402
from radar_lidar_loc.sample_data import OXFORD_SAMPLE  # noqa: E402
from radar_lidar_loc.sim import realism  # noqa: E402
from radar_lidar_loc.sim.radar_model import MODEL_FILE, RadarRenderer, load_radar_model  # noqa: E402
from radar_lidar_loc.sim.samples import SampleGenerator  # noqa: E402

DEFAULT_DATA = OXFORD_SAMPLE
FITTED = ("gain_db", "noise_db", "noise_near_db", "noise_decay_m", "span_db", "range_exponent", "near_fade_m",
          "beam_azimuth_fwhm_deg", "skirt_db", "skirt_length_m", "fill_in_level", "penetration_m", "ghost_mirror_db")
# Of FITTED, these act in stages 1-3 too (the geometry is recomputed when they change).
GEOMETRY = ("beam_azimuth_fwhm_deg", "fill_in_level", "penetration_m", "ghost_mirror_db")
# Physical bounds of the fitted parameters (a fit that runs to a bound is reported).
# range_exponent below 2: the FMCW receiver's IF high-pass filter raises far ranges (the beat
# frequency grows with range), so a real Navtech's net fall-off is flatter than the radar equation's.
# near_fade_m: the sensitivity-time control that dims the first tens of metres.
# beam_azimuth_fwhm_deg: the CTS350-X antenna's 1.8 deg, widened by the rotation during each
# azimuth's integration (0.9 deg) and the pattern's shape; no pencil beam, no fan.
# fill_in_level: how much of a full cosec^2 fill-in the elevation pattern has below the main lobe.
# span_db: dB from detector output 0 to 1; the data sheet does not state it (the fit ran to an
# earlier 90 dB bound).
# penetration_m: depth of the returns from just behind rough facades (recessed windows, balconies).
# ghost_mirror_db: the facade-mirror multipath path's level.
BOUNDS = {"gain_db": (40.0, 80.0), "noise_db": (-8.0, 10.0), "noise_near_db": (-10.0, 15.0),
          "noise_decay_m": (10.0, 400.0), "span_db": (60.0, 120.0), "range_exponent": (0.5, 2.5),
          "near_fade_m": (1.0, 30.0), "beam_azimuth_fwhm_deg": (1.5, 2.6), "skirt_db": (-50.0, -20.0),
          "skirt_length_m": (2.0, 60.0), "fill_in_level": (0.05, 1.0), "penetration_m": (0.1, 3.0),
          "ghost_mirror_db": (-30.0, -6.0)}
STEPS = {"gain_db": 3.0, "noise_db": 1.0, "noise_near_db": 1.5, "noise_decay_m": 40.0, "span_db": 8.0,
         "range_exponent": 0.15, "near_fade_m": 3.0, "beam_azimuth_fwhm_deg": 0.2, "skirt_db": 4.0,
         "skirt_length_m": 10.0, "fill_in_level": -0.2, "penetration_m": 0.6, "ghost_mirror_db": 4.0}
CALIBRATION_SEED = 11
FIT_STATS = ("intensity", "noise_floor", "speckle", "azimuth_blur", "behind_first_hit", "radial_streaks")
MIN_CONTRAST_DB = 25.0


def loss(result: dict) -> float:
    """The gap `realism.compare` measures, as one number (0 = rendered equals real)."""
    def pair(name):
        return result[name]["real"], result[name]["rendered"]

    real, ren = pair("intensity")
    pct = sum(np.log(max(ren[k], 1e-4) / real[k]) ** 2 for k in ("p50", "p90", "p99"))
    shape = 2.0 * (1.0 - result["range_profile"]["correlation_within_stats_range"])
    objects = 2.0 * sum(np.log(max(v["rendered"], 1e-4) / max(v["real"], 1e-4)) ** 2
                        for v in result["object_returns"].values() if v["samples"])
    real, ren = pair("noise_floor")
    floor = sum(((ren[b]["low80_mean"] - real[b]["low80_mean"]) / 0.006) ** 2 * 0.25 +
                ((ren[b]["zero_fraction"] - real[b]["zero_fraction"]) / 0.05) ** 2 * 0.25 for b in real)
    real, ren = pair("azimuth_blur")
    blur = ((ren["width_3db_deg"] - real["width_3db_deg"]) / 0.3) ** 2 + \
        ((ren["width_10db_deg"] - real["width_10db_deg"]) / 0.6) ** 2
    real, ren = pair("speckle")
    grain = ((ren["nonzero_std"] - real["nonzero_std"]) / 0.004) ** 2 * 0.25
    real, ren = pair("radial_streaks")
    streaks = ((ren["saturated_rows"] - real["saturated_rows"]) / 0.01) ** 2 + \
        ((ren["streak_contrast"] - real["streak_contrast"]) / 0.015) ** 2
    real, ren = pair("behind_first_hit")
    behind = ((ren["second_hit_fraction"] - real["second_hit_fraction"]) / 0.05) ** 2 + \
        ((ren["excess_behind_mean"] - real["excess_behind_mean"]) / 0.01) ** 2
    bev = 10.0 * (1.0 - result["bev_correlation"]["mean"])
    return float(pct + shape + objects + floor + blur + grain + streaks + behind + bev)


def surface_contrast_db(scenes: list, params, model) -> float:
    """Median dB by which object returns (the strongest 2% of samples holding signal) stand
    above the local noise, before speckle: a fit that hides the scene in noise shows here."""
    ren = RadarRenderer(params, model, bank_seed=CALIBRATION_SEED)
    vals = []
    for sc in scenes:
        g = sc.geometry
        sig = g.power * (10 ** (model.gain_db / 10) * ren._loss[: g.power.shape[1]])[None, :]
        snr = sig / ren._noise[None, : g.power.shape[1]]
        s = snr[g.power > 0]
        if len(s):
            vals.append(np.percentile(s, 98))
    return float(10 * np.log10(np.median(vals))) if vals else float("nan")


def write_images(out: Path, data_dir: Path) -> None:
    """docs PNGs: real vs simulated urban scan (polar, Cartesian) and one map per world preset."""
    import cv2

    from radar_lidar_loc.sim import materials as M
    from radar_lidar_loc.sim.presets import PRESETS
    from radar_lidar_loc.sim.world import World

    out.mkdir(parents=True, exist_ok=True)
    real = PolarScan.from_oxford_png(sorted((data_dir / "radar").glob("*.png"))[3])
    gen = SampleGenerator("urban", 21)
    rng = np.random.default_rng(3)
    sim = gen.radar_scan(gen.random_road_pose(rng), (8.0, 0.0, 0.0), rng=rng)

    def u8(x):  # display gain: 0.45 -> white (the real sensor saturates at 0.53)
        return (np.clip(x / 0.45, 0, 1) * 255).astype(np.uint8)

    def label(img, text):
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        cv2.putText(img, text, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 200, 255), 2)
        return img

    pol = [label(u8(s.intensities[:, :1600]), t) for s, t in ((real, "real Oxford (0-69 m)"),
                                                              (sim, "simulated urban (0-69 m)"))]
    cv2.imwrite(str(out / "sim_real_vs_sim_polar.png"), np.vstack([pol[0], np.full((6, 1600, 3), 255, np.uint8), pol[1]]))
    car = [label(u8(s.to_cartesian(0.25, 501)), t) for s, t in ((real, "real Oxford, 125 m x 125 m"),
                                                                (sim, "simulated urban"))]
    cv2.imwrite(str(out / "sim_real_vs_sim_cartesian.png"), np.hstack([car[0], np.full((501, 6, 3), 255, np.uint8), car[1]]))
    colours = {M.BUILDING: (120, 120, 200), M.WALL: (60, 60, 160), M.FENCE: (0, 160, 220), M.FOLIAGE: (40, 160, 40),
               M.TRUNK: (20, 80, 20), M.POLE: (255, 255, 255), M.KERB: (90, 90, 90), M.SIGN: (255, 255, 0)}
    for name in PRESETS:
        w = World.generate(name, 0)
        step = max(1, int(round(1.0 / w.resolution_m)))  # 1 m per pixel
        g = cv2.resize(w.ground_material.astype(np.uint8), (w.material.shape[1] // step, w.material.shape[0] // step),
                       interpolation=cv2.INTER_NEAREST)
        ground = np.array([(70, 70, 70), (150, 150, 150), (60, 110, 60), (140, 90, 30)], np.uint8)
        img = ground[g]
        mat = w.material[::step, ::step]
        for m_id, col in colours.items():
            img[mat == m_id] = col
        cv2.imwrite(str(out / f"world_{name}.png"), cv2.resize(np.flipud(img), (1000, 1000),
                                                               interpolation=cv2.INTER_AREA))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="Oxford sequence folder with radar and lidar")
    ap.add_argument("--session", type=Path, help="a converted session of it instead (rll convert oxford)")
    ap.add_argument("--start", type=Path, help="radar model YAML the fit starts from (default: the calibrated one)")
    ap.add_argument("--iters", type=int, default=250)
    ap.add_argument("--dry-run", action="store_true", help="print the fit, do not write the YAML")
    ap.add_argument("--out", type=Path, default=MODEL_FILE, help="YAML to write (default: the simulator's)")
    ap.add_argument("--images", type=Path, help="only write the docs PNGs into this directory")
    args = ap.parse_args()
    if args.images is not None:
        write_images(args.images, args.data)
        return 0
    from radar_lidar_loc.datasets.session import TOPIC_GT, TOPIC_LIDAR, TOPIC_RADAR, Session

    base = load_radar_model(args.start)
    cfg = realism.CompareConfig()
    x0 = np.array([getattr(base, k) for k in FITTED], dtype=np.float64)

    def model_of(x):
        vals = {k: float(np.clip(v, *BOUNDS[k])) for k, v in zip(FITTED, x.tolist(), strict=True)}
        return dataclasses.replace(base, **vals)

    with realism.real_session(args.session or args.data) as path, \
            Session(path, require=[TOPIC_LIDAR, TOPIC_GT, TOPIC_RADAR]) as session:
        lworld = realism.LidarWorld.from_session(session, progress=True)
        scenes = realism.scan_scenes(session, lworld, base)
        params = session.info.radar

        real_cache: dict = {}
        scenes_of: dict[tuple, list] = {}

        def scenes_for(m):
            key = tuple(getattr(m, k) for k in GEOMETRY)
            if key not in scenes_of:
                scenes_of.clear()  # one geometry at a time: a fit moves on
                scenes_of[key] = realism.scan_scenes(session, lworld, m)
            return scenes_of[key]

        def measured(m):
            return realism.compare(realism.render(scenes_for(m), params, m, CALIBRATION_SEED), None, cfg,
                                   statistics=FIT_STATS, real_cache=real_cache)

        def objective(x):
            m = model_of(x)
            short = max(0.0, MIN_CONTRAST_DB - surface_contrast_db(scenes_for(m), params, m))
            return loss(measured(m)) + (short / 5.0) ** 2

        print(f"start: loss {objective(x0):.4f}")
        res = minimize(objective, x0, method="Nelder-Mead",
                       options={"maxiter": args.iters, "xatol": 0.02, "fatol": 1e-4,
                                "initial_simplex": np.vstack([x0, x0 + np.diag([STEPS[k] for k in FITTED])])})
        fitted = model_of(res.x)
        before, after = measured(base), measured(fitted)
        scenes = scenes_for(fitted)
    for name, r in (("before", before), ("after", after)):
        print(f"{name:6s} loss {loss(r):.4f}  BEV correlation {r['bev_correlation']['mean']:.4f}")
    print("loss", round(res.fun, 5), "params", {k: round(getattr(fitted, k), 3) for k in FITTED})
    at_bound = [k for k in FITTED if min(abs(getattr(fitted, k) - b) for b in BOUNDS[k]) < 1e-3]
    if at_bound:
        print("warning: fit ran to a bound for", ", ".join(at_bound))
    contrast = surface_contrast_db(scenes, params, fitted)
    print(f"surface returns (98th pct of signal samples) stand {contrast:.1f} dB above the noise")
    if not args.dry_run:
        data = dataclasses.asdict(fitted)
        for k in FITTED:
            data[k] = round(float(data[k]), 3)
        fitted_lines = textwrap.wrap(", ".join(FITTED), 96, initial_indent="# ", subsequent_indent="# ")
        header = ("# Radar model parameters read by radar_lidar_loc.sim.radar_model (see docs/simulator.md and\n"
                  "# docs/sim-vs-real.md). These are fitted by scripts/calibrate_radar.py (the simulator's radar\n"
                  "# rendered on the real Oxford sample's lidar at its real radar poses, against its real radar\n"
                  "# scans); the rest are set by hand:\n" + "\n".join(fitted_lines) + "\n"
                  f"# Fit from {args.start or 'the previous parameters'}: BEV correlation "
                  f"{before['bev_correlation']['mean']:.3f} -> {after['bev_correlation']['mean']:.3f}, "
                  f"loss {loss(before):.3f} -> {loss(after):.3f}.\n"
                  f"# Surface returns stand {contrast:.1f} dB above the noise.\n")
        args.out.write_text(header + yaml.safe_dump(data, sort_keys=False))
        print("wrote", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
