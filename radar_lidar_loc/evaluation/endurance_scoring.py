"""Scoring of the endurance run (`evaluation.endurance`): per-frame records of a drive, its
segments and losses, and the run's totals and table.

Frames and units: poses are base_link in `map` (x, y in m, yaw in rad); errors are against the
simulator's true pose at the scan's stamp (middle azimuth); a "frame" is one radar scan.

Definitions (per query drive; `EnduranceConfig` holds the thresholds):

- error: translation error (m) and absolute yaw error (deg) of the Localizer's pose; frames with
  no pose (before the first global fix) have none. RMSEs are over the frames with a pose
  (those declared lost included: their dead-reckoned pose is what a user would get).
- lost frame: status "lost"; no-pose frame: `process` returned None (no initial pose yet).
- loss: a *lost* loss begins at a frame whose status is "lost" when no loss is open; a *start*
  loss begins at the first frame of every drive (the initial global localization must succeed
  too). A loss is recovered at the first frame from its beginning on whose status is "tracking"
  and whose position error is <= `recovery_m` (2 m); the track being declared lost again before
  that is the same loss. A loss not recovered when its drive ends is an **unrecovered loss**.
  By default a drive is one segment long (`drive_km == segment_km`), so this is also "before its
  segment ends"; a loss is counted in the segment where it began, and `recovery_m_driven`
  records how far the vehicle drove until the recovery.
- confident wrong pose: a frame with a pose whose position error exceeds `wrong_m` (3 m) while
  the Localizer's position standard deviation sqrt(max(cov[0, 0], cov[1, 1])) is below
  `confident_std_m` (1 m). Counted in frames (and in runs of consecutive frames).
- relocalization: the Localizer re-initialised its filter from a verified global answer while it
  was initialised (its `relocalizations` counter); the first fix of a drive is counted apart as
  a global initialization.
- segment: `segment_km` of true driving distance from the drive's start (the last one of a drive
  may be shorter); per segment: RMSE translation / rotation, max error, lost frames and the rest.
- latency: wall time (ms) of each `Localizer.process` call, global localization included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from radar_lidar_loc.atomic_files import json_safe
from radar_lidar_loc.evaluation.metrics import rmse
from radar_lidar_loc.tracking.localizer import STATUS_LOST, STATUS_TRACKING

if TYPE_CHECKING:
    from radar_lidar_loc.evaluation.endurance import EnduranceConfig


NO_POSE = "no_pose"


@dataclass
class DriveFrames:
    """Per-frame record of one query drive (arrays of length N, one entry per radar scan).

    t_s: time since the drive's start (s); distance_m: true distance driven since the start (m);
    status: "tracking", "lost" or "no_pose"; error_m / error_deg: pose error (nan without a pose);
    std_m: sqrt(max(cov[0, 0], cov[1, 1])) of the pose (m, nan without one); relocalized: this scan
    re-initialised an initialised filter; initialized_here: this scan gave the drive's first pose;
    latency_ms: wall time of `Localizer.process`; sim_ms: wall time of rendering the scan.
    """

    t_s: np.ndarray
    distance_m: np.ndarray
    status: list[str]
    error_m: np.ndarray
    error_deg: np.ndarray
    std_m: np.ndarray
    relocalized: np.ndarray
    initialized_here: np.ndarray
    latency_ms: np.ndarray
    sim_ms: np.ndarray
    loss_reasons: dict[int, str] = field(default_factory=dict)  # frame index -> the Localizer's reason


def score_drive(frames: DriveFrames, cfg: EnduranceConfig, world: str = "", day: int = 0
                ) -> tuple[list[dict], list[dict]]:
    """Segments and losses of one drive (module docstring's definitions) -> (segments, losses)."""
    n = len(frames.status)
    seg_m = cfg.segment_km * 1000.0
    driven = float(frames.distance_m[-1]) if n else 0.0
    # A drive's last stretch shorter than 5 % of a segment (a 10 km drive ends a few metres past
    # 10 km: lane offsets lengthen curves) joins the segment before it.
    n_seg = max(1, int(math.ceil(driven / seg_m - 0.05)))
    seg_of = np.minimum((frames.distance_m // seg_m).astype(int), n_seg - 1)
    losses: list[dict] = []
    open_loss: dict | None = None
    for k in range(n):
        st = frames.status[k]
        if open_loss is None and (k == 0 or st == STATUS_LOST):
            open_loss = {"world": world, "day": day, "kind": "start" if k == 0 and st != STATUS_LOST else "lost",
                         "segment": int(seg_of[k]), "begin_frame": k, "begin_km": round(frames.distance_m[k] / 1e3, 4),
                         "reason": frames.loss_reasons.get(k, "")}
        if open_loss is not None and st == STATUS_TRACKING and frames.error_m[k] <= cfg.recovery_m:
            b = open_loss["begin_frame"]
            open_loss.update(recovered=True, end_frame=k,
                             recovery_m_driven=round(float(frames.distance_m[k] - frames.distance_m[b]), 2),
                             recovery_s=round(float(frames.t_s[k] - frames.t_s[b]), 2))
            losses.append(open_loss)
            open_loss = None
    if open_loss is not None:
        b = open_loss["begin_frame"]
        open_loss.update(recovered=False, end_frame=n - 1,
                         recovery_m_driven=round(float(frames.distance_m[-1] - frames.distance_m[b]), 2),
                         recovery_s=round(float(frames.t_s[-1] - frames.t_s[b]), 2))
        losses.append(open_loss)
    has_pose = np.array([s != NO_POSE for s in frames.status], bool)
    lost = np.array([s == STATUS_LOST for s in frames.status], bool)
    conf_wrong = has_pose & (np.nan_to_num(frames.error_m, nan=0.0) > cfg.wrong_m) & (
        np.nan_to_num(frames.std_m, nan=np.inf) < cfg.confident_std_m)
    wrong = has_pose & (np.nan_to_num(frames.error_m, nan=0.0) > cfg.wrong_m)
    segments = []
    for s in range(n_seg if n else 0):
        m = seg_of == s
        p = m & has_pose
        et, er = frames.error_m[p], frames.error_deg[p]
        seg_losses = [x for x in losses if x["segment"] == s]
        start_m, end_m = s * seg_m, (driven if s == n_seg - 1 else (s + 1) * seg_m)
        segments.append({
            "world": world, "day": day, "segment": s,
            "start_km": round(start_m / 1e3, 3), "end_km": round(end_m / 1e3, 3),
            "distance_m": round(end_m - start_m, 1),
            "frames": int(m.sum()), "frames_with_pose": int(p.sum()), "no_pose_frames": int((m & ~has_pose).sum()),
            "lost_frames": int((m & lost).sum()),
            "rmse_translation_m": _r(rmse(et), 4), "rmse_rotation_deg": _r(rmse(er), 4),
            "max_translation_error_m": _r(float(et.max()) if len(et) else float("nan"), 3),
            "p95_translation_error_m": _r(float(np.percentile(et, 95)) if len(et) else float("nan"), 3),
            "relocalizations": int(frames.relocalized[m].sum()),
            "losses": sum(x["kind"] == "lost" for x in seg_losses),
            "unrecovered_losses": sum(not x["recovered"] for x in seg_losses),
            "confident_wrong_frames": int((m & conf_wrong).sum()), "wrong_frames": int((m & wrong).sum()),
            "latency_ms": _latency(frames.latency_ms[m]),
            "wall_s": round(float((frames.latency_ms[m].sum() + frames.sim_ms[m].sum()) / 1e3), 2),
        })
    return segments, losses


def _runs(mask: np.ndarray) -> int:
    """Number of runs of consecutive True values."""
    m = np.asarray(mask, bool)
    return int(m[0] + np.count_nonzero(m[1:] & ~m[:-1])) if len(m) else 0


def _r(v: float, nd: int) -> float | None:
    return round(float(v), nd) if math.isfinite(v) else None  # JSON has no NaN


def _latency(ms: np.ndarray) -> dict:
    v = np.asarray(ms, float)
    if not v.size:
        return {"median": None, "p95": None, "max": None}
    return {"median": round(float(np.median(v)), 1), "p95": round(float(np.percentile(v, 95)), 1),
            "max": round(float(v.max()), 1)}


FRAME_ARRAYS = ("t_s", "distance_m", "error_m", "error_deg", "std_m", "relocalized", "initialized_here",
                "latency_ms", "sim_ms")


def frames_to_json(frames: DriveFrames) -> dict:
    """`frames` as plain JSON values (NaN becomes null)."""
    out = {name: json_safe(np.asarray(getattr(frames, name)).tolist()) for name in FRAME_ARRAYS}
    out["status"] = list(frames.status)
    out["loss_reasons"] = {str(k): v for k, v in frames.loss_reasons.items()}
    return out


def frames_from_json(d: dict) -> DriveFrames:
    """Inverse of `frames_to_json` (null becomes NaN)."""
    arrays = {name: np.array(d[name], dtype=float) for name in FRAME_ARRAYS}
    for name in ("relocalized", "initialized_here"):
        arrays[name] = arrays[name].astype(bool)
    return DriveFrames(status=list(d["status"]), loss_reasons={int(k): v for k, v in d["loss_reasons"].items()},
                       **arrays)


def drive_totals(frames: DriveFrames, cfg: EnduranceConfig, segments: list[dict], losses: list[dict]) -> dict:
    """Whole-drive figures from its frames, segments and losses."""
    has_pose = np.array([s != NO_POSE for s in frames.status], bool)
    et, er = frames.error_m[has_pose], frames.error_deg[has_pose]
    conf_wrong = has_pose & (np.nan_to_num(frames.error_m) > cfg.wrong_m) & (
        np.nan_to_num(frames.std_m, nan=np.inf) < cfg.confident_std_m)
    first = np.flatnonzero(frames.initialized_here)
    return {
        "frames_with_pose": int(has_pose.sum()),
        "lost_frames": int(sum(s == STATUS_LOST for s in frames.status)),
        "no_pose_frames": int((~has_pose).sum()),
        "rmse_translation_m": _r(rmse(et), 4), "rmse_rotation_deg": _r(rmse(er), 4),
        "max_translation_error_m": _r(float(et.max()) if len(et) else float("nan"), 3),
        "losses": sum(x["kind"] == "lost" for x in losses),
        "unrecovered_losses": sum(not x["recovered"] for x in losses),
        "confident_wrong_poses": int(conf_wrong.sum()), "confident_wrong_runs": _runs(conf_wrong),
        "wrong_frames": sum(s["wrong_frames"] for s in segments),
        "relocalizations": int(frames.relocalized.sum()),
        "global_initializations": int(frames.initialized_here.sum()),
        "first_pose_after_m": _r(float(frames.distance_m[first[0]]) if len(first) else float("nan"), 1),
    }


def run_totals(drives: list[dict], maps: list[dict], frames: list[DriveFrames]) -> dict:
    """Figures over `drives` (their accounts), the `maps` they used and their frames."""

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(f, name) for f in frames]) if frames else np.zeros(0)

    status = [s for f in frames for s in f.status]
    has_pose = np.array([s != NO_POSE for s in status], bool)
    err_m, err_deg, lat = cat("error_m"), cat("error_deg"), cat("latency_ms")
    # Steady tracking: not the scans that ran a global localization (a fix or a relocalization).
    track = (np.array([s == STATUS_TRACKING for s in status], bool) & ~cat("relocalized").astype(bool)
             & ~cat("initialized_here").astype(bool))
    km = sum(d["length_km"] for d in drives)
    query_wall = sum(d["simulation_s"] + d["localizer_s"] for d in drives)
    return {
        "km_driven": round(km, 3), "drives": len(drives),
        "frames": len(status), "frames_with_pose": int(has_pose.sum()),
        "lost_frames": sum(d["lost_frames"] for d in drives), "no_pose_frames": sum(d["no_pose_frames"] for d in drives),
        "rmse_translation_m": _r(rmse(err_m[has_pose]), 4), "rmse_rotation_deg": _r(rmse(err_deg[has_pose]), 4),
        "max_translation_error_m": _r(float(err_m[has_pose].max()) if has_pose.any() else float("nan"), 3),
        "losses": sum(d["losses"] for d in drives), "unrecovered_losses": sum(d["unrecovered_losses"] for d in drives),
        "confident_wrong_poses": sum(d["confident_wrong_poses"] for d in drives),
        "wrong_frames": sum(d["wrong_frames"] for d in drives),
        "relocalizations": sum(d["relocalizations"] for d in drives),
        "global_initializations": sum(d["global_initializations"] for d in drives),
        "latency_ms": _latency(lat), "latency_tracking_ms": _latency(lat[track]),
        "simulation_s": round(sum(d["simulation_s"] for d in drives), 1),
        "localizer_s": round(sum(d["localizer_s"] for d in drives), 1),
        "query_wall_s": round(query_wall, 1),
        "map_wall_s": round(sum(m["wall_s"] for m in maps if not m["cached"]), 1),
    }


def format_table(result: dict) -> str:
    """The per-segment table and the totals of a `run_endurance` result, as plain text."""
    def f(v, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    head = (f"{'world':<10} {'day':>3} {'seg':>3} {'km':>6} {'frames':>6} {'RMSE m':>7} {'RMSE deg':>8} "
            f"{'max m':>6} {'lost':>5} {'reloc':>5} {'unrec':>5} {'confwr':>6} {'ms med':>6} {'ms p95':>6}")
    lines = [head, "-" * len(head)]
    for s in result["segments"]:
        lat = s["latency_ms"]
        lines.append(f"{s['world']:<10} {s['day']:>3} {s['segment']:>3} {s['distance_m'] / 1e3:>6.2f} {s['frames']:>6} "
                     f"{f(s['rmse_translation_m'], '.3f'):>7} {f(s['rmse_rotation_deg'], '.3f'):>8} "
                     f"{f(s['max_translation_error_m'], '.2f'):>6} {s['lost_frames']:>5} {s['relocalizations']:>5} "
                     f"{s['unrecovered_losses']:>5} {s['confident_wrong_frames']:>6} {f(lat['median'], '.0f'):>6} "
                     f"{f(lat['p95'], '.0f'):>6}")
    t = result["totals"]
    lines.append("-" * len(head))
    lines.append(f"{'total':<10} {'':>3} {t['segments']:>3} {t['km_driven']:>6.2f} {t['frames']:>6} "
                 f"{f(t['rmse_translation_m'], '.3f'):>7} {f(t['rmse_rotation_deg'], '.3f'):>8} "
                 f"{f(t['max_translation_error_m'], '.2f'):>6} {t['lost_frames']:>5} {t['relocalizations']:>5} "
                 f"{t['unrecovered_losses']:>5} {t['confident_wrong_poses']:>6} {f(t['latency_ms']['median'], '.0f'):>6} "
                 f"{f(t['latency_ms']['p95'], '.0f'):>6}")
    per_km = t.get("wall_s_per_km_query")
    lines.append(f"{t['km_driven']:.2f} km in {t['drives']} drives: {t['unrecovered_losses']} unrecovered losses "
                 f"({t['losses']} losses), {t['confident_wrong_poses']} confident wrong poses, "
                 f"{t['relocalizations']} relocalizations; wall {t['wall_s']:.0f} s (maps {t['map_wall_s']:.0f} s, "
                 f"query {t['query_wall_s']:.0f} s = {f(per_km, '.1f')} s/km: simulation {t['simulation_s']:.0f} s, "
                 f"localizer {t['localizer_s']:.0f} s)")
    return "\n".join(lines)
