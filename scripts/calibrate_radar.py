#!/usr/bin/env python3
"""Fit the radar simulator's detector and noise parameters to the real Oxford sample.

Measures the real scans in ../shared/data/oxford-radar-sample (intensity percentiles, mean
intensity per range decile), simulates urban scans at fixed poses (the scene geometry is
computed once; only the rendering stage is refitted), fits `gain_db, noise_db, noise_near_db,
span_db, range_exponent` inside physical bounds with Nelder-Mead on common random numbers
(percentiles, range deciles and the fraction of zero bins), and writes them into
radar_lidar_loc/sim/presets/radar_model.yaml (the file the simulator reads). It also reports
how far surface returns stand above the noise (the look: facades must stand well clear).

Usage: .venv/bin/python scripts/calibrate_radar.py [--data DIR] [--scans N] [--iters N] [--dry-run]
       .venv/bin/python scripts/calibrate_radar.py --images docs   (side-by-side PNGs and world maps only)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import yaml
from scipy.optimize import minimize

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from radar_lidar_loc.radar import PolarScan  # noqa: E402
from radar_lidar_loc.sim.radar_model import MODEL_FILE, RadarRenderer, load_radar_model, radar_geometry  # noqa: E402
from radar_lidar_loc.sim.samples import SampleGenerator  # noqa: E402

DEFAULT_DATA = REPO.parent / "shared" / "data" / "oxford-radar-sample"
FITTED = ("gain_db", "noise_db", "noise_near_db", "span_db", "range_exponent")
# Physical bounds of the fitted parameters (a fit that runs to a bound is reported).
BOUNDS = {"gain_db": (40.0, 80.0), "noise_db": (-8.0, 10.0), "noise_near_db": (-10.0, 15.0),
          "span_db": (60.0, 90.0), "range_exponent": (1.5, 2.5)}
CALIBRATION_SEED = 11
MIN_CONTRAST_DB = 25.0


def scan_stats(intensities: np.ndarray) -> dict:
    """p50/p90/p99 of all bins and mean intensity per range decile of (N, A, B) or (A, B) scans."""
    x = np.asarray(intensities, dtype=np.float32)
    prof = x.reshape(-1, x.shape[-1]).mean(axis=0)
    return {"p50": float(np.percentile(x, 50)), "p90": float(np.percentile(x, 90)),
            "p99": float(np.percentile(x, 99)),
            "range_deciles": [float(c.mean()) for c in np.array_split(prof, 10)],
            "zero_fraction": float(np.mean(x == 0)),
            # Texture: how much the mean intensity varies between azimuths (structure vs noise).
            "azimuth_cv": float(np.std(x.reshape(-1, x.shape[-2], x.shape[-1]).mean(axis=2)) / max(float(x.mean()), 1e-6))}


def real_stats(data_dir: Path) -> dict:
    files = sorted((data_dir / "radar").glob("*.png"))
    if not files:
        raise SystemExit(f"no radar PNGs in {data_dir / 'radar'}")
    return scan_stats(np.stack([PolarScan.from_oxford_png(f).intensities for f in files]))


def calibration_scans(n_scans: int, model=None):
    """Scene geometry of `n_scans` urban scans at fixed random road poses (moving at 8 m/s)."""
    gen = SampleGenerator("urban", CALIBRATION_SEED, radar_model=model)
    rng = np.random.default_rng(5)
    geoms = []
    for _ in range(n_scans):
        pose = gen.random_road_pose(rng)
        boxes = gen.cars(0, t_s=float(rng.uniform(0, 600)), near=pose)
        geoms.append(radar_geometry(gen.world, pose @ gen.base_to_radar, (8.0, 0.0, 0.0), boxes, gen.radar_params,
                                    gen.radar_model))
    return gen, geoms


def simulated_stats(gen, geoms, model) -> dict:
    renderer = RadarRenderer(gen.radar_params, model, bank_seed=CALIBRATION_SEED)
    scans = [renderer.render(g, np.random.default_rng(100 + i), 0).intensities for i, g in enumerate(geoms)]
    return scan_stats(np.stack(scans))


def loss(sim: dict, real: dict) -> float:
    pct = sum(np.log(max(sim[k], 1e-4) / real[k]) ** 2 for k in ("p50", "p90", "p99"))
    prof = np.log(np.maximum(sim["range_deciles"], 1e-4) / np.asarray(real["range_deciles"]))
    zeros = 30.0 * (sim["zero_fraction"] - real["zero_fraction"]) ** 2
    shape = 5.0 * (1.0 - np.corrcoef(sim["range_deciles"], real["range_deciles"])[0, 1])
    return float(pct + 0.5 * (prof ** 2).sum() + zeros + shape)


def surface_contrast_db(gen, geoms, model) -> float:
    """Median dB by which object returns (the strongest 2% of samples holding signal) stand
    above the local noise, before speckle: a fit that hides the scene in noise shows here."""
    ren = RadarRenderer(gen.radar_params, model, bank_seed=CALIBRATION_SEED)
    vals = []
    for g in geoms:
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
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--scans", type=int, default=4)
    ap.add_argument("--iters", type=int, default=160)
    ap.add_argument("--dry-run", action="store_true", help="print the fit, do not write the YAML")
    ap.add_argument("--images", type=Path, help="only write the docs PNGs into this directory")
    args = ap.parse_args()
    if args.images is not None:
        write_images(args.images, args.data)
        return 0
    real = real_stats(args.data)
    base = load_radar_model()
    gen, geoms = calibration_scans(args.scans, base)
    x0 = np.array([getattr(base, k) for k in FITTED], dtype=np.float64)

    def model_of(x):
        vals = {k: float(np.clip(v, *BOUNDS[k])) for k, v in zip(FITTED, x.tolist(), strict=True)}
        return dataclasses.replace(base, **vals)

    def objective(x):
        m = model_of(x)
        # The look: surface returns must stand at least MIN_CONTRAST_DB above the noise (else a fit
        # can match the histogram with noise alone and hide the scene).
        short = max(0.0, MIN_CONTRAST_DB - surface_contrast_db(gen, geoms, m))
        return loss(simulated_stats(gen, geoms, m), real) + (short / 5.0) ** 2

    res = minimize(objective, x0, method="Nelder-Mead",
                   options={"maxiter": args.iters, "xatol": 0.05, "fatol": 1e-4,
                            "initial_simplex": np.vstack([x0, x0 + np.diag([6.0, 3.0, 3.0, 8.0, 0.2])])})
    fitted = model_of(res.x)
    sim = simulated_stats(gen, geoms, fitted)
    print("real      ", {k: np.round(v, 4).tolist() for k, v in real.items()})
    print("simulated ", {k: np.round(v, 4).tolist() for k, v in sim.items()})
    print("loss", round(res.fun, 5), "params", {k: round(getattr(fitted, k), 3) for k in FITTED})
    at_bound = [k for k in FITTED if min(abs(getattr(fitted, k) - b) for b in BOUNDS[k]) < 1e-3]
    if at_bound:
        print("warning: fit ran to a bound for", ", ".join(at_bound))
    contrast = surface_contrast_db(gen, geoms, fitted)
    print(f"surface returns (98th pct of signal samples) stand {contrast:.1f} dB above the noise")
    if not args.dry_run:
        data = dataclasses.asdict(fitted)
        for k in FITTED:
            data[k] = round(float(data[k]), 3)
        header = ("# Radar model parameters read by radar_lidar_loc.sim.radar_model (see docs/simulator.md).\n"
                  f"# {', '.join(FITTED)} are fitted by\n"
                  "# scripts/calibrate_radar.py against the real Oxford sample; the rest are set by hand.\n"
                  f"# Fit: real {({k: round(v, 4) for k, v in real.items() if not isinstance(v, list)})}, simulated "
                  f"{({k: round(v, 4) for k, v in sim.items() if not isinstance(v, list)})}\n"
                  f"# Surface returns stand {contrast:.1f} dB above the noise.\n")
        MODEL_FILE.write_text(header + yaml.safe_dump(data, sort_keys=False))
        print("wrote", MODEL_FILE)
    return 0


if __name__ == "__main__":
    sys.exit(main())
