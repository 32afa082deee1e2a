#!/usr/bin/env python3
"""Measure the simulator-to-real gap: the simulator's radar on the real lidar map vs the real radar.

Reads a real radar + lidar pair with ground truth (default: the Oxford sample in
../shared/data/oxford-radar-sample, converted into a temporary session; or `--session S` from
`rll convert`), builds the simulator's scene from the lidar, renders the simulator's radar at the
real radar poses with each `--model` and compares with the real scans (`radar_lidar_loc.sim.realism`:
range profile, noise floor, speckle, azimuth blur, returns behind the first hit, lidar height
bands, BEV correlation). Writes the statistics as JSON and, with `--images`, real vs rendered PNGs.

Usage: .venv/bin/python scripts/sim_vs_real.py [--data DIR | --session S] [--model NAME=YAML ...]
           [--json FILE] [--images DIR] [--table FILE] [--scan K] [--seed N]
       (no --model: the simulator's calibrated model, radar_lidar_loc/sim/presets/radar_model.yaml)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from radar_lidar_loc.errors import BadInputError  # noqa: E402
from radar_lidar_loc.radar import PolarScan  # noqa: E402
from radar_lidar_loc.sample_data import OXFORD_SAMPLE  # noqa: E402
from radar_lidar_loc.sim import realism  # noqa: E402
from radar_lidar_loc.sim.radar_model import MODEL_FILE, load_radar_model  # noqa: E402
from radar_lidar_loc.sim.samples import raster_window  # noqa: E402
from radar_lidar_loc.tracking.bev import radar_bev  # noqa: E402
from radar_lidar_loc.tracking.map_agreement import strong_returns  # noqa: E402
from radar_lidar_loc.tracking.matcher import MatcherConfig  # noqa: E402

DEFAULT_DATA = OXFORD_SAMPLE
DISPLAY_FULL = 0.45  # display gain: this intensity -> white (the real sensor saturates at 0.53)


def run(data: Path, models: dict[str, Path], seed: int = 0) -> tuple[dict, dict[str, list], realism.LidarWorld]:
    """`realism.measure_models` of the model files: ({"models": {name: result}, ...}, pairs, world)."""
    results, pairs_of, lworld = realism.measure_models(data, {n: load_radar_model(p) for n, p in models.items()}, seed,
                                                       progress=True)
    for name, path in models.items():
        results[name]["radar_model"]["path"] = str(path)
    out = {"data": str(data.resolve()), "seed": seed, "scans": next(iter(results.values()))["scans"],
           "models": results, "lidar_world": lworld.report}
    return out, pairs_of, lworld


def _u8(x: np.ndarray) -> np.ndarray:
    return (np.clip(x / DISPLAY_FULL, 0, 1) * 255).astype(np.uint8)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    import cv2

    img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img.copy()
    cv2.putText(img, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 200, 255), 2)
    return img


def write_images(out_dir: Path, result: dict, pairs_of: dict[str, list], lworld: realism.LidarWorld, k: int) -> list[Path]:
    """PNGs of scan `k`: Cartesian (125 m) and polar (right half, 0-69 m) real vs each model, the tracking BEV
    with the lidar map band overlaid, and the range profiles. Returns the files written."""
    import cv2

    out_dir.mkdir(parents=True, exist_ok=True)
    names = list(pairs_of)
    real: PolarScan = pairs_of[names[0]][k].real
    panels = [_label(_u8(real.to_cartesian(0.25, 501)), "real Oxford radar")]
    half = real.intensities.shape[0] // 2  # azimuths 0-180 deg clockwise: the right-hand half
    strips = [_label(_u8(real.intensities[:half, :1600]), "real (polar: azimuth 0-180 deg cw down, range 0-69 m across)")]
    for name in names:
        ren = pairs_of[name][k].rendered
        c = result["models"][name]["bev_correlation"]["per_scan"][k]
        panels.append(_label(_u8(ren.to_cartesian(0.25, 501)), f"rendered, {name} (BEV corr {c:.2f})"))
        strips.append(_label(_u8(ren.intensities[:half, :1600]), f"rendered, {name}"))
    gap_v = np.full((501, 6, 3), 255, np.uint8)
    files = [out_dir / "sim_vs_real_cartesian.png", out_dir / "sim_vs_real_polar.png",
             out_dir / "sim_vs_real_bands.png", out_dir / "sim_vs_real_profile.png"]
    row = [panels[0]]
    for p in panels[1:]:
        row += [gap_v, p]
    cv2.imwrite(str(files[0]), np.hstack(row))
    col = [strips[0]]
    for s in strips[1:]:
        col += [np.full((6, 1600, 3), 255, np.uint8), s]
    cv2.imwrite(str(files[1]), np.vstack(col))
    # What the lidar's map band keeps against what the real radar returns strongly (tracking BEV).
    m = MatcherConfig()
    pose = lworld.to_world(pairs_of[names[0]][k].pose)
    bev = radar_bev(real, m.resolution_m, m.radar_px)
    strong = strong_returns(bev, realism.STRONG_QUANTILE)
    band = raster_window(lworld.band_raster(*realism.HEIGHT_BANDS["map"]), lworld.world.resolution_m, pose,
                         m.radar_px, m.resolution_m) > 0
    dyn = raster_window(lworld.band_raster(0, 0, dynamic=True), lworld.world.resolution_m, pose, m.radar_px,
                        m.resolution_m) > 0
    img = np.zeros((m.radar_px, m.radar_px, 3), np.uint8)
    img[band] = (0, 160, 0)
    img[dyn & ~band] = (160, 0, 160)
    img[strong] = (0, 0, 255)
    img[strong & (band | dyn)] = (0, 255, 255)
    img = cv2.resize(img, (512, 512), interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(str(files[2]), _label(img, "red radar only, green lidar band only, yellow both"))
    _plot_profile(files[3], result)
    return files


def _plot_profile(path: Path, result: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.5))
    first = next(iter(result["models"].values()))["range_profile"]
    r = (np.arange(len(first["real"])) + 0.5) * first["step_m"]
    ax.plot(r, first["real"], "k", lw=2, label="real")
    for name, res in result["models"].items():
        ax.plot(r, res["range_profile"]["rendered"], lw=1.2, label=f"rendered, {name}")
    # The lidar world ends near here: beyond, the rendered scan holds no scene.
    ax.axvline(next(iter(result["models"].values()))["config"]["stats_max_range_m"], color="grey", ls=":", lw=1)
    ax.set_xlabel("range (m)")
    ax.set_ylabel("mean intensity (0..1)")
    ax.set_title("range profile, 11 real scans vs the simulator on the real lidar map")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def markdown_table(result: dict) -> str:
    """The statistics of every model beside the real scans' as a Markdown table (docs/sim-vs-real.md)."""
    names = list(result["models"])
    first = result["models"][names[0]]

    def f(x: float, n: int = 3) -> str:
        return f"{x:.{n}f}"

    rows: list[tuple[str, object]] = [
        ("BEV correlation, rendered vs real (mean of 11)", lambda r, w: f(r["bev_correlation"]["mean"]) if w else ""),
        ("range-profile correlation, 3-60 m / 0-163 m",
         lambda r, w: f"{f(r['range_profile']['correlation_within_stats_range'], 2)} / "
                      f"{f(r['range_profile']['correlation'], 2)}" if w else ""),
        ("p50 / p90 / p99, 3-60 m", lambda r, w: " / ".join(f(r["intensity"][w or "real"][k]) for k in ("p50", "p90", "p99"))),
        ("zero bins, 3-60 m", lambda r, w: f(r["intensity"][w or "real"]["zero_fraction"], 2)),
    ]
    for band in first["object_returns"]:
        rows.append((f"object returns {band} (mean at lidar objects)",
                     lambda r, w, b=band: f(r["object_returns"][b]["rendered" if w else "real"])))
    for band in first["noise_floor"]["real"]:
        rows.append((f"noise floor {band}: median / zero share / low-80% mean",
                     lambda r, w, b=band: " / ".join((f(r["noise_floor"][w or "real"][b]["median"], 4),
                                                      f(r["noise_floor"][w or "real"][b]["zero_fraction"], 2),
                                                      f(r["noise_floor"][w or "real"][b]["low80_mean"], 4)))))
    rows += [
        ("speckle (100-160 m): std of non-zero / lag-1 corr. range / azimuth",
         lambda r, w: " / ".join(f(r["speckle"][w or "real"][k]) for k in ("nonzero_std", "range_lag1_corr",
                                                                           "azimuth_lag1_corr"))),
        ("azimuth blur of point returns: 3 dB / 10 dB width (deg), peaks",
         lambda r, w: f"{f(r['azimuth_blur'][w or 'real']['width_3db_deg'], 2)} / "
                      f"{f(r['azimuth_blur'][w or 'real']['width_10db_deg'], 2)}, {r['azimuth_blur'][w or 'real']['peaks']}"),
        ("rows with a saturating return / streak contrast",
         lambda r, w: f"{f(r['radial_streaks'][w or 'real']['saturated_rows'])} / "
                      f"{f(r['radial_streaks'][w or 'real']['streak_contrast'])}"),
        ("behind the first hit: excess 1-10 m / share with a 2nd strong return",
         lambda r, w: f"{f(r['behind_first_hit'][w or 'real']['excess_behind_mean'])} / "
                      f"{f(r['behind_first_hit'][w or 'real']['second_hit_fraction'], 2)}"),
    ]
    for band in first["height_band"]:
        rows.append((f"lidar band '{band}': radar returns on it / its cells the radar shows",
                     lambda r, w, b=band: f"{f(r['height_band'][b][w or 'real']['radar_on_band'], 2)} / "
                                          f"{f(r['height_band'][b][w or 'real']['band_seen'], 2)}"))
    out = ["| statistic | real | " + " | ".join(f"rendered, {n}" for n in names) + " |",
           "|---|---|" + "---|" * len(names)]
    for label, fn in rows:
        out.append(f"| {label} | {fn(first, None)} | " + " | ".join(fn(result['models'][n], 'rendered') for n in names)
                   + " |")
    return "\n".join(out) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="Oxford sequence folder with radar and lidar")
    ap.add_argument("--session", type=Path, help="a converted session instead (rll convert oxford)")
    ap.add_argument("--model", action="append", default=[], metavar="NAME=YAML",
                    help="radar model parameter file to render with, repeatable (default: the calibrated one)")
    ap.add_argument("--json", type=Path, help="write the statistics here")
    ap.add_argument("--images", type=Path, help="write the side-by-side PNGs into this directory")
    ap.add_argument("--table", type=Path, help="write the statistics as a Markdown table here")
    ap.add_argument("--scan", type=int, default=5, help="scan shown in the images")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    models = {}
    for item in args.model or [f"current={MODEL_FILE}"]:
        name, sep, path = item.partition("=")
        if not sep or not name or not Path(path).is_file():
            print(f"error: --model takes NAME=YAML with an existing file, got {item!r}", file=sys.stderr)
            return 2
        models[name] = Path(path)
    try:
        result, pairs_of, lworld = run(args.session or args.data, models, args.seed)
    except BadInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for name, res in result["models"].items():
        bev = res["bev_correlation"]
        print(f"{name}: BEV correlation mean {bev['mean']:.3f} (per scan {bev['per_scan']}), range-profile "
              f"correlation {res['range_profile']['correlation']:.3f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json.with_name(args.json.name + ".tmp")
        tmp.write_text(json.dumps(result, indent=1))
        tmp.replace(args.json)
        print("wrote", args.json)
    if args.table:
        args.table.write_text(markdown_table(result))
        print("wrote", args.table)
    if args.images:
        for f in write_images(args.images, result, pairs_of, lworld, min(max(args.scan, 0), result["scans"] - 1)):
            print("wrote", f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
