"""Bags any tool reads: simulated and converted sessions and the result bags, read with readers
other than the rosbags that wrote them. mcap bags: the official `mcap` reader with its ROS 2
decoder (`mcap-ros2-support`), which parses the message definitions stored in the file; sqlite3
bags: Python's sqlite3 (no other reader exists), decoded with rosbags' CDR deserializer. Each is
checked against what we wrote: message counts per topic, every bag timestamp against its header
stamp, and one decoded message per topic field by field."""

from __future__ import annotations

import contextlib
import io
import math
import signal
import sqlite3
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from conftest import OXFORD_DIR, require_oxford
from rosbags.typesys import Stores, get_typestore

from radar_lidar_loc.cli import main as rll
from radar_lidar_loc.datasets.session import TOPIC_GT, TOPIC_RADAR, TOPIC_TYPES, Session
from radar_lidar_loc.evaluation.result_bag import (
    RESULT_TOPICS,
    TOPIC_CARTESIAN,
    TOPIC_DIAGNOSTICS,
    TOPIC_MAP,
    TOPIC_MAP_LOCAL,
    TOPIC_POSE,
    TOPIC_RADAR_ODOM,
    TOPIC_TF,
    Estimate,
    read_recording,
    write_result_bag,
)
from radar_lidar_loc.evaluation.tum import read_tum
from radar_lidar_loc.geometry import Pose2, quaternion_to_yaw
from radar_lidar_loc.mapping import MapStore
from radar_lidar_loc.mapping.occupancy_grid import FULL_MAP_RESOLUTION_M, LOCAL_WINDOW_RESOLUTION_M, LOCAL_WINDOW_SIZE_M

REPO = Path(__file__).resolve().parents[1]
_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


# ----------------------------------------------------------------------------------- independent readers
def mcap_file(bag_dir: Path) -> Path:
    files = sorted(bag_dir.glob("*.mcap"))
    assert len(files) == 1, f"{bag_dir} holds {files}"
    return files[0]


def read_mcap(bag_dir: Path) -> tuple[dict[str, str], dict[str, int], dict[str, object]]:
    """With the mcap reader alone: topic -> schema name, topic -> messages (every message decoded
    and counted, beside the summary's statistics), topic -> its first decoded message. Asserts that
    every message's log time is its header stamp (docs/contracts.md §1)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with mcap_file(bag_dir).open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, "mcap file without a summary"
        types = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr" and summary.schemas[ch.schema_id].encoding == "ros2msg", ch.topic
        stats = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        counts: dict[str, int] = {}
        first: dict[str, object] = {}
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            first.setdefault(channel.topic, decoded)
            stamps = ([t.header.stamp for t in decoded.transforms] if channel.topic == TOPIC_TF
                      else [decoded.header.stamp])
            for st in stamps:
                assert st.sec * 1_000_000_000 + st.nanosec == message.log_time, (channel.topic, message.log_time)
    assert counts == stats
    return types, counts, first


def assert_same(theirs, ours, where: str = "msg") -> None:
    """A message decoded by another reader (`theirs`) equals a rosbags message (`ours`), field by
    field (arrays as their values)."""
    if hasattr(ours, "__msgtype__"):  # a message: its fields as the definition lists them (no constants)
        for name, _ in _TYPESTORE.fielddefs[ours.__msgtype__][1]:
            assert_same(getattr(theirs, name), getattr(ours, name), f"{where}.{name}")
    elif isinstance(ours, np.ndarray):
        mine = np.frombuffer(theirs, ours.dtype) if isinstance(theirs, (bytes, bytearray)) else np.asarray(theirs)
        assert mine.shape == ours.shape and np.array_equal(mine.astype(ours.dtype), ours), where
    elif isinstance(ours, list):
        assert len(theirs) == len(ours), where
        for i, (a, b) in enumerate(zip(theirs, ours)):
            assert_same(a, b, f"{where}[{i}]")
    elif isinstance(ours, float) and math.isnan(ours):
        assert math.isnan(theirs), where
    else:
        assert theirs == ours, (where, theirs, ours)


def first_rosbags_messages(session_dir: Path) -> dict[str, object]:
    """topic -> its first message as rosbags reads it (through the session reader)."""
    first: dict[str, object] = {}
    for topic, _, msg in Session(session_dir).messages():
        first.setdefault(topic, msg)
    return first


def metadata_counts(bag_dir: Path) -> dict[str, int]:
    meta = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}


def check_session_with_mcap(session_dir: Path) -> dict[str, int]:
    """Types, counts and first messages of a session bag: the mcap reader against rosbags."""
    types, counts, first = read_mcap(session_dir)
    assert types == {t: TOPIC_TYPES[t] for t in types}, types
    session = Session(session_dir)
    assert counts == session.topics == metadata_counts(session_dir)
    ours = first_rosbags_messages(session_dir)
    assert set(ours) == set(first)
    for topic, msg in ours.items():
        assert_same(first[topic], msg, topic)
    radar = first[TOPIC_RADAR]
    info = session.info.radar
    assert (radar.height, radar.width, radar.encoding, radar.header.frame_id) == (
        info.azimuths, 11 + info.range_bins, "mono8", "radar")
    assert first[TOPIC_GT].header.frame_id == "map"
    return counts


def _rll(args: list[str]) -> str:
    """`rll ARGS` in this process -> what it printed; fails the test on a non-zero exit."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        code = rll(args)
    assert code == 0, out.getvalue()[-3000:]
    return out.getvalue()


