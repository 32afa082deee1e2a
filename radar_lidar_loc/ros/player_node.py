"""The `player` executable (also `rll play`): replays a session bag into live ROS 2 topics.

It stands in for `ros2 bag play` where ROS 2 comes from pip (no rosbag2), and behaves like it:
messages go out at their recorded times (scaled by `--rate`), `/clock` (rosgraph_msgs/Clock) is
published with `--clock` so nodes with `use_sim_time` follow the bag, `--loop` starts over at the
end (time then jumps back: consumers must handle it), `--topics` filters, `--start-offset` skips
the first seconds. The recorded CDR bytes are published unchanged (`Publisher.publish(bytes)`), so
what subscribers receive is exactly what the bag holds.

QoS per topic as real drivers publish: sensor data (radar, lidar) best effort; odometry, ground
truth and anything else reliable; `/clock` reliable depth 1 (matches rclpy's best-effort clock
subscription too).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from radar_lidar_loc.datasets.session import TOPIC_LIDAR, TOPIC_RADAR, Session
from radar_lidar_loc.errors import BadInputError, RllError
from radar_lidar_loc.ros.launching import use_large_message_profile
from radar_lidar_loc.ros.player_args import add_arguments as add_player_arguments
from radar_lidar_loc.ros.qos import reliable_qos, sensor_qos

SENSOR_TOPICS = (TOPIC_RADAR, TOPIC_LIDAR)
CLOCK_PERIOD_S = 0.01  # /clock at 100 Hz of wall time between messages


def _message_class(msgtype: str):
    """`pkg/msg/Name` -> the rclpy message class."""
    try:
        pkg, kind, name = msgtype.split("/")
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ValueError, ImportError, AttributeError) as exc:
        raise BadInputError(f"message type {msgtype} is not available in this ROS 2 installation: "
                            "install its interface package or leave the topic out with --topics") from exc


def _qos_for(topic: str):
    return sensor_qos() if topic in SENSOR_TOPICS else reliable_qos(50)


class _Progress:
    """One progress line on stderr: `\\r` updates on a terminal, a line every 5 s otherwise."""

    def __init__(self, total_s: float, enabled: bool) -> None:
        self.total_s = total_s
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.last = 0.0

    def update(self, t_s: float, loop: int, sent: int, force: bool = False) -> None:
        now = time.monotonic()
        if not self.enabled or (not force and now - self.last < (0.5 if self.tty else 5.0)):
            return
        self.last = now
        pct = 100.0 * t_s / self.total_s if self.total_s > 0 else 100.0
        text = f"[player] {t_s:7.2f} / {self.total_s:.2f} s ({pct:5.1f}%)  loop {loop}  {sent} msgs"
        print(("\r" + text) if self.tty else text, end="" if self.tty else "\n", file=sys.stderr, flush=True)


class Player:
    """Publishes a session's messages with their recorded timing (see module docstring)."""

    def __init__(self, node: Node, session_path: str | Path, rate: float = 1.0, clock: bool = False,
                 loop: bool = False, topics: list[str] | None = None, start_offset_s: float = 0.0,
                 progress: bool = True) -> None:
        if not rate > 0:
            raise BadInputError(f"--rate must be positive, got {rate}")
        if start_offset_s < 0:
            raise BadInputError(f"--start-offset must be >= 0 s, got {start_offset_s}")
        self.node = node
        self.session = Session(session_path)
        self.rate = rate
        self.loop = loop
        reader = self.session._reader  # the bag's own connections (any topic, not only ours)
        available = {c.topic: c.msgtype for c in reader.connections}
        if topics:
            unknown = [t for t in topics if t not in available]
            if unknown:
                raise BadInputError(f"topic(s) {', '.join(unknown)} not in {session_path}; it has "
                                    f"{', '.join(sorted(available))}")
            available = {t: available[t] for t in topics}
        self.topics = available
        self.bag_start_ns = int(reader.start_time)
        self.bag_end_ns = int(reader.end_time)
        self.start_ns = self.bag_start_ns + int(round(start_offset_s * 1e9))
        if self.start_ns >= self.bag_end_ns:
            raise BadInputError(f"--start-offset {start_offset_s} s is past the bag's end "
                                f"({(self.bag_end_ns - self.bag_start_ns) * 1e-9:.2f} s long)")
        self.publishers = {t: node.create_publisher(_message_class(mt), t, _qos_for(t)) for t, mt in available.items()}
        self.clock_pub = None
        if clock:
            from rosgraph_msgs.msg import Clock

            self.clock_pub = node.create_publisher(Clock, "/clock", reliable_qos(1))
            self._clock_msg = Clock()
        self.sent: dict[str, int] = dict.fromkeys(available, 0)
        self.progress = _Progress((self.bag_end_ns - self.start_ns) * 1e-9, progress)

    def wait_for_subscribers(self, timeout_s: float) -> bool:
        """Wait (up to `timeout_s`) for a matched subscription: on the radar topic when it is
        played (what the localization nodes need), else on any played topic."""
        watched = [self.publishers[TOPIC_RADAR]] if TOPIC_RADAR in self.publishers else list(self.publishers.values())
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and rclpy.ok():
            if any(p.get_subscription_count() > 0 for p in watched):
                time.sleep(0.2)  # matched on our side; give the other side a moment as well
                return True
            time.sleep(0.05)
        print(f"[player] no subscriber after {timeout_s:.1f} s; playing anyway", file=sys.stderr, flush=True)
        return False

    def _publish_clock(self, bag_ns: int) -> None:
        if self.clock_pub is not None:
            self._clock_msg.clock.sec = int(bag_ns // 1_000_000_000)
            self._clock_msg.clock.nanosec = int(bag_ns % 1_000_000_000)
            self.clock_pub.publish(self._clock_msg)

    def _wait_until(self, wall_start: float, bag_ns: int) -> None:
        """Sleep until the wall time of bag time `bag_ns`, ticking /clock meanwhile."""
        target = wall_start + (bag_ns - self.start_ns) * 1e-9 / self.rate
        while True:
            now = time.monotonic()
            if now >= target:
                return
            if self.clock_pub is not None:
                self._publish_clock(self.start_ns + int((now - wall_start) * self.rate * 1e9))
                time.sleep(min(CLOCK_PERIOD_S, target - now))
            else:
                time.sleep(min(0.1, target - now))

    def play_once(self, loop_index: int) -> None:
        wall_start = time.monotonic()
        self._publish_clock(self.start_ns)
        for topic, _, ts, raw in self.session.raw_messages(self.topics, start_ns=self.start_ns):
            if not rclpy.ok():
                return
            self._wait_until(wall_start, ts)
            self._publish_clock(ts)
            self.publishers[topic].publish(raw)
            self.sent[topic] += 1
            self.progress.update((ts - self.start_ns) * 1e-9, loop_index, sum(self.sent.values()))
        self.progress.update((self.bag_end_ns - self.start_ns) * 1e-9, loop_index, sum(self.sent.values()), True)

    def run(self) -> dict[str, int]:
        loop_index = 0
        while rclpy.ok():
            self.play_once(loop_index)
            loop_index += 1
            if not self.loop:
                break
        if self.progress.enabled and self.progress.tty:
            print(file=sys.stderr)
        return self.sent

    def close(self) -> None:
        self.session.close()


def run_player(args: argparse.Namespace) -> int:
    """Run the player with parsed arguments; returns the exit code."""
    # Fast DDS's shared-memory segments default to 512 KB, so a 1.5 MB radar Image would go over
    # UDP fragments and best-effort delivery loses scans (measured: 6 of 11 received at --rate 1 on
    # a busy machine; 11 of 11 with the shipped profile). The sender's segment is what counts.
    use_large_message_profile()
    rclpy.init()
    node = rclpy.create_node("player")
    player = None
    try:
        player = Player(node, args.session, rate=args.rate, clock=args.clock, loop=args.loop, topics=args.topics,
                        start_offset_s=args.start_offset, progress=not args.quiet)
        if args.wait_for_subscribers > 0:
            player.wait_for_subscribers(args.wait_for_subscribers)
        if args.delay > 0:
            time.sleep(args.delay)
        sent = player.run()
        time.sleep(0.5)  # let the last (large, best-effort) messages reach subscribers before exit
        summary = ", ".join(f"{t} {n}" for t, n in sent.items())
        print(f"[player] done: {summary}", file=sys.stderr, flush=True)
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    except Exception:
        # SIGINT shuts rclpy's context down from its signal handler; a message being published at
        # that moment fails with an invalid-context error instead of a KeyboardInterrupt.
        if not rclpy.ok():
            return 130
        raise
    finally:
        if player is not None:
            player.close()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def main(argv: list[str] | None = None) -> int:
    """Console script `player` (ROS arguments after `--ros-args` are ignored)."""
    raw = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" in raw:
        raw = raw[: raw.index("--ros-args")]
    parser = argparse.ArgumentParser(prog="player", description="replay a session bag into live ROS 2 topics")
    add_player_arguments(parser)
    args = parser.parse_args(raw)
    try:
        return run_player(args)
    except RllError as exc:
        print(f"player: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
