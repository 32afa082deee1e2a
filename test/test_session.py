"""Session bags: write with SessionWriter, read back with plain rosbags and with Session."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import require_oxford

from radar_lidar_loc.datasets import (
    TOPIC_GT,
    TOPIC_LIDAR,
    TOPIC_ODOM,
    TOPIC_RADAR,
    TOPIC_TYPES,
    Session,
    SessionInfo,
    SessionWriter,
)
from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2, quaternion_to_yaw
from radar_lidar_loc.radar import PolarScan, RadarParams

SPEED = 9.0  # m/s of the synthetic drive
YAW_RATE = 0.05  # rad/s


def real_scans() -> list[PolarScan]:
    pngs = sorted(require_oxford("radar").glob("*.png"))
    return [PolarScan.from_oxford_png(p) for p in pngs]


def truth(t_s: float) -> Pose2:
    """Synthetic ground truth: a constant-curvature drive (x, y linear-ish, yaw linear in time)."""
    yaw = YAW_RATE * t_s
    return Pose2(SPEED * t_s, 0.5 * SPEED * YAW_RATE * t_s * t_s, yaw)


def synthetic_scan(stamp_us: int, seed: int) -> PolarScan:
    rng = np.random.default_rng(seed)
    raw = rng.integers(0, 256, size=(400, 200), dtype=np.uint8)
    return PolarScan.from_azimuth_rows(raw, stamp_us, RadarParams(range_bins=200))


def write_session(path: Path, storage: str) -> dict:
    """11 real scans + 3 synthetic scans, lidar at 10 Hz, gt at 20 Hz, odom at 50 Hz."""
    scans = real_scans()
    t0_us = scans[0].timestamps_us[0] - 100_000
    last_us = scans[-1].timestamps_us[-1] + 400_000
    synth = [synthetic_scan(int(last_us + k * 250_000), k) for k in range(3)]
    rng = np.random.default_rng(0)
    lidar = []
    info = SessionInfo(base_to_radar=Pose2(0.1, 0.0, 0.02), base_to_lidar=Pose2(-0.2, 0.05, -0.01),
                       lidar={"model": "HDL-32E", "rate_hz": 10.0, "mount_z_m": 1.8},
                       provenance={"source": "test", "seed": np.int64(3)})
    end_us = synth[-1].timestamps_us[-1] + 100_000
    with SessionWriter(path, info, storage=storage) as w:
        for t_us in range(int(t0_us), int(end_us), 20_000):  # odom 50 Hz
            t = (t_us - t0_us) * 1e-6
            w.write_odom(t_us * 1000, truth(t) @ Pose2(0.01 * t, 0, 0), (SPEED, 0.0, YAW_RATE),
                         np.diag([0.01, 0.02, 0.003]), np.diag([0.1, 0.1, 0.01]))
        for t_us in range(int(t0_us), int(end_us), 50_000):  # gt 20 Hz
            w.write_ground_truth(t_us * 1000, truth((t_us - t0_us) * 1e-6))
        for t_us in range(int(t0_us), int(end_us), 100_000):  # lidar 10 Hz
            pts = rng.normal(size=(500 + len(lidar), 4)).astype(np.float32)
            lidar.append((t_us * 1000, pts))
            w.write_lidar(t_us * 1000, pts)
        for s in scans + synth:
            w.write_radar(s)
    return {"scans": scans + synth, "lidar": lidar, "t0_us": int(t0_us), "info": info}


@pytest.fixture(scope="module", params=["mcap", "sqlite3"])
def written(request, tmp_path_factory):
    path = tmp_path_factory.mktemp(request.param) / "session"
    data = write_session(path, request.param)
    data["path"] = path
    data["storage"] = request.param
    return data


def test_plain_rosbags_reads_contract_topics(written):
    from rosbags.highlevel import AnyReader

    path = written["path"]
    scans = written["scans"]
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9
    assert meta["storage_identifier"] == written["storage"]
    if written["storage"] == "sqlite3":
        assert (meta["compression_mode"], meta["compression_format"]) == ("message", "zstd")
    else:
        assert meta["compression_mode"] == ""  # MCAP chunk compression, invisible to rosbag2
    size = sum(f.stat().st_size for f in path.iterdir())
    assert size < 0.6 * sum(s.to_oxford_array().nbytes for s in scans)  # zstd did something

    with AnyReader([path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == TOPIC_TYPES
        radar_conn = [c for c in reader.connections if c.topic == TOPIC_RADAR]
        got = []
        for conn, ts, raw in reader.messages(connections=radar_conn):
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            assert stamp == ts
            assert msg.header.frame_id == "radar" and msg.encoding == "mono8"
            assert msg.step == msg.width and len(msg.data) == msg.height * msg.width
            got.append((stamp, msg.data.reshape(msg.height, msg.width)))
        assert len(got) == len(scans)
        for (stamp, arr), scan in zip(got, scans, strict=True):
            assert stamp == scan.stamp_us * 1000 == scan.timestamps_us[len(scan.timestamps_us) // 2] * 1000
            assert np.array_equal(arr, scan.to_oxford_array())
        for conn, _, raw in reader.messages(connections=[c for c in reader.connections if c.topic != TOPIC_RADAR]):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == TOPIC_LIDAR:
                assert msg.header.frame_id == "lidar"
                assert [(f.name, f.offset, f.datatype) for f in msg.fields] == [
                    ("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7)]
                assert msg.point_step == 16 and msg.height == 1
            elif conn.topic == TOPIC_ODOM:
                assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_link")
                cov = np.asarray(msg.pose.covariance).reshape(6, 6)
                assert cov[0, 0] == pytest.approx(0.01) and cov[5, 5] == pytest.approx(0.003)
                assert all(cov[k, k] > 0 for k in range(6))
                assert np.allclose(cov, cov.T)
                tcov = np.asarray(msg.twist.covariance).reshape(6, 6)
                assert tcov[0, 0] == pytest.approx(0.1) and all(tcov[k, k] > 0 for k in range(6))
            else:
                assert msg.header.frame_id == "map"


def test_session_radar_round_trip_bit_exact(written):
    scans = written["scans"]
    with Session(written["path"]) as session:
        assert len(session) == len(scans)
        assert session.info.base_to_radar == Pose2(0.1, 0.0, 0.02)
        assert session.info.lidar["mount_z_m"] == 1.8 and session.info.provenance["seed"] == 3
        frames = list(session.radar_frames())
        assert [f.stamp_ns for f in frames] == sorted(f.stamp_ns for f in frames)
        for frame, scan in zip(frames, scans, strict=True):
            assert frame.scan.shape == scan.shape
            assert np.array_equal(frame.scan.to_oxford_array(), scan.to_oxford_array())
            assert np.array_equal(frame.scan.timestamps_us, scan.timestamps_us)
            assert np.array_equal(frame.scan.encoder_values, scan.encoder_values)
        assert frames[0].scan.shape == (400, 3768)
        # indexing gives the same frames as iteration, negative indices too
        for i in (0, 5, len(scans) - 1, -1, -len(scans)):
            assert session[i].stamp_ns == frames[i].stamp_ns
            assert np.array_equal(session[i].scan.intensities, frames[i].scan.intensities)
        with pytest.raises(IndexError):
            session[len(scans)]


def test_session_poses_interpolated_at_scan_stamp(written):
    t0_us = written["t0_us"]
    with Session(written["path"]) as session:
        for frame in session.radar_frames():
            t = (frame.stamp_ns / 1000 - t0_us) * 1e-6
            expect = truth(t)
            # gt at 20 Hz: linear interpolation of a quadratic y is off by < v*w*dt^2/8
            assert frame.gt.distance(expect) < 0.01
            assert frame.gt.yaw == pytest.approx(expect.yaw, abs=1e-9)
            odom_expect = expect @ Pose2(0.01 * t, 0, 0)
            assert frame.odom.distance(odom_expect) < 0.01
        stamps, poses = session.ground_truth()
        assert stamps.dtype == np.int64 and poses.shape == (len(stamps), 3)
        assert np.all(np.diff(stamps) > 0)
        ts, op, tw = session.odometry()
        assert op.shape == tw.shape == (len(ts), 3)
        assert np.allclose(tw, [SPEED, 0.0, YAW_RATE])
        pc, tc = session.odometry_covariances()
        assert np.allclose(pc[0], np.diag([0.01, 0.02, 0.003])) and np.allclose(tc[-1], np.diag([0.1, 0.1, 0.01]))
        assert math.isclose(quaternion_to_yaw(0, 0, math.sin(0.25), math.cos(0.25)), 0.5)


def test_session_lidar_frames_exact(written):
    with Session(written["path"], require=[TOPIC_LIDAR, TOPIC_GT]) as session:
        frames = list(session.lidar_frames())
        assert len(frames) == len(written["lidar"])
        for frame, (stamp, pts) in zip(frames, written["lidar"], strict=True):
            assert frame.stamp_ns == stamp
            assert frame.points.dtype == np.float32 and np.array_equal(frame.points, pts)
            assert frame.gt is not None
        topics = [t for t, _, _ in session.messages([TOPIC_GT, TOPIC_ODOM])]
        assert set(topics) == {TOPIC_GT, TOPIC_ODOM}
        raw = list(session.raw_messages([TOPIC_RADAR]))
        assert len(raw) == len(written["scans"]) and all(r[1] == TOPIC_TYPES[TOPIC_RADAR] for r in raw)


def test_writer_leaves_nothing_half_written(tmp_path):
    out = tmp_path / "s"
    with pytest.raises(RuntimeError):
        with SessionWriter(out, SessionInfo()) as w:
            w.write_ground_truth(1000, Pose2())
            raise RuntimeError("simulated crash")
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []
    # existing output: refused, or replaced only once the new one is complete
    with SessionWriter(out, SessionInfo(provenance={"v": 1})) as w:
        w.write_ground_truth(1000, Pose2())
    with pytest.raises(BadInputError, match="already exists"):
        SessionWriter(out, SessionInfo())
    with pytest.raises(RuntimeError):
        with SessionWriter(out, SessionInfo(provenance={"v": 2}), overwrite=True) as w:
            raise RuntimeError("crash while overwriting")
    assert Session(out).info.provenance == {"v": 1}
    with SessionWriter(out, SessionInfo(provenance={"v": 2}), overwrite=True) as w:
        w.write_ground_truth(2000, Pose2(1, 2, 0.5))
    s = Session(out)
    assert s.info.provenance == {"v": 2}
    assert len(s) == 0 and s.ground_truth()[1].tolist() == [[1.0, 2.0, 0.5]]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]
    with pytest.raises(BadInputError, match="storage"):
        SessionWriter(tmp_path / "x", SessionInfo(), storage="bag1")


def _tiny_bag(path: Path, topics: dict[str, str]) -> None:
    """A bag written with plain rosbags (no SessionWriter), for bad-input cases."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for topic, msgtype in topics.items():
            w.add_connection(topic, msgtype, typestore=ts)