# ----------------------------------------------------------------------------------- sessions
@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> Path:
    """A small simulated town (two drives of ~25 m), mcap."""
    out = tmp_path_factory.mktemp("sim") / "sim"
    _rll(["simulate", "--world", "urban", "--seed", "5", "--length-m", "25", "--out", str(out)])
    return out


@pytest.fixture(scope="module")
def oxford(tmp_path_factory) -> tuple[Path, Path]:
    """(the real Oxford sample converted, as it is, to a session; a map store built from it)."""
    require_oxford("radar")
    root = tmp_path_factory.mktemp("oxford")
    _rll(["convert", "oxford", str(OXFORD_DIR), "--out", str(root / "session")])
    _rll(["build-map", str(root / "session"), "--out", str(root / "map"), "--no-progress"])
    return root / "session", root / "map"


def test_simulated_sessions_read_with_the_mcap_reader(sim):
    for name in ("map_session", "query_session"):
        counts = check_session_with_mcap(sim / name)
        assert set(counts) == set(TOPIC_TYPES), (name, counts)  # a simulated drive has all four topics
        # The simulator's rates: radar 4 Hz, lidar 2 Hz, odometry and ground truth 20 Hz.
        assert counts["/ground_truth/pose"] == counts["/odom"] > 4 * counts[TOPIC_RADAR] > 0, counts
        assert counts[TOPIC_RADAR] >= counts["/lidar/points"] > 0, counts


def test_converted_oxford_session_reads_with_the_mcap_reader(oxford):
    session, _ = oxford
    counts = check_session_with_mcap(session)
    pngs = sorted((OXFORD_DIR / "radar").glob("*.png"))
    assert counts[TOPIC_RADAR] == len(pngs) == 11
    assert "/odom" not in counts  # the sample has no wheel odometry: the topic is left out
    # The first scan's pixels, read by the mcap reader alone, are the dataset's PNG byte for byte.
    _, _, first = read_mcap(session)
    radar = first[TOPIC_RADAR]
    image = np.frombuffer(radar.data, np.uint8).reshape(radar.height, radar.width)
    assert np.array_equal(image, cv2.imread(str(pngs[0]), cv2.IMREAD_GRAYSCALE))


def test_sqlite3_session_reads_with_sqlite(tmp_path):
    """sqlite3 storage (the real sample converted with --storage sqlite3): the topics table and
    message counts with Python's sqlite3; messages are rosbag2 zstd-compressed one by one, decoded
    with rosbags' CDR deserializer."""
    import zstandard

    require_oxford("radar")
    bag = tmp_path / "session"
    # With simulated wheel odometry, so that all four session topics are there.
    _rll(["convert", "oxford", str(OXFORD_DIR), "--out", str(bag), "--storage", "sqlite3",
          "--odometry-noise", "scale=1.05,yaw_bias_deg=0.29,sigma_m=0.02,seed=0"])
    dbs = sorted(bag.glob("*.db3"))
    assert len(dbs) == 1, dbs
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert (meta["storage_identifier"], meta["compression_mode"], meta["compression_format"]) == (
        "sqlite3", "message", "zstd")
    with contextlib.closing(sqlite3.connect(f"file:{dbs[0]}?mode=ro", uri=True)) as db:
        topics = {name: (tid, msgtype, fmt) for tid, name, msgtype, fmt in
                  db.execute("SELECT id, name, type, serialization_format FROM topics")}
        assert {t: v[1] for t, v in topics.items()} == TOPIC_TYPES
        assert {v[2] for v in topics.values()} == {"cdr"}
        counts = {t: db.execute("SELECT COUNT(*) FROM messages WHERE topic_id = ?", (v[0],)).fetchone()[0]
                  for t, v in topics.items()}
        first = {t: db.execute("SELECT timestamp, data FROM messages WHERE topic_id = ? ORDER BY timestamp, id "
                               "LIMIT 1", (v[0],)).fetchone() for t, v in topics.items()}
    assert counts == Session(bag).topics == metadata_counts(bag)
    assert all(n > 0 for n in counts.values()), counts
    ts = _TYPESTORE
    ours = first_rosbags_messages(bag)
    for topic, (stamp, blob) in first.items():
        msg = ts.deserialize_cdr(zstandard.ZstdDecompressor().decompress(blob), TOPIC_TYPES[topic])
        assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == stamp, topic
        assert ts.serialize_cdr(msg, TOPIC_TYPES[topic]).tobytes() == ts.serialize_cdr(
            ours[topic], TOPIC_TYPES[topic]).tobytes(), topic


