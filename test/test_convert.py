"""Converters: the real Oxford sample, and fixture folders in Oxford's and MulRan's own layouts."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from radar_lidar_loc.cli import main as rll
from radar_lidar_loc.datasets import (
    TOPIC_GT,
    TOPIC_LIDAR,
    TOPIC_ODOM,
    TOPIC_RADAR,
    Session,
    get_converter,
    pointcloud2_to_array,
)
from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.radar import PolarScan

SAMPLE = Path(__file__).resolve().parents[2] / "shared" / "data" / "oxford-radar-sample"


def sample_pngs() -> list[Path]:
    pngs = sorted((SAMPLE / "radar").glob("*.png"))
    if not pngs:
        pytest.fail(f"real Oxford radar sample missing at {SAMPLE}: the tests read it from ../shared")
    return pngs


def _check_oxford_sample_lidar(session: Session) -> None:
    """The sample's real left Velodyne in the session: one sweep per valid line of
    `velodyne_left.timestamps` whose .bin exists (the converter reads the list; the one .bin the
    list lacks stays out), each with all of its file's points, finite, in frame `lidar`."""
    velo = SAMPLE / "velodyne_left"
    bins = sorted(velo.glob("*.bin"))
    listed = [int(line.split()[0]) for line in (SAMPLE / "velodyne_left.timestamps").read_text().splitlines()
              if line.split() and (len(line.split()) < 2 or int(line.split()[1]))]
    expected = [t for t in listed if (velo / f"{t}.bin").is_file()]
    if len(bins) < 2 or not expected:
        pytest.fail(f"real Oxford lidar missing at {velo}: see {SAMPLE / 'README.md'}")
    assert len(expected) < len(bins)  # the sample has a sweep its list does not name (README)
    assert session.info.lidar["sensors"] == ["velodyne_left"]
    assert session.has(TOPIC_LIDAR) and session.topics[TOPIC_LIDAR] == len(expected)
    stamps = []
    for _, _, msg in session.messages([TOPIC_LIDAR]):
        assert msg.header.frame_id == "lidar"
        t_ns = int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)
        stamps.append(t_ns)
        pts = pointcloud2_to_array(msg)
        raw = np.fromfile(velo / f"{t_ns // 1000}.bin", dtype="<f4").reshape(4, -1)
        assert pts.shape == (raw.shape[1], 4) and raw.shape[1] > 10_000  # every point, ~21k per sweep
        assert np.isfinite(pts).all()
        assert np.array_equal(pts[:, 3], raw[3])  # intensity kept as recorded
        # A rigid transform (extrinsics): each point's distance from the sensor is kept, from wherever
        # the Velodyne sits on the radar's frame.
        p, r = pts[::97, :3].astype(np.float64), raw[:3, ::97].T.astype(np.float64)
        # |p - c|^2 = |r|^2 for the sensor's position c: linear in (c, |c|^2).
        centre = np.linalg.lstsq(np.column_stack([2 * p, -np.ones(len(p))]),
                                 (p**2).sum(1) - (r**2).sum(1), rcond=None)[0][:3]
        assert np.allclose(np.linalg.norm(pts[:, :3] - centre, axis=1), np.linalg.norm(raw[:3].T, axis=1),
                           atol=2e-3)
        assert centre[1] > 0.2, centre  # the left Velodyne sits left of the radar (REP-103 +y)
    assert stamps == [t * 1000 for t in expected]