def test_bad_inputs(tmp_path):
    with pytest.raises(BadInputError, match="does not exist"):
        Session(tmp_path / "nope")
    (tmp_path / "file.mcap").write_bytes(b"not a bag")
    with pytest.raises(BadInputError, match="not a directory"):
        Session(tmp_path / "file.mcap")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BadInputError, match="no metadata.yaml"):
        Session(tmp_path / "empty")
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}\n")
    (garbage / "session.yaml").write_text(yaml.safe_dump(SessionInfo().to_dict()))
    with pytest.raises(BadInputError, match="cannot be read"):
        Session(garbage)

    plain = tmp_path / "plain"
    _tiny_bag(plain, {TOPIC_RADAR: TOPIC_TYPES[TOPIC_RADAR], TOPIC_GT: TOPIC_TYPES[TOPIC_GT]})
    with pytest.raises(BadInputError, match="no session.yaml"):
        Session(plain)
    (plain / "session.yaml").write_text("radar: [unclosed\n")
    with pytest.raises(BadInputError, match="not valid YAML"):
        Session(plain)
    bad = SessionInfo().to_dict()
    bad["format_version"] = 99
    (plain / "session.yaml").write_text(yaml.safe_dump(bad))
    with pytest.raises(BadInputError, match="format_version"):
        Session(plain)
    bad = SessionInfo().to_dict()
    del bad["radar"]["range_bins"]
    (plain / "session.yaml").write_text(yaml.safe_dump(bad))
    with pytest.raises(BadInputError, match="range_bins"):
        Session(plain)
    bad = SessionInfo().to_dict()
    bad["extrinsics"]["base_link_to_lidar"] = {"x": 0}
    (plain / "session.yaml").write_text(yaml.safe_dump(bad))
    with pytest.raises(BadInputError, match="base_link_to_lidar.y"):
        Session(plain)
    (plain / "session.yaml").write_text(yaml.safe_dump(SessionInfo().to_dict()))
    session = Session(plain)
    assert session.topics == {TOPIC_RADAR: 0, TOPIC_GT: 0} and len(session) == 0
    with pytest.raises(BadInputError, match="lacks topic.*/lidar/points"):
        Session(plain, require=[TOPIC_LIDAR, TOPIC_GT])
    with pytest.raises(BadInputError, match="no /odom topic"):
        session.odometry()

    wrong = tmp_path / "wrong"
    _tiny_bag(wrong, {TOPIC_RADAR: "sensor_msgs/msg/CompressedImage"})
    (wrong / "session.yaml").write_text(yaml.safe_dump(SessionInfo().to_dict()))
    with pytest.raises(BadInputError, match="expected sensor_msgs/msg/Image"):
        Session(wrong)
    other = tmp_path / "other"
    _tiny_bag(other, {"/chatter": "std_msgs/msg/String"})
    (other / "session.yaml").write_text(yaml.safe_dump(SessionInfo().to_dict()))
    with pytest.raises(BadInputError, match="none of the session topics"):
        Session(other)