# ----------------------------------------------------------------------------------- result bags
def test_the_map_message_is_the_map_servers(oxford):
    """/map and /map/local in a result bag are the messages map_server publishes: the rosbags
    message of the core's builder, serialized and read back by rclpy, is the node's message."""
    from nav_msgs.msg import OccupancyGrid
    from rclpy.serialization import deserialize_message

    from radar_lidar_loc.mapping.occupancy_grid import occupancy_grid_msg
    from radar_lidar_loc.ros.conversions import ns_to_stamp
    from radar_lidar_loc.ros.map_server_node import grid_to_msg

    ts = _TYPESTORE
    store = MapStore(oxford[1])
    stamp = 1_547_131_046_476_548_000
    full = store.full_map(FULL_MAP_RESOLUTION_M)
    x, y, _ = store.keyframe_data().poses[0]  # the drive's start, 134 m from the map's edge at x = 0
    window = store.occupancy_grid_window(x, y, 300.0, 0.25)
    assert (window.data < 0).any()  # it reaches past the map's edge: unknown cells
    for grid in (full, window):
        assert (grid.data > 0).any() and (grid.data == 0).any()
        ours = ts.serialize_cdr(occupancy_grid_msg(grid, "map", stamp, ts.types.__getitem__),
                                "nav_msgs/msg/OccupancyGrid").tobytes()
        # Compared as messages: rclpy's CDR leaves its padding bytes uninitialised.
        assert deserialize_message(ours, OccupancyGrid) == grid_to_msg(grid, "map", ns_to_stamp(stamp))