def test_oxford_real_sample(tmp_path):
    out = tmp_path / "oxford_session"
    assert rll(["convert", "oxford", str(SAMPLE), "--out", str(out)]) == 0
    pngs = sample_pngs()
    rows = {int(r["source_radar_timestamp"]): r for r in csv.DictReader(open(SAMPLE / "gt" / "radar_odometry.csv"))}
    with Session(out, require=[TOPIC_RADAR, TOPIC_GT]) as session:
        assert len(session) == len(pngs)
        assert session.info.provenance["source"] == "oxford"
        assert not session.has(TOPIC_ODOM)  # no vo/vo.csv in the sample
        _check_oxford_sample_lidar(session)
        frames = list(session.radar_frames())
        for frame, png in zip(frames, pngs, strict=True):
            scan = PolarScan.from_oxford_png(png)
            assert np.array_equal(frame.scan.to_oxford_array(), scan.to_oxford_array())
            assert frame.stamp_ns == scan.stamp_us * 1000
            assert frame.gt is not None
        gt_stamps, gt_poses = session.ground_truth()
        # REP-103: the car drives forward (+x in its own frame), 1.5..2.6 m per scan.
        for a, b in zip(frames[:-1], frames[1:], strict=True):
            rel = a.gt.inverse() @ b.gt
            assert 1.5 < rel.x < 2.6 and abs(rel.y) < 0.1
        # The stored chain is (x, -y, -yaw) of the CSV rows, pose by pose.
        by_stamp = dict(zip(gt_stamps.tolist(), gt_poses, strict=True))
        for png in pngs[1:]:
            r = rows[int(png.stem)]
            p0 = Pose2.from_array(by_stamp[int(r["destination_timestamp"]) * 1000])
            p1 = Pose2.from_array(by_stamp[int(r["source_timestamp"]) * 1000])
            rel = p0.inverse() @ p1
            assert rel.x == pytest.approx(float(r["x"]), abs=1e-9)
            assert rel.y == pytest.approx(-float(r["y"]), abs=1e-9)
            assert rel.yaw == pytest.approx(-float(r["yaw"]), abs=1e-9)
    # existing output: refused without --force
    assert rll(["convert", "oxford", str(SAMPLE), "--out", str(out)]) == 2
    assert rll(["convert", "oxford", str(tmp_path / "missing"), "--out", str(tmp_path / "o2")]) == 2
    assert not (tmp_path / "o2").exists()


def _write_oxford_fixture(root: Path, with_extrinsics: bool = True) -> dict:
    """3 real scans (symlinked), radar odometry and VO rows, a left Velodyne with 2 sweeps."""
    pngs = sample_pngs()[:3]
    (root / "radar").mkdir(parents=True)
    for p in pngs:
        (root / "radar" / p.name).symlink_to(p)
    stamps = [int(p.stem) for p in pngs]
    (root / "radar.timestamps").write_text("".join(f"{t} 1\n" for t in stamps))
    header = ("source_timestamp,destination_timestamp,x,y,z,roll,pitch,yaw,"
              "source_radar_timestamp,destination_radar_timestamp\n")
    (root / "gt").mkdir()
    lines = [header]
    prev = stamps[0] - 250_000
    for t in stamps:
        lines.append(f"{t + 125_000},{prev + 125_000},2.0,0.1,0,0,0,0.05,{t},{prev}\n")
        prev = t
    (root / "gt" / "radar_odometry.csv").write_text("".join(lines))
    (root / "vo").mkdir()
    vo = ["source_timestamp,destination_timestamp,x,y,z,roll,pitch,yaw\n"]
    prev = stamps[0] - 500_000
    for _ in range(6):
        t = prev + 200_000
        vo.append(f"{t},{prev},1.6,0,0,0,0,-0.02\n")
        prev = t
    (root / "vo" / "vo.csv").write_text("".join(vo))
    velo = root / "velodyne_left"
    velo.mkdir()
    rng = np.random.default_rng(1)
    sweeps = []
    for k in range(2):
        pts = rng.normal(size=(4, 100 + k)).astype("<f4")  # planar: x..., y..., z..., i...
        t = stamps[0] + 50_000 * k
        pts.tofile(velo / f"{t}.bin")
        sweeps.append((t, pts))
    (root / "velodyne_left.timestamps").write_text("".join(f"{t} 1\n" for t, _ in sweeps))
    if with_extrinsics:
        (root / "extrinsics").mkdir()
        (root / "extrinsics" / "radar.txt").write_text("0 0 0 0 0 0\n")
        (root / "extrinsics" / "velodyne_left.txt").write_text("0.5 0.3 -0.2 0 0 0.1\n")
    return {"stamps": stamps, "sweeps": sweeps}


