"""`tracker` node: radar scans in, validated and decoded into `PolarScan`s.

Subscribes `/radar/polar` as `sensor_msgs/Image` and `/radar/polar/compressed` as
`sensor_msgs/CompressedImage` (PNG), layout from the `radar.layout` parameter. Every message is
decoded by the same code as the offline tools (`radar.decode_image` / `decode_png`); a bad one is
rejected with one throttled log line naming the field and value, counted in `/diagnostics`, and the
node keeps running.

Time: a header stamp that goes backwards by less than `time_jump_threshold_s` is an out-of-order
message and is rejected; a larger backward jump (a looping bag, a restarted player) is a time
jump: state is reset and the scan accepted.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field

from sensor_msgs.msg import CompressedImage, Image

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.radar import PolarScan, RadarInputConfig
from radar_lidar_loc.ros.common import (
    DiagnosticsReporter,
    ThrottledLog,
    declare_config,
    run_node,
    scan_from_compressed_msg,
    scan_from_image_msg,
    sensor_qos,
    stamp_to_ns,
)


@dataclass
class TrackerNodeConfig:
    """Parameters of the tracker node (see config/tracker.yaml)."""

    radar: RadarInputConfig = field(default_factory=RadarInputConfig)
    time_jump_threshold_s: float = 1.0

    def __post_init__(self) -> None:
        if self.time_jump_threshold_s <= 0:
            raise BadInputError(f"parameter 'time_jump_threshold_s' must be > 0, got {self.time_jump_threshold_s}")


class TrackerNode:
    """Composition over rclpy.Node so the class stays importable without a running ROS graph."""

    def __init__(self) -> None:
        from rclpy.node import Node

        self.node = Node("tracker")
        self.cfg: TrackerNodeConfig = declare_config(self.node, TrackerNodeConfig)
        self.params = self.cfg.radar.params()
        self.log = ThrottledLog(self.node, 5.0)
        self.diag = DiagnosticsReporter(self.node, "radar input")
        for key in ("scans_received", "scans_rejected", "time_jumps"):
            self.diag.count(key, 0)
        self.diag.status(DiagnosticsReporter.WARN, "waiting for radar scans")
        self._last_stamp_ns: int | None = None
        self.node.create_subscription(Image, "/radar/polar", self._on_image, sensor_qos())
        self.node.create_subscription(CompressedImage, "/radar/polar/compressed", self._on_compressed, sensor_qos())
        self.node.get_logger().info(
            f"tracker: listening on /radar/polar (layout {self.cfg.radar.layout}); waiting for radar scans"
        )

    def _on_image(self, msg: Image) -> None:
        self._handle(msg, scan_from_image_msg)

    def _on_compressed(self, msg: CompressedImage) -> None:
        self._handle(msg, scan_from_compressed_msg)

    def _handle(self, msg, decode) -> None:
        t0 = time.perf_counter()
        try:
            stamp_ns = self._check_stamp(msg)
            scan = decode(msg, self.cfg.radar.layout, self.params)
            self._check_scan(scan)
        except BadInputError as exc:
            self.diag.count("scans_rejected")
            self.diag.set("last_rejection", str(exc))
            # Throttle per kind of problem (the message without its numbers), so each kind is logged.
            self.log.warn(re.sub(r"[-0-9.]+", "#", str(exc)), f"rejected radar message: {exc}")
            return
        self._last_stamp_ns = stamp_ns
        self.diag.count("scans_received")
        self.diag.set("decode_ms", (time.perf_counter() - t0) * 1e3)
        self.diag.set("last_scan_shape", f"{scan.shape[0]}x{scan.shape[1]}")
        self.diag.status(DiagnosticsReporter.OK, "receiving radar scans")
        self.on_scan(stamp_ns, scan)

    def on_scan(self, stamp_ns: int, scan: PolarScan) -> None:
        """Hook for the localization pipeline; the input stage only validates and counts."""

    def _check_stamp(self, msg) -> int:
        stamp_ns = stamp_to_ns(msg.header.stamp)
        if stamp_ns <= 0:
            raise BadInputError(f"header.stamp is {stamp_ns} ns: set the driver's timestamps")
        last = self._last_stamp_ns
        if last is not None and stamp_ns <= last:
            back_s = (last - stamp_ns) * 1e-9
            if back_s < self.cfg.time_jump_threshold_s:
                raise BadInputError(f"header.stamp went backwards by {back_s:.3f} s ({last} -> {stamp_ns} ns)")
            self.diag.count("time_jumps")
            self.node.get_logger().warning(f"time jumped back by {back_s:.1f} s: resetting")
            self.reset()
        return stamp_ns

    def _check_scan(self, scan: PolarScan) -> None:
        a, b = scan.shape
        if a != self.params.azimuths:
            raise BadInputError(f"radar scan has {a} azimuths, radar.azimuths is {self.params.azimuths}")
        if b != self.params.range_bins:
            raise BadInputError(f"radar scan has {b} range bins, radar.range_bins is {self.params.range_bins}")

    def reset(self) -> None:
        self._last_stamp_ns = None


def main(argv: list[str] | None = None) -> int:
    return run_node(lambda: TrackerNode().node, argv)


if __name__ == "__main__":
    raise SystemExit(main())