def check_result_bag(bag: Path, session_dir: Path, map_dir: Path) -> tuple[dict[str, int], dict[str, object]]:
    """What every result bag holds, read with the mcap reader: its topics and types, the session's
    radar and ground truth unchanged, the Cartesian image of the first scan, the map as the map
    store gives it, and /tf, /radar_odom at the /radar_pose stamps. -> (counts, first messages)."""
    types, counts, first = read_mcap(bag)
    assert types == {t: RESULT_TOPICS[t] for t in types} and set(types) == set(RESULT_TOPICS), types
    session = Session(session_dir)
    assert counts[TOPIC_RADAR] == counts[TOPIC_CARTESIAN] == session.topics[TOPIC_RADAR]
    assert counts[TOPIC_GT] == session.topics[TOPIC_GT]
    assert counts[TOPIC_MAP] == 1 and counts[TOPIC_MAP_LOCAL] >= 1
    assert counts[TOPIC_POSE] >= 1
    ours = first_rosbags_messages(session_dir)
    for topic in (TOPIC_RADAR, TOPIC_GT):
        assert_same(first[topic], ours[topic], topic)
    # The Cartesian image: the first scan through PolarScan.to_cartesian, mono8, in the radar frame.
    frame = next(iter(session.radar_frames()))
    cart = first[TOPIC_CARTESIAN]
    assert (cart.encoding, cart.header.frame_id, cart.height, cart.width, cart.step) == ("mono8", "radar", 600, 600, 600)
    want = np.rint(np.clip(frame.scan.to_cartesian(0.25, 600), 0, 1) * 255).astype(np.uint8)
    got = np.frombuffer(cart.data, np.uint8).reshape(600, 600)
    assert np.array_equal(got, want) and got.max() > 50
    # The whole map at map_server's resolution, origin at the outer corner of cell (0, 0).
    store = MapStore(map_dir)
    full = store.full_map(FULL_MAP_RESOLUTION_M)
    m = first[TOPIC_MAP]
    assert m.header.frame_id == "map" and (m.info.width, m.info.height) == (full.width, full.height)
    assert (m.info.origin.position.x, m.info.origin.position.y, m.info.origin.orientation.w) == (
        full.origin_x, full.origin_y, 1.0)
    assert np.array_equal(np.asarray(m.data, np.int8), full.data.reshape(-1))
    # /map/local: map_server's window around the first estimate.
    pose = first[TOPIC_POSE].pose.pose
    local = store.occupancy_grid_window(pose.position.x, pose.position.y, LOCAL_WINDOW_SIZE_M, LOCAL_WINDOW_RESOLUTION_M)
    ml = first[TOPIC_MAP_LOCAL]
    assert (ml.info.width, ml.info.height, ml.info.resolution) == (local.width, local.height, 0.25)
    assert np.array_equal(np.asarray(ml.data, np.int8), local.data.reshape(-1))
    assert ((ml.header.stamp.sec, ml.header.stamp.nanosec) ==
            (first[TOPIC_POSE].header.stamp.sec, first[TOPIC_POSE].header.stamp.nanosec))
    # /tf: map -> base_link at the pose; /radar_odom: the same pose, twist in base_link.
    tf = first[TOPIC_TF].transforms
    assert len(tf) == 1 and (tf[0].header.frame_id, tf[0].child_frame_id) == ("map", "base_link")
    assert (tf[0].transform.translation.x, tf[0].transform.translation.y) == (pose.position.x, pose.position.y)
    odom = first[TOPIC_RADAR_ODOM]
    assert (odom.header.frame_id, odom.child_frame_id) == ("map", "base_link")
    assert odom.pose.pose.position.x == pose.position.x and len(odom.twist.covariance) == 36
    cov = np.asarray(first[TOPIC_POSE].pose.covariance).reshape(6, 6)
    assert np.all(np.diag(cov)[[0, 1, 5]] > 0) and np.allclose(np.diag(cov)[2:5], 1e-6) and np.allclose(cov, cov.T)
    return counts, first


def test_eval_tracking_result_bag_on_the_real_sample(oxford, tmp_path):
    """`rll eval tracking --bag` on the converted real sample and its own map: the main method's
    estimates in the bag are its TUM trajectory, one /radar_pose, /tf, /radar_odom and
    /diagnostics per estimate."""
    session, map_dir = oxford
    out = tmp_path / "eval"
    printed = _rll(["eval", "tracking", "--map", str(map_dir), "--query", str(session), "--json", str(out / "e.json"),
                    "--tum", str(out / "e.tum"), "--methods", "shared_embedding", "--bag", str(out / "bag")])
    assert "result bag" in printed
    counts, first = check_result_bag(out / "bag", session, map_dir)
    stamps, poses = read_tum(out / "e.tum")
    n = len(stamps)
    assert n == 11, n  # the shared embedding localizes every scan of the sample
    for topic in (TOPIC_POSE, TOPIC_TF, TOPIC_RADAR_ODOM, TOPIC_DIAGNOSTICS):
        assert counts[topic] == n, (topic, counts)
    p = first[TOPIC_POSE]
    o = p.pose.pose.orientation
    assert p.header.stamp.sec + p.header.stamp.nanosec * 1e-9 == pytest.approx(stamps[0], abs=1e-6)
    assert (p.pose.pose.position.x, p.pose.pose.position.y) == pytest.approx(tuple(poses[0, :2]), abs=1e-5)
    assert quaternion_to_yaw(o.x, o.y, o.z, o.w) == pytest.approx(poses[0, 2], abs=1e-6)
    st = first[TOPIC_DIAGNOSTICS].status
    assert len(st) == 1 and st[0].name == "rll eval tracking: shared_embedding" and st[0].level == 0
    values = {kv.key: kv.value for kv in st[0].values}
    assert values["status"] == "tracking" and float(values["position_std_m"]) > 0
    # --max-frames: the bag ends with the last frame processed.
    short = tmp_path / "short"
    _rll(["eval", "tracking", "--map", str(map_dir), "--query", str(session), "--json", str(short / "e.json"),
          "--tum", str(short / "e.tum"), "--methods", "shared_embedding", "--max-frames", "4", "--bag", str(short / "bag")])
    _, counts4, _ = read_mcap(short / "bag")
    last = int(Session(session).radar_stamps()[3])
    gt_t, _ = Session(session).ground_truth()
    assert counts4[TOPIC_RADAR] == counts4[TOPIC_CARTESIAN] == 4 and counts4[TOPIC_POSE] <= 4, counts4
    assert counts4[TOPIC_GT] == int((gt_t <= last).sum()) < counts[TOPIC_GT], counts4
    # An existing bag is kept without --force.
    out2 = tmp_path / "again"
    code = rll(["eval", "tracking", "--map", str(map_dir), "--query", str(session), "--json", str(out2 / "e.json"),
                "--tum", str(out2 / "e.tum"), "--bag", str(out / "bag")])
    assert code == 2 and not (out2 / "e.json").exists()