def test_oxford_fixture_lidar_vo_and_extrinsics(tmp_path):
    fx = _write_oxford_fixture(tmp_path / "seq")
    out = tmp_path / "session"
    get_converter("oxford")(tmp_path / "seq", out, storage="sqlite3", progress=False)
    with Session(out, require=[TOPIC_RADAR, TOPIC_LIDAR, TOPIC_GT, TOPIC_ODOM]) as session:
        assert len(session) == 3
        frames = list(session.lidar_frames())
        assert [f.stamp_ns for f in frames] == [t * 1000 for t, _ in fx["sweeps"]]
        for frame, (_, planar) in zip(frames, fx["sweeps"], strict=True):
            x, y, z, i = planar.astype(np.float64)
            # Oxford sensor frame (y right, z down), lidar at (0.5, 0.3, -0.2) yawed 0.1 rad clockwise
            ox = 0.5 + math.cos(0.1) * x - math.sin(0.1) * y
            oy = 0.3 + math.sin(0.1) * x + math.cos(0.1) * y
            oz = -0.2 + z
            expect = np.stack([ox, -oy, -oz, i], axis=1)  # REP-103 radar frame
            assert np.allclose(frame.points, expect, atol=1e-5)
        radar = list(session.radar_frames())
        rel = radar[0].gt.inverse() @ radar[1].gt
        assert rel.x == pytest.approx(2.0, abs=0.05) and rel.y < 0 and rel.yaw == pytest.approx(-0.05, abs=1e-3)
        ts, poses, twists = session.odometry()
        assert len(ts) >= 4
        assert np.allclose(twists[1:, 0], 1.6 / 0.2) and np.allclose(twists[1:, 2], 0.02 / 0.2)
        assert radar[1].odom is not None


