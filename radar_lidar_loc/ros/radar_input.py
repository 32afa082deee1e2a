"""The radar input both radar-consuming nodes (tracker, global_localizer) share: where the radar
is mounted (`RadarMountConfig`) and how its messages are decoded, validated and rejected
(`RadarInput`)."""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass

from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CompressedImage, Image

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.radar import PolarScan, RadarInputConfig
from radar_lidar_loc.ros.conversions import scan_from_compressed_msg, scan_from_image_msg, stamp_to_ns
from radar_lidar_loc.ros.diagnostics import DiagnosticsReporter, ThrottledLog


@dataclass
class RadarMountConfig:
    """Pose of the radar in base_link (REP-103): `base_to_radar_x` (m forward), `base_to_radar_y`
    (m left), `base_to_radar_yaw` (rad, counter-clockwise).

    Node configs inherit these fields rather than nest them, so the ROS parameters keep their
    top-level names (`base_to_radar_x`, not `mount.base_to_radar_x`).
    """

    base_to_radar_x: float = 0.0
    base_to_radar_y: float = 0.0
    base_to_radar_yaw: float = 0.0

    def __post_init__(self) -> None:
        for name in ("base_to_radar_x", "base_to_radar_y", "base_to_radar_yaw"):
            if not math.isfinite(getattr(self, name)):
                raise BadInputError(f"parameter '{name}' must be finite")

    def base_to_radar(self) -> Pose2:
        """The radar's pose in base_link (m, rad)."""
        return Pose2(self.base_to_radar_x, self.base_to_radar_y, self.base_to_radar_yaw)


# A decoded, accepted scan: (header stamp in ns, the scan, the header stamp message).
ScanCallback = Callable[[int, PolarScan, object], None]


class RadarInput:
    """A node's radar subscriptions: `/radar/polar` (`sensor_msgs/Image`) and
    `/radar/polar/compressed` (`CompressedImage`, PNG), both with `qos`.

    Each message is decoded by the offline decoders in the layout of `cfg` and validated: a
    positive header stamp, the node's own `check_stamp(stamp_ns)` (raises `BadInputError` to
    reject), the shape `cfg` says. A good scan is counted (`scans_received`) and handed to
    `on_scan(stamp_ns, scan, header_stamp)`; a bad message goes to `reject`, and the node keeps
    running.
    """

    def __init__(self, node: Node, cfg: RadarInputConfig, diag: DiagnosticsReporter, log: ThrottledLog,
                 on_scan: ScanCallback, qos: QoSProfile, check_stamp: Callable[[int], None] | None = None) -> None:
        self.layout = cfg.layout
        self.params = cfg.params()
        self.diag = diag
        self.log = log
        self.decode_ms = 0.0  # wall time the last accepted message took to decode and check
        self._on_scan = on_scan
        self._check_stamp = check_stamp
        node.create_subscription(Image, "/radar/polar", self.on_image, qos)
        node.create_subscription(CompressedImage, "/radar/polar/compressed", self.on_compressed, qos)

    def on_image(self, msg: Image) -> None:
        self.handle(msg, scan_from_image_msg)

    def on_compressed(self, msg: CompressedImage) -> None:
        self.handle(msg, scan_from_compressed_msg)

    def handle(self, msg, decode: Callable[..., PolarScan]) -> None:
        """Decode and check one radar message with `decode` (a `ros.conversions.scan_from_*_msg`)."""
        t0 = time.perf_counter()
        try:
            stamp_ns = stamp_to_ns(msg.header.stamp)
            if stamp_ns <= 0:
                raise BadInputError(f"header.stamp is {stamp_ns} ns: set the driver's timestamps")
            if self._check_stamp is not None:
                self._check_stamp(stamp_ns)
            scan = decode(msg, self.layout, self.params)
            self.check_shape(scan)
        except BadInputError as exc:
            self.reject(exc)
            return
        self.decode_ms = (time.perf_counter() - t0) * 1e3
        self.diag.count("scans_received")
        self._on_scan(stamp_ns, scan, msg.header.stamp)

    def check_shape(self, scan: PolarScan) -> None:
        """Raise `BadInputError` unless the scan has the configured azimuths and range bins."""
        a, b = scan.shape
        if a != self.params.azimuths:
            raise BadInputError(f"radar scan has {a} azimuths, radar.azimuths is {self.params.azimuths}")
        if b != self.params.range_bins:
            raise BadInputError(f"radar scan has {b} range bins, radar.range_bins is {self.params.range_bins}")

    def reject(self, exc: Exception) -> None:
        """Count a bad radar scan in /diagnostics and log it (throttled)."""
        self.diag.count("scans_rejected")
        self.diag.set("last_rejection", str(exc))
        # Throttled per kind of problem (the message without its numbers), so each kind is logged.
        self.log.warn(re.sub(r"[-0-9.]+", "#", str(exc)), f"rejected radar message: {exc}")