def test_recorded_live_topics_go_into_the_result_bag(sim, tmp_path, ros_env, processes, monkeypatch):
    """The demo's path in small: the recorder (`pose_recorder --bag`) records /radar_pose,
    /radar_odom and /diagnostics from live publishers; the result bag holds them byte for byte and
    its /tf and /map/local follow the recorded poses."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message

    from radar_lidar_loc.ros.conversions import ns_to_stamp, pose_to_msg
    from radar_lidar_loc.ros.qos import reliable_qos

    session_dir = sim / "query_session"
    map_dir = tmp_path / "map"
    _rll(["build-map", str(sim / "map_session"), "--out", str(map_dir), "--no-progress"])
    gt_t, gt_p = Session(session_dir).ground_truth()
    stamps = Session(session_dir).radar_stamps()[::3]
    prefix, rec_bag = tmp_path / "poses", tmp_path / "live"
    rec = processes.python(["-m", "radar_lidar_loc.ros.pose_recorder", str(prefix), "--bag", str(rec_bag)], ros_env)
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):  # this process joins the recorder's domain
        monkeypatch.setenv(key, ros_env[key])
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    sent: dict[str, list] = {TOPIC_POSE: [], TOPIC_RADAR_ODOM: [], TOPIC_DIAGNOSTICS: []}
    cov = np.array([[0.04, 0.01, 0.0], [0.01, 0.05, 0.001], [0.0, 0.001, 0.0004]])
    try:
        node = rclpy.create_node("fake_tracker", context=ctx)
        pubs = {TOPIC_POSE: node.create_publisher(PoseWithCovarianceStamped, TOPIC_POSE, reliable_qos(10)),
                TOPIC_RADAR_ODOM: node.create_publisher(Odometry, TOPIC_RADAR_ODOM, reliable_qos(10)),
                TOPIC_DIAGNOSTICS: node.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, reliable_qos(10))}
        deadline = time.monotonic() + 60
        while any(p.get_subscription_count() == 0 for p in pubs.values()):
            assert time.monotonic() < deadline and rec.poll() is None, "the recorder never subscribed"
            time.sleep(0.1)
        rng = np.random.default_rng(0)
        for i, ns in enumerate(stamps):
            k = int(np.searchsorted(gt_t, ns))
            truth = Pose2.from_array(gt_p[min(k, len(gt_t) - 1)])
            pose = Pose2(truth.x + rng.normal(0, 0.2), truth.y + rng.normal(0, 0.2), truth.yaw)
            stamp = ns_to_stamp(int(ns))
            pmsg = pose_to_msg(pose, cov, stamp, "map")
            omsg = Odometry()
            omsg.header, omsg.child_frame_id, omsg.pose = pmsg.header, "base_link", pmsg.pose
            omsg.twist.twist.linear.x = 5.0
            dmsg = DiagnosticArray()
            dmsg.header.stamp = stamp
            dmsg.status = [DiagnosticStatus(level=DiagnosticStatus.OK, name="tracker: radar input", message=f"scan {i}")]
            for topic, msg in ((TOPIC_POSE, pmsg), (TOPIC_RADAR_ODOM, omsg), (TOPIC_DIAGNOSTICS, dmsg)):
                pubs[topic].publish(msg)
                sent[topic].append(msg)
            time.sleep(0.02)
        unstamped = DiagnosticArray()  # before /clock: stamp 0, left out
        pubs[TOPIC_DIAGNOSTICS].publish(unstamped)
        time.sleep(1.5)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    rec.send_signal(signal.SIGINT)
    assert rec.wait(timeout=30) == 0, rec.stdout.read()[-2000:]
    assert len(prefix.with_suffix(".csv").read_text().splitlines()) == len(stamps) + 1

    estimates, recorded = read_recording(rec_bag)
    assert [e.stamp_ns for e in estimates] == [int(s) for s in stamps]
    assert np.allclose(estimates[0].covariance, cov)
    classes = {TOPIC_POSE: PoseWithCovarianceStamped, TOPIC_RADAR_ODOM: Odometry, TOPIC_DIAGNOSTICS: DiagnosticArray}
    for topic, msgs in sent.items():  # as published (compared as messages: CDR padding is not initialised)
        assert [deserialize_message(raw, classes[topic]) for t, _, _, raw in recorded if t == topic] == msgs, topic
    bag = tmp_path / "result"
    counts = write_result_bag(bag, Session(session_dir), MapStore(map_dir), estimates, recorded=recorded)
    got, first = check_result_bag(bag, session_dir, map_dir)
    assert got == counts
    for topic in (TOPIC_POSE, TOPIC_RADAR_ODOM, TOPIC_DIAGNOSTICS, TOPIC_TF):
        assert got[topic] == len(stamps), (topic, got)
    assert first[TOPIC_DIAGNOSTICS].status[0].message == "scan 0"
    # The live messages are in the result bag byte for byte (raw records, read with the mcap reader).
    from mcap.reader import make_reader

    with mcap_file(bag).open("rb") as f:
        copied = [(ch.topic, msg.log_time, msg.data) for _, ch, msg in make_reader(f).iter_messages(
            topics=list(sent), log_time_order=True)]
    assert sorted(copied) == sorted((t, ns, raw) for t, _, ns, raw in recorded)
    assert first[TOPIC_RADAR_ODOM].twist.twist.linear.x == 5.0
    # Bad input gets a clear error: an existing bag, nothing to write, a topic a result bag lacks.
    with pytest.raises(Exception, match="already exists"):
        write_result_bag(bag, Session(session_dir), MapStore(map_dir), estimates)
    with pytest.raises(Exception, match="no estimates"):
        write_result_bag(tmp_path / "empty", Session(session_dir), MapStore(map_dir), [])
    with pytest.raises(Exception, match="not one a result bag holds"):
        write_result_bag(tmp_path / "odd", Session(session_dir), MapStore(map_dir), estimates,
                         recorded=[("/odom", "nav_msgs/msg/Odometry", 1, b"")])
    assert not (tmp_path / "empty").exists() and not (tmp_path / "odd").exists()


def test_estimate_from_a_track_result_states_the_scan():
    """A lost scan's estimate is a WARN status naming the reason."""
    from radar_lidar_loc.tracking.localizer import TrackResult

    res = TrackResult(stamp_ns=5, pose=Pose2(1.0, 2.0, 0.5), covariance=np.diag([0.1, 0.2, 0.01]), status="lost",
                      velocity=(3.0, 0.0, 0.1), match=None, update=None, relocalized=False, failures_in_row=4,
                      lost_scans=2, relocalizations=0, runtime_ms=12.0, loss_reason="4 failed matches in a row",
                      motion_prior="wheel_odometry")
    e = Estimate.from_track_result(res)
    assert (e.level, e.message) == (1, "lost: 4 failed matches in a row")
    assert e.values["status"] == "lost" and e.values["motion_prior"] == "wheel_odometry"
    assert float(e.values["position_std_m"]) == pytest.approx(math.sqrt(0.2), abs=1e-4)
    assert e.velocity == (3.0, 0.0, 0.1) and e.stamp_ns == 5


def test_foxglove_layout_names_the_result_topics():
    """config/foxglove_results.json is a Foxglove layout whose panels read topics a result bag has."""
    import json

    layout = json.loads((REPO / "config" / "foxglove_results.json").read_text())
    configs = layout["configById"]
    kinds = {k.split("!")[0] for k in configs}
    assert {"3D", "Image", "Plot"} <= kinds, kinds
    image = next(v for k, v in configs.items() if k.startswith("Image!"))
    assert image["imageMode"]["imageTopic"] == TOPIC_CARTESIAN
    three_d = next(v for k, v in configs.items() if k.startswith("3D!"))
    assert {TOPIC_MAP, TOPIC_MAP_LOCAL, TOPIC_POSE, TOPIC_GT} <= set(three_d["topics"]), three_d["topics"]
    paths = [p["value"] for k, v in configs.items() if k.startswith("Plot!") for p in v["paths"]]
    assert paths and all(p.split(".")[0] in RESULT_TOPICS for p in paths), paths
    # Every panel the layout places exists in configById.
    def leaves(node):
        return [node] if isinstance(node, str) else [x for k in ("first", "second") for x in leaves(node[k])]
    assert set(leaves(layout["layout"])) == set(configs)

