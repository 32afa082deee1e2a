"""The endurance benchmark: its definitions on hand-made frames, its routes, and a short run end to end."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.evaluation.endurance import EnduranceConfig, plan_drives
from radar_lidar_loc.evaluation.endurance_scoring import NO_POSE, DriveFrames, score_drive

REPO = Path(__file__).resolve().parents[1]


def _frames(status: list[str], error_m: list[float], std_m: list[float] | None = None,
            relocalized: list[int] = ()) -> DriveFrames:
    n = len(status)
    err = np.array(error_m, float)
    err[[s == NO_POSE for s in status]] = np.nan
    std = np.full(n, 0.2) if std_m is None else np.array(std_m, float)
    rel = np.zeros(n, bool)
    rel[list(relocalized)] = True
    first = np.zeros(n, bool)
    first[next(i for i, s in enumerate(status) if s != NO_POSE)] = True
    return DriveFrames(np.arange(n) * 0.25, np.arange(n) * 10.0, status, err, np.zeros(n), std, rel, first,
                       np.full(n, 30.0), np.full(n, 60.0))


def test_losses_and_confident_wrong_poses_follow_their_definitions():
    T, L, N = "tracking", "lost", NO_POSE
    #            start (2 frames without pose, then a fix 2.5 m off that settles)
    status = [N, N, T, T, T,
              # lost; back to "tracking" 2.5 m off (not yet recovered), lost again (same loss), recovered
              L, L, T, L, T, T,
              # a confident wrong stretch (4 m off, std 0.5 m) and a wrong but unconfident frame (std 2 m)
              T, T, T,
              # lost until the drive ends: unrecovered
              L, L, L]
    error = [0, 0, 2.5, 1.0, 0.5,
             6, 8, 2.5, 7, 1.5, 0.3,
             4, 4, 4,
             9, 12, 15]
    std = [0.2] * 5 + [3.0, 3.0, 1.5, 3.0, 0.3, 0.2] + [0.5, 0.5, 2.0] + [3.0] * 3
    frames = _frames(status, error, std, relocalized=[9])
    cfg = EnduranceConfig(km=1.0, segment_km=0.1)  # frames are 10 m apart: ten per segment
    segments, losses = score_drive(frames, cfg, "urban", 1)

    assert [x["kind"] for x in losses] == ["start", "lost", "lost"]
    start, middle, last = losses
    assert start["recovered"] and start["end_frame"] == 3 and start["recovery_m_driven"] == 30.0
    assert middle["recovered"] and (middle["begin_frame"], middle["end_frame"]) == (5, 9)
    assert not last["recovered"] and last["begin_frame"] == 14 and last["segment"] == 1
    assert [s["segment"] for s in segments] == [0, 1]
    assert [s["frames"] for s in segments] == [10, 7]
    assert sum(s["unrecovered_losses"] for s in segments) == 1 and segments[1]["unrecovered_losses"] == 1
    assert [s["losses"] for s in segments] == [1, 1]
    assert [s["confident_wrong_frames"] for s in segments] == [0, 2]
    assert [s["wrong_frames"] for s in segments] == [3, 6]  # > 3 m, whatever the covariance
    assert [s["no_pose_frames"] for s in segments] == [2, 0]
    assert [s["lost_frames"] for s in segments] == [3, 3]
    assert [s["relocalizations"] for s in segments] == [1, 0]
    e0 = np.array([2.5, 1.0, 0.5, 6, 8, 2.5, 7, 1.5])
    assert math.isclose(segments[0]["rmse_translation_m"], float(np.sqrt(np.mean(e0 ** 2))), rel_tol=1e-3)
    assert segments[0]["max_translation_error_m"] == 8.0
    assert segments[1]["distance_m"] == pytest.approx(60.0)  # 100 m .. the last frame at 160 m


def test_short_tail_joins_the_segment_before_and_drives_are_dealt_round_robin():
    frames = _frames(["tracking"] * 102, [0.1] * 102)  # 0 .. 1010 m
    segments, losses = score_drive(frames, EnduranceConfig(km=1.0, segment_km=1.0))
    assert len(segments) == 1 and segments[0]["frames"] == 102 and len(losses) == 1 and losses[0]["recovered"]
    plan = plan_drives(EnduranceConfig(km=100.0))
    assert [w for w, _ in plan] == ["urban", "riverside", "campus"] * 3 + ["urban"]
    assert sum(length for _, length in plan) == pytest.approx(100_000.0)
    assert [length for _, length in plan_drives(EnduranceConfig(km=2.5, drive_km=1.0, worlds=["campus"]))] == \
        pytest.approx([1000.0, 1000.0, 500.0])


@pytest.mark.parametrize("kw, needle", [({"seed": 999}, "seed"), ({"worlds": ["mars"]}, "unknown world"),
                                        ({"km": 0.0}, "km"), ({"map_coverage": 1.5}, "map_coverage")])
def test_config_refuses_training_seeds_and_bad_values(kw, needle):
    with pytest.raises(BadInputError, match=needle):
        EnduranceConfig(**kw)


def test_covering_route_drives_every_street_and_loops():
    from radar_lidar_loc.sim.drives import covering_route, loop_route, route_polyline
    from radar_lidar_loc.sim.presets import load_preset
    from radar_lidar_loc.sim.world import World

    world = World.generate(load_preset("urban", size_m=600.0), 1000)
    roads = world.roads
    tour = covering_route(world, np.random.default_rng(0))
    assert tour[0] == tour[-1]
    adjacent = {frozenset(map(int, e)) for e in roads.edges}
    assert all(frozenset((a, b)) in adjacent for a, b in zip(tour[:-1], tour[1:], strict=True))
    assert {frozenset((a, b)) for a, b in zip(tour[:-1], tour[1:], strict=True)} == adjacent
    day = loop_route(tour, 5000.0, np.random.default_rng(1), world)
    assert day[0] == day[-1] and all(frozenset((a, b)) in adjacent for a, b in zip(day[:-1], day[1:], strict=True))
    line = route_polyline(world, day)
    assert np.hypot(*np.diff(line, axis=0).T).sum() >= 5000.0 * 0.95  # corners are rounded off


@pytest.mark.heavy
def test_short_run_end_to_end(tmp_path, capsys):
    """0.25 km on a small town (300 m, a ~0.5 km map drive), through the script's CLI."""
    spec = importlib.util.spec_from_file_location("endurance_script", REPO / "scripts" / "endurance.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    out, cache = tmp_path / "endurance.json", tmp_path / "cache"
    rc = script.main(["--km", "0.25", "--worlds", "urban", "--world-size-m", "300", "--map-max-km", "0.3",
                      "--segment-km", "0.1", "--out", str(out), "--cache-dir", str(cache), "--no-progress"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "unrecovered losses" in printed and "total" in printed

    def no_nan(c):
        raise AssertionError(f"non-finite number {c} in the JSON")

    r = json.loads(out.read_text(), parse_constant=no_nan)
    assert r["complete"] and set(r) >= {"config", "machine", "maps", "drives", "segments", "losses", "totals",
                                        "per_world"}
    t, segs, (drive,), (m,) = r["totals"], r["segments"], r["drives"], r["maps"]
    assert not m["cached"] and m["keyframes_in_database"] > 100 and (Path(m["map_dir"]) / "map.yaml").is_file()
    assert 0.2 <= t["km_driven"] <= 0.26 and t["drives"] == 1
    assert t["frames"] > 100 and t["frames"] == drive["frames"] == sum(s["frames"] for s in segs)
    assert [s["segment"] for s in segs] == [0, 1, 2]
    assert sum(s["distance_m"] for s in segs) == pytest.approx(1000 * t["km_driven"], abs=5.0)
    for s in segs:
        assert s["frames_with_pose"] > 0 and math.isfinite(s["rmse_translation_m"])
        assert math.isfinite(s["rmse_rotation_deg"]) and s["max_translation_error_m"] >= s["rmse_translation_m"]
        assert s["frames_with_pose"] + s["no_pose_frames"] == s["frames"]
    for key in ("lost_frames", "no_pose_frames", "relocalizations", "unrecovered_losses", "wrong_frames"):
        assert t[key] == sum(s[key] for s in segs), key
    assert t["confident_wrong_poses"] == sum(s["confident_wrong_frames"] for s in segs)
    assert t["unrecovered_losses"] == sum(not x["recovered"] for x in r["losses"])
    assert r["losses"][0]["kind"] == "start" and t["global_initializations"] == 1
    assert 0 < t["latency_ms"]["median"] <= t["latency_ms"]["p95"]
    assert t["query_wall_s"] > 0 and t["wall_s_per_km_query"] > 0 and r["per_world"]["urban"]["frames"] == t["frames"]
    # On its own map, in a town this small, the localizer does not lose the track.
    assert t["unrecovered_losses"] == 0 and t["confident_wrong_poses"] == 0 and t["rmse_translation_m"] < 1.0

    # The map is reused from the cache.
    from radar_lidar_loc.evaluation.endurance_world import build_town_map, map_tour, town
    from radar_lidar_loc.sim.samples import SampleGenerator

    cfg = EnduranceConfig(km=0.25, worlds=["urban"], world_size_m=300.0, map_max_km=0.3, cache_dir=str(cache),
                          progress=False)
    world = town("urban", cfg)
    map_dir, account = build_town_map(SampleGenerator(world.preset, cfg.seed, world=world), map_tour(world, cfg), cfg)
    assert account["cached"] and str(map_dir) == m["map_dir"]


@pytest.mark.heavy
def test_two_workers_then_a_stopped_run_goes_on_where_it_stopped(tmp_path, capsys):
    """Two worker processes share two drives; a run started again redoes only the missing drive
    (a stale claim left by a stopped worker does not block it); another configuration is refused."""
    spec = importlib.util.spec_from_file_location("endurance_script", REPO / "scripts" / "endurance.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    out, cache = tmp_path / "endurance.json", tmp_path / "cache"
    common = ["--worlds", "urban", "--world-size-m", "300", "--map-max-km", "0.3", "--segment-km", "0.25",
              "--drive-km", "0.2", "--out", str(out), "--cache-dir", str(cache), "--no-progress"]
    assert script.main(["--km", "0.4", "--jobs", "2", *common]) == 0
    r = json.loads(out.read_text())
    records = out.with_name("endurance.drives")
    assert r["complete"] and r["machine"]["jobs"] == 2 and [(d["world"], d["day"]) for d in r["drives"]] == \
        [("urban", 1), ("urban", 2)]
    logs = sorted(p.name for p in records.glob("worker-*.log"))
    assert logs == ["worker-drives---start-0.log", "worker-drives---start-1.log", "worker-map-urban.log"]
    assert all("day" in (records / n).read_text() for n in logs[:2])  # each worker drove one drive
    assert r["maps"][0]["keyframes_in_database"] > 100 and not r["maps"][0]["cached"]
    assert r["drives_from_earlier_runs"] == 0 and len(r["commits"]) == 1
    day1 = json.loads((records / "urban-day01.json").read_text())

    (records / "urban-day02.json").unlink()
    (records / "urban-day02.claim").touch()  # what a killed worker leaves
    capsys.readouterr()
    assert script.main(["--km", "0.4", "--jobs", "1", *common]) == 0
    r2 = json.loads(out.read_text())
    assert r2["complete"] and r2["drives_from_earlier_runs"] == 1 and r2["machine"]["jobs"] == 1
    assert json.loads((records / "urban-day01.json").read_text())["finished_utc"] == day1["finished_utc"]
    assert r2["drives"][0] == r["drives"][0] and r2["totals"]["frames"] == sum(d["frames"] for d in r2["drives"])
    assert r2["totals"]["km_driven"] == pytest.approx(sum(d["length_km"] for d in r2["drives"]))
    assert not list(records.glob("*.claim"))

    assert script.main(["--km", "0.4", "--seed", "1011", *common]) == 2
    assert "another configuration" in capsys.readouterr().err