def test_oxford_bad_inputs(tmp_path):
    _write_oxford_fixture(tmp_path / "seq", with_extrinsics=False)
    with pytest.raises(BadInputError, match="extrinsics"):
        get_converter("oxford")(tmp_path / "seq", tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()
    (tmp_path / "noradar").mkdir()
    with pytest.raises(BadInputError, match="no radar/ folder"):
        get_converter("oxford")(tmp_path / "noradar", tmp_path / "out", progress=False)
    (tmp_path / "seq" / "gt" / "radar_odometry.csv").write_text("a,b\n1,2\n")
    (tmp_path / "seq" / "extrinsics").mkdir()
    (tmp_path / "seq" / "extrinsics" / "radar.txt").write_text("0 0 0 0 0 0\n")
    (tmp_path / "seq" / "extrinsics" / "velodyne_left.txt").write_text("0 0 0 0 0\n")
    with pytest.raises(BadInputError, match="lacks column"):
        get_converter("oxford")(tmp_path / "seq", tmp_path / "out", progress=False)
    with pytest.raises(BadInputError, match="unknown"):
        get_converter("kitti")


def test_oxford_ins_ground_truth(tmp_path):
    seq = tmp_path / "seq"
    pngs = sample_pngs()[:2]
    (seq / "radar").mkdir(parents=True)
    for p in pngs:
        (seq / "radar" / p.name).symlink_to(p)
    (seq / "gps").mkdir()
    t0 = int(pngs[0].stem) - 500_000
    rows = ["timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,"
            "velocity_north,velocity_east,velocity_down,roll,pitch,yaw\n"]
    for k in range(20):  # heading east (INS yaw pi/2) at 10 m/s
        rows.append(f"{t0 + k * 100_000},INS_SOLUTION_GOOD,51.7,-1.2,100,5735000.0,{620000.0 + k},0,30U,"
                    f"0,10,0,0,0,{math.pi / 2}\n")
    (seq / "gps" / "ins.csv").write_text("".join(rows))
    out = tmp_path / "s"
    get_converter("oxford")(seq, out, progress=False)
    with Session(out) as session:
        frame = session[0]
        assert frame.gt.yaw == pytest.approx(0.0, abs=1e-9)  # east = +x of the ENU map
        assert frame.gt.x == pytest.approx((frame.stamp_ns / 1000 - t0) * 1e-5, abs=1e-6)
        assert frame.gt.y == pytest.approx(0.0)


def _write_mulran_fixture(root: Path) -> dict:
    rng = np.random.default_rng(2)
    polar = root / "sensor_data" / "radar" / "polar"
    polar.mkdir(parents=True)
    ouster = root / "sensor_data" / "Ouster"
    ouster.mkdir(parents=True)
    t0 = 1_566_535_000_000_000_000
    radar, lidar = [], []
    for k in range(3):
        img = np.zeros((3360, 400), dtype=np.uint8)  # range rows x azimuth columns
        img[rng.integers(0, 3360, 2000), rng.integers(0, 400, 2000)] = rng.integers(1, 256, 2000)
        t = t0 + k * 250_000_000
        cv2.imwrite(str(polar / f"{t}.png"), img)
        radar.append((t, img))
    # MulRan's Oxford-layout variant of the same product
    var = PolarScan.from_mulran(radar[0][1], (t0 + 750_000_000) // 1000).to_oxford_array()
    cv2.imwrite(str(polar / f"{t0 + 750_000_000}.png"), var)
    radar.append((t0 + 750_000_000, radar[0][1]))
    cv2.imwrite(str(polar / f"{t0 + 5_000_000_000}.png"), radar[0][1])  # not listed in data_stamp.csv
    for k in range(4):
        pts = rng.normal(size=(64 * 16, 4)).astype("<f4")
        t = t0 + k * 100_000_000
        pts.tofile(ouster / f"{t}.bin")
        lidar.append((t, pts))
    poses = []
    lines = []
    for k in range(12):
        t = t0 - 100_000_000 + k * 100_000_000
        yaw = 0.3 + 0.01 * k
        c, s = math.cos(yaw), math.sin(yaw)
        x, y = 353_000.0 + 1.0 * k, 4_026_000.0 + 0.5 * k
        lines.append(",".join(str(v) for v in (t, c, -s, 0, x, s, c, 0, y, 0, 0, 1, 20.0)) + "\n")
        poses.append((t, x, y, yaw))
    (root / "global_pose.csv").write_text("".join(lines))
    stamps = [(t, "radar") for t, _ in radar] + [(t, "ouster") for t, _ in lidar] + [(t0, "gps")]
    (root / "sensor_data" / "data_stamp.csv").write_text("".join(f"{t},{n}\n" for t, n in sorted(stamps)))
    return {"radar": radar, "lidar": lidar, "poses": poses}


def test_mulran_fixture(tmp_path):
    fx = _write_mulran_fixture(tmp_path / "KAIST01")
    out = tmp_path / "session"
    assert rll(["convert", "mulran", str(tmp_path / "KAIST01"), "--out", str(out),
                "--base-to-lidar", "1.7,0,3.14159"]) == 0
    with Session(out, require=[TOPIC_RADAR, TOPIC_LIDAR, TOPIC_GT]) as session:
        assert session.info.radar.range_bins == 3360
        assert session.info.radar.range_resolution_m == pytest.approx(0.0595238)
        assert session.info.base_to_lidar == Pose2(1.7, 0.0, 3.14159)
        x0, y0 = session.info.provenance["map_origin"]
        assert (x0, y0) == (353_000.0, 4_026_000.0)
        frames = list(session.radar_frames())
        assert len(frames) == len(fx["radar"])  # the file missing from data_stamp.csv is left out
        for frame, (t, img) in zip(frames, fx["radar"], strict=True):
            assert frame.stamp_ns == t
            assert frame.scan.shape == (400, 3360)
            assert np.array_equal(np.rint(frame.scan.intensities * 255).astype(np.uint8), img.T)
            k = (t - fx["poses"][0][0]) / 100_000_000
            assert frame.gt.x == pytest.approx(1.0 * k, abs=1e-6) and frame.gt.y == pytest.approx(0.5 * k, abs=1e-6)
            assert frame.gt.yaw == pytest.approx(0.3 + 0.01 * k, abs=1e-9)
        lidar = list(session.lidar_frames())
        assert [f.stamp_ns for f in lidar] == [t for t, _ in fx["lidar"]]
        for frame, (_, pts) in zip(lidar, fx["lidar"], strict=True):
            assert np.array_equal(frame.points, pts)


def test_mulran_bad_inputs(tmp_path):
    seq = tmp_path / "seq"
    (seq / "sensor_data" / "radar" / "polar").mkdir(parents=True)
    with pytest.raises(BadInputError, match="no radar"):
        get_converter("mulran")(seq, tmp_path / "o", progress=False)
    cv2.imwrite(str(seq / "sensor_data" / "radar" / "polar" / "100.png"), np.zeros((300, 300), np.uint8))
    with pytest.raises(BadInputError, match="shape"):
        get_converter("mulran")(seq, tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["seq"]
    (seq / "global_pose.csv").write_text("1,2,3\n")
    with pytest.raises(BadInputError, match="13 values"):
        get_converter("mulran")(seq, tmp_path / "o", progress=False)
