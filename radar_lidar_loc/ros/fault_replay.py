"""Replays a session into the live nodes with faults injected, and records what they answer.

usage: python -m radar_lidar_loc.ros.fault_replay SESSION OUT.json [--rate R] [--loops N]
           [--kidnap AT_S SKIP_S] [--initial-pose] [--wait-for-subscribers S] [--ros-args ...]

Publishes `/clock` (100 Hz of wall time, like `player --clock`), `/radar/polar` (best effort, as a
driver) and `/odom` (reliable; only when the session has odometry) of the session on a timeline
that can hold faults:

- `--kidnap AT_S SKIP_S`: at AT_S seconds into the drive the radar jumps SKIP_S seconds ahead
  along it (the vehicle is somewhere else at once) while stamps and wheel odometry go on without a
  jump: the odometry after the jump is the recorded one moved so that it continues where it was.
- `--loops N`: the session N times over; each new loop starts at the recorded stamps again (time
  jumps back, as a looping bag does).
- `--initial-pose`: before the first scan, `/initialpose` (frame `map`) at the ground truth of the
  first scan with a 0.5 m / 1 deg standard deviation, as a user gives it in rviz.

It records every `/radar_pose` with the ground truth of the scan it answers (the recorded pose of
the scan that was sent with that stamp), and the tracker's `/diagnostics` status changes, and
writes them to OUT.json when the replay ends (`evaluation.live_faults` scores them). It holds no
localization logic; timing and the faults live here so that tests, `make soak` and people see the
same thing.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import Image

from radar_lidar_loc.datasets.session import TOPIC_ODOM, TOPIC_RADAR, Session
from radar_lidar_loc.errors import BadInputError, RllError
from radar_lidar_loc.geometry import Pose2, interpolate_poses, yaw_to_quaternion
from radar_lidar_loc.ros.conversions import ns_to_stamp, pose_from_msg, pose_to_msg, stamp_to_ns
from radar_lidar_loc.ros.launching import use_large_message_profile
from radar_lidar_loc.ros.qos import reliable_qos, sensor_qos

CLOCK_PERIOD_S = 0.01


@dataclass
class Event:
    """One message of the timeline: `stamp_ns` as sent, `src_ns` the recorded stamp it comes from."""

    stamp_ns: int
    src_ns: int
    kind: str  # "radar" or "odom"
    payload: object  # raw radar message (rosbags) or odometry Pose2


def build_timeline(session: Session, kidnap: tuple[float, float] | None) -> list[Event]:
    """The events of one loop in time order (module docstring); kidnap = (at s, skip s) or None."""
    radar = [(int(ts), raw) for _, _, ts, raw in session.raw_messages([TOPIC_RADAR])]
    if not radar:
        raise BadInputError(f"{session.path} has no radar scans to replay")
    if session.has(TOPIC_ODOM):
        od_t, od_p, _ = session.odometry()
    elif kidnap is not None:
        raise BadInputError(f"--kidnap needs wheel odometry (it continues across the jump): {session.path} has none")
    else:
        od_t, od_p = np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    t0 = min(radar[0][0], int(od_t[0])) if len(od_t) else radar[0][0]
    cut = skip_ns = None
    if kidnap is not None:
        at_s, skip_s = kidnap
        if not (at_s > 0 and skip_s > 0):
            raise BadInputError(f"--kidnap needs AT_S > 0 and SKIP_S > 0, got {at_s} {skip_s}")
        cut, skip_ns = t0 + int(at_s * 1e9), int(skip_s * 1e9)
        if cut + skip_ns >= radar[-1][0]:
            raise BadInputError(f"--kidnap {at_s} {skip_s} reaches past the drive's end")
    # Odometry after the jump continues where it stood at the cut: pose' = C @ pose(src).
    correction = Pose2()
    if cut is not None:
        at_cut = Pose2.from_array(interpolate_poses(od_t - t0, od_p, np.array([cut - t0], dtype=np.float64))[0])
        at_src = Pose2.from_array(interpolate_poses(od_t - t0, od_p,
                                                    np.array([cut + skip_ns - t0], dtype=np.float64))[0])
        correction = at_cut @ at_src.inverse()
    events: list[Event] = []

    def place(src: int) -> int | None:
        if cut is None or src < cut:
            return src
        if src < cut + skip_ns:
            return None  # the stretch the kidnap skips
        return src - skip_ns

    for src, raw in radar:
        stamp = place(src)
        if stamp is not None:
            events.append(Event(stamp, src, "radar", raw))
    for src, p in zip(od_t.tolist(), od_p, strict=True):
        stamp = place(int(src))
        if stamp is not None:
            pose = Pose2.from_array(p)
            events.append(Event(stamp, int(src), "odom", pose if stamp == src else correction @ pose))
    events.sort(key=lambda e: (e.stamp_ns, e.kind != "odom"))
    return events


class FaultReplay:
    """Publishes a timeline and records the answers (module docstring)."""

    def __init__(self, node, session: Session, events: list[Event], rate: float) -> None:
        from rosgraph_msgs.msg import Clock

        if not rate > 0:
            raise BadInputError(f"--rate must be positive, got {rate}")
        self.node, self.session, self.events, self.rate = node, session, events, rate
        self.radar_pub = node.create_publisher(Image, "/radar/polar", sensor_qos())
        self.odom_pub = node.create_publisher(Odometry, "/odom", reliable_qos(50))
        self.initialpose_pub = node.create_publisher(PoseWithCovarianceStamped, "/initialpose", reliable_qos(5))
        self.clock_pub = node.create_publisher(Clock, "/clock", reliable_qos(1))
        self._clock = Clock()
        self.lock = threading.Lock()
        self.loop = 0
        self.src_of: list[dict[int, int]] = []  # per loop: sent stamp -> recorded stamp of the radar scan
        self.poses: list[dict] = []
        self.status: list[dict] = []
        self.sent_scans = 0
        node.create_subscription(PoseWithCovarianceStamped, "/radar_pose", self._on_pose, reliable_qos(100))
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, reliable_qos(50))
        from radar_lidar_loc.datasets.session import _typestore

        self._ts = _typestore()

    # ------------------------------------------------------------------ recording
    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        pose, cov = pose_from_msg(msg, "map")
        stamp = stamp_to_ns(msg.header.stamp)
        with self.lock:
            loop = self.loop
            # An answer may come just after the next loop started: look in the loops back from now.
            src = None
            for k in range(loop, -1, -1):
                if stamp in self.src_of[k]:
                    loop, src = k, self.src_of[k][stamp]
                    break
        self.poses.append({"loop": loop, "stamp_ns": stamp, "src_ns": src, "x": pose.x, "y": pose.y,
                           "yaw": pose.yaw, "cov": [float(v) for v in np.asarray(cov).reshape(-1)],
                           "wall_s": time.monotonic()})

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if not st.name.startswith("tracker"):
                continue
            values = {kv.key: kv.value for kv in st.values}
            rec = {"wall_s": time.monotonic(), "message": st.message, "level": int.from_bytes(st.level, "little")
                   if isinstance(st.level, bytes) else int(st.level), "scan_stamp_ns": int(values.get("scan_stamp_ns", 0)),
                   "loop": self.loop}
            if not self.status or (self.status[-1]["message"], self.status[-1]["scan_stamp_ns"]) != (
                    rec["message"], rec["scan_stamp_ns"]):
                self.status.append(rec)

    # ------------------------------------------------------------------ publishing
    def _radar_msg(self, raw: bytes, shift_ns: int) -> Image:
        m = self._ts.deserialize_cdr(raw, "sensor_msgs/msg/Image")
        data = np.frombuffer(m.data, dtype=np.uint8)
        if shift_ns:
            # Oxford layout: each row starts with its azimuth's int64 timestamp (us): shift those too.
            rows = data.reshape(int(m.height), int(m.step)).copy()
            stamps = rows[:, :8].copy().view("<i8") - shift_ns // 1000
            rows[:, :8] = stamps.view(np.uint8).reshape(-1, 8)
            data = rows.reshape(-1)
        msg = Image()
        msg.header.frame_id = m.header.frame_id
        msg.header.stamp = ns_to_stamp(stamp_to_ns(m.header.stamp) - shift_ns)
        msg.height, msg.width, msg.step = int(m.height), int(m.width), int(m.step)
        msg.encoding, msg.is_bigendian = m.encoding, int(m.is_bigendian)
        msg.data = data.tobytes()
        return msg

    def _odom_msg(self, stamp_ns: int, pose: Pose2) -> Odometry:
        msg = Odometry()
        msg.header.stamp = ns_to_stamp(stamp_ns)
        msg.header.frame_id = "odom"
        msg.child_frame_id = "base_link"
        msg.pose.pose.position.x, msg.pose.pose.position.y = float(pose.x), float(pose.y)
        q = yaw_to_quaternion(pose.yaw)
        o = msg.pose.pose.orientation
        o.x, o.y, o.z, o.w = q
        cov = np.zeros(36)
        cov[0] = cov[7] = 0.01
        cov[14] = cov[21] = cov[28] = 1e-6
        cov[35] = 1e-4
        msg.pose.covariance = cov.tolist()
        return msg

    def _tick(self, stamp_ns: int) -> None:
        self._clock.clock = ns_to_stamp(stamp_ns)
        self.clock_pub.publish(self._clock)

    def wait_for_subscribers(self, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and self.radar_pub.get_subscription_count() < 1:
            time.sleep(0.05)

    def send_initial_pose(self, timeout_s: float) -> Pose2:
        """/initialpose at the first scan's ground truth (0.5 m, 1 deg std), once the tracker
        listens -> the pose sent."""
        first = next(ev for ev in self.events if ev.kind == "radar")
        gt_t, gt_p = self.session.ground_truth()
        if not len(gt_t) or not gt_t[0] <= first.src_ns <= gt_t[-1]:
            raise BadInputError(f"{self.session.path}: no ground truth at the first scan for --initial-pose")
        truth = Pose2.from_array(interpolate_poses(gt_t - gt_t[0], gt_p,
                                                   np.array([first.src_ns - gt_t[0]], dtype=np.float64))[0])
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and self.initialpose_pub.get_subscription_count() < 1:
            time.sleep(0.05)
        self._tick(first.stamp_ns)
        cov = np.diag([0.25, 0.25, math.radians(1.0) ** 2])
        self.initialpose_pub.publish(pose_to_msg(truth, cov, ns_to_stamp(first.stamp_ns), "map"))
        return truth

    def play(self, loops: int) -> None:
        start = self.events[0].stamp_ns
        for loop in range(loops):
            with self.lock:
                self.loop = loop
                self.src_of.append({})
            wall0 = time.monotonic()
            self._tick(start)
            for ev in self.events:
                if not rclpy.ok():
                    return
                target = wall0 + (ev.stamp_ns - start) * 1e-9 / self.rate
                while (now := time.monotonic()) < target:
                    self._tick(start + int((now - wall0) * self.rate * 1e9))
                    time.sleep(min(CLOCK_PERIOD_S, target - now))
                self._tick(ev.stamp_ns)
                if ev.kind == "radar":
                    with self.lock:
                        self.src_of[loop][ev.stamp_ns] = ev.src_ns
                    self.radar_pub.publish(self._radar_msg(ev.payload, ev.src_ns - ev.stamp_ns))
                    self.sent_scans += 1
                else:
                    self.odom_pub.publish(self._odom_msg(ev.stamp_ns, ev.payload))

    def result(self) -> dict:
        """What was sent and received, with the ground truth of each answered scan (map frame)."""
        gt_t, gt_p = self.session.ground_truth()
        srcs = np.array([p["src_ns"] for p in self.poses if p["src_ns"] is not None], dtype=np.int64)
        gts = interpolate_poses(gt_t - gt_t[0], gt_p, (srcs - gt_t[0]).astype(np.float64)) if len(srcs) else []
        k = 0
        for p in self.poses:
            if p["src_ns"] is None:
                p["gt"] = None
                continue
            g = gts[k]
            k += 1
            p["gt"] = [float(g[0]), float(g[1]), float(g[2])]
            p["error_m"] = math.hypot(p["x"] - g[0], p["y"] - g[1])
        scans = [{"loop": loop, "stamp_ns": s, "src_ns": src} for loop, m in enumerate(self.src_of)
                 for s, src in sorted(m.items())]
        return {"session": str(self.session.path), "rate": self.rate, "sent_scans": self.sent_scans,
                "scans": scans, "poses": self.poses, "tracker_status": self.status}


def main(argv: list[str] | None = None) -> int:
    raw = list(sys.argv[1:] if argv is None else argv)
    ros_args = raw[raw.index("--ros-args"):] if "--ros-args" in raw else []
    raw = raw[: raw.index("--ros-args")] if ros_args else raw
    ap = argparse.ArgumentParser(prog="fault_replay", description=__doc__.splitlines()[0])
    ap.add_argument("session", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--rate", type=float, default=1.0)
    ap.add_argument("--loops", type=int, default=1)
    ap.add_argument("--kidnap", type=float, nargs=2, metavar=("AT_S", "SKIP_S"))
    ap.add_argument("--initial-pose", action="store_true",
                    help="publish /initialpose at the first scan's ground truth before the replay")
    ap.add_argument("--wait-for-subscribers", type=float, default=60.0)
    ap.add_argument("--settle-s", type=float, default=3.0, help="wall s to keep recording after the last message")
    args = ap.parse_args(raw)
    use_large_message_profile()
    rclpy.init(args=[sys.argv[0], *ros_args])
    node = rclpy.create_node("fault_replay")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    try:
        session = Session(args.session)
        replay = FaultReplay(node, session, build_timeline(session, tuple(args.kidnap) if args.kidnap else None),
                             args.rate)
        spinner.start()
        replay.wait_for_subscribers(args.wait_for_subscribers)
        time.sleep(1.0)
        if args.initial_pose:
            replay.send_initial_pose(args.wait_for_subscribers)
            time.sleep(1.0)  # the tracker asks map_server for the window around it meanwhile
        replay.play(max(1, args.loops))
        time.sleep(args.settle_s)
        tmp = args.out.with_name(args.out.name + ".tmp")
        tmp.write_text(json.dumps(replay.result()))
        tmp.replace(args.out)
        print(f"[fault_replay] sent {replay.sent_scans} scans, received {len(replay.poses)} poses -> {args.out}",
              file=sys.stderr, flush=True)
        return 0
    except RllError as exc:
        print(f"fault_replay: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        stop.set()
        if spinner.is_alive():
            spinner.join(timeout=5.0)
        executor.shutdown()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())
