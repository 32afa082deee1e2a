"""The player in its own process; a subscriber in another process receives what the bag holds."""

from __future__ import annotations

import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from conftest import OXFORD_DIR, Processes

from radar_lidar_loc.datasets import TOPIC_GT, TOPIC_ODOM, TOPIC_RADAR, Session, SessionInfo, SessionWriter
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.radar import PolarScan

SAMPLE = OXFORD_DIR

SUBSCRIBER = textwrap.dedent('''
    """Records radar (raw bytes), ground truth and /clock as JSON lines; prints READY when subscribed."""
    import hashlib, json, sys, time
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from rclpy.serialization import deserialize_message
    from geometry_msgs.msg import PoseStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image

    out, want, timeout = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    rclpy.init()
    node = rclpy.create_node("test_player_sink")
    fh = open(out, "w")
    n = {"radar": 0}

    def on_radar(raw):
        msg = deserialize_message(raw, Image)
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        fh.write(json.dumps({"topic": "radar", "stamp": stamp, "sha": hashlib.sha256(raw).hexdigest(),
                             "t": time.monotonic()}) + "\\n")
        n["radar"] += 1

    def on_gt(msg):
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        fh.write(json.dumps({"topic": "gt", "stamp": stamp, "x": msg.pose.position.x}) + "\\n")

    def on_clock(msg):
        fh.write(json.dumps({"topic": "clock", "stamp": msg.clock.sec * 10**9 + msg.clock.nanosec}) + "\\n")

    node.create_subscription(Image, "/radar/polar", on_radar, qos_profile_sensor_data, raw=True)
    node.create_subscription(PoseStamped, "/ground_truth/pose", on_gt, 50)
    node.create_subscription(Clock, "/clock", on_clock, QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    print("READY", flush=True)
    end = time.monotonic() + timeout
    while rclpy.ok() and n["radar"] < want and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    for _ in range(10):  # drain what is already queued
        rclpy.spin_once(node, timeout_sec=0.01)
    fh.close()
    node.destroy_node()
    rclpy.shutdown()
    sys.exit(0 if n["radar"] >= want else 3)
''')


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(random.randint(101, 119))  # a run of its own: two test runs may share the machine
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture(scope="module")
def session_path(tmp_path_factory) -> Path:
    pngs = sorted((SAMPLE / "radar").glob("*.png"))
    if not pngs:
        pytest.fail(f"real Oxford radar sample missing at {SAMPLE}")
    path = tmp_path_factory.mktemp("play") / "session"
    scans = [PolarScan.from_oxford_png(p) for p in pngs]
    with SessionWriter(path, SessionInfo(provenance={"source": "test"})) as w:
        t0 = scans[0].timestamps_us[0] * 1000
        for k in range(25):  # gt and odom at 10 Hz, all before the last scan
            t = int(t0 + k * 100_000_000)
            w.write_ground_truth(t, Pose2(float(k), 0.0, 0.0))
            w.write_odom(t, Pose2(float(k), 0.1, 0.0), (10.0, 0.0, 0.0))
        for s in scans:
            w.write_radar(s)
    return path


def _bag_radar(path: Path) -> list[tuple[int, str]]:
    with Session(path) as s:
        return [(ts, hashlib.sha256(raw).hexdigest()) for _, _, ts, raw in s.raw_messages([TOPIC_RADAR])]


def _start_sink(procs: Processes, tmp_path: Path, env: dict, want: int, timeout: float) -> tuple[subprocess.Popen, Path]:
    script = tmp_path / "sink.py"
    script.write_text(SUBSCRIBER)
    out = tmp_path / "received.jsonl"
    sink = procs.start([sys.executable, str(script), str(out), str(want), str(timeout)], env)
    assert sink.stdout.readline().strip() == "READY"
    return sink, out


def test_player_replays_radar_with_recorded_timing(session_path, tmp_path, processes):
    procs = processes
    env = _env()
    bag = _bag_radar(session_path)
    sink, out = _start_sink(procs, tmp_path, env, len(bag), 40.0)
    # the `player` executable (rll play is the same code: test_player_bad_input runs it in-process)
    player = procs.start([sys.executable, "-m", "radar_lidar_loc.ros.player_node", str(session_path), "--rate", "2",
                          "--clock", "--wait-for-subscribers", "20"], env)
    assert player.wait(timeout=60) == 0, player.stdout.read()
    log = player.stdout.read()
    assert "[player] done: " in log and "/radar/polar 11" in log
    assert sink.wait(timeout=30) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    radar = [r for r in rows if r["topic"] == "radar"]
    assert [(r["stamp"], r["sha"]) for r in radar] == bag  # every scan, in order, byte for byte
    # recorded spacing / rate: the 11 scans span ~2.5 s of bag time -> ~1.25 s at --rate 2
    span_bag = (bag[-1][0] - bag[0][0]) * 1e-9
    span_wall = radar[-1]["t"] - radar[0]["t"]
    assert span_wall == pytest.approx(span_bag / 2.0, rel=0.25)
    gt = [r for r in rows if r["topic"] == "gt"]
    assert [r["x"] for r in gt] == [float(k) for k in range(25)]
    clock = np.array([r["stamp"] for r in rows if r["topic"] == "clock"])
    assert len(clock) > 20 and np.all(np.diff(clock) >= 0)
    assert clock[-1] >= bag[-1][0]


def test_player_topics_filter_offset_and_loop(session_path, tmp_path, processes):
    procs = processes
    env = _env()
    bag = _bag_radar(session_path)
    with Session(session_path) as s:
        start = s._reader.start_time
    offset_s = 1.0
    kept = [b for b in bag if b[0] >= start + offset_s * 1e9]
    want = 2 * len(kept) + 1
    sink, out = _start_sink(procs, tmp_path, env, want, 40.0)
    player = procs.start(["player", str(session_path), "--topics", TOPIC_RADAR, "--rate", "4", "--loop",
                          "--start-offset", str(offset_s), "--wait-for-subscribers", "20", "--quiet", "--ros-args",
                          "-p", "use_sim_time:=false"], env | {"PATH": f"{Path(sys.executable).parent}:{env['PATH']}"})
    assert sink.wait(timeout=60) == 0
    assert player.poll() is None  # still looping
    player.send_signal(signal.SIGINT)
    assert player.wait(timeout=15) in (0, 130)
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert {r["topic"] for r in rows} == {"radar"}  # --topics: no gt, no clock
    stamps = [r["stamp"] for r in rows]
    assert stamps[: 2 * len(kept)] == [b[0] for b in kept] * 2  # offset honoured, loop starts over
    assert sum(1 for a, b in zip(stamps[:-1], stamps[1:], strict=True) if b < a) >= 1  # time jumped back


def test_player_bad_input(session_path, tmp_path, capsys, monkeypatch):
    from radar_lidar_loc.cli import main as rll

    for key, value in _env().items():
        monkeypatch.setenv(key, value)
    assert rll(["play", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert rll(["play", str(session_path), "--topics", "/nope"]) == 2
    err = capsys.readouterr().err
    assert "/nope" in err and TOPIC_GT in err and TOPIC_ODOM in err
    assert rll(["play", str(session_path), "--start-offset", "100"]) == 2
    assert "past the bag's end" in capsys.readouterr().err
    assert rll(["play", str(session_path), "--rate", "0"]) == 2
    assert "--rate must be positive" in capsys.readouterr().err
