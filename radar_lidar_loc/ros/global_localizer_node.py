"""`global_localizer` node: radar place recognition on the map store's keyframes (contract 4).

Subscribes `/radar/polar` (`sensor_msgs/Image`, layout from `radar.layout`; also
`/radar/polar/compressed` PNG). On the first good scan, and whenever `~/relocalize`
(`std_srvs/Trigger`) is called, it localizes the latest scan with `GlobalLocalizer` and publishes
`/global_localization/pose` (`PoseWithCovarianceStamped`, frame `map`, reliable + transient_local)
with the covariance of the match. An unconfident match is never published as a pose: the Trigger
response says `success: false` with the reason, `/diagnostics` says so, and the node keeps trying on
the following scans. With `verify` (default), the top `verify_candidates` places are checked with
the tracking matcher against the map (`GlobalLocalizer`'s verifier, docs/place_recognition.md) and
only a verified place is published, with the match's covariance. Bad scans are rejected with a
throttled log line and counted. Missing map or bad weights: one clear line and exit code 1 at start.

With `use_sequence` (default) and wheel odometry on `/odom` (`nav_msgs/Odometry`, optional), each
scan also enters a `SequenceLocalizer` once odometry has reached its stamp (interpolated there, as
offline); when the sequence is full, localization answers from the sequence's newest scan
(docs/place_recognition.md, "Sequences"), checked by the verifier as `SequenceLocalizer.localize`
does it.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import CompressedImage, Image
from std_srvs.srv import Trigger

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.nn.weights import load_weights
from radar_lidar_loc.place_recognition.localizer import SHIPPED_WEIGHTS, GlobalLocalizerConfig
from radar_lidar_loc.place_recognition.sequence import VELOCITY_WINDOW_S, SequenceConfig, SequenceLocalizer
from radar_lidar_loc.radar import PolarScan, RadarInputConfig
from radar_lidar_loc.ros.common import (
    ODOM_MAX_GAP_NS,
    ODOM_QOS,
    DiagnosticsReporter,
    OdometryHistory,
    ThrottledLog,
    declare_config,
    latched_qos,
    ns_to_stamp,
    pose_to_msg,
    run_node,
    scan_from_compressed_msg,
    scan_from_image_msg,
    sensor_qos,
    stamp_to_ns,
)


@dataclass
class GlobalLocalizerNodeConfig:
    """Parameters of the global_localizer node (config/global_localizer.yaml).

    map_dir: map store directory (required). weights: place-recognition weights file ('' = the
    shipped ones). base_to_radar_*: pose of the radar in base_link (m, rad). retry_until_confident:
    after an unconfident answer, try again on each following scan until one is confident.
    verify: check the top candidates with the tracking matcher (`tracking_weights`, '' = shipped)
    and publish only a verified place; verify_candidates: how many distinct places are checked
    (~0.1 s each on a 2-core CPU). use_sequence: with odometry on /odom, answer from a sequence of
    scans once it is full (`sequence`: its `SequenceConfig`).
    """

    map_dir: str = ""
    weights: str = ""
    verify: bool = True
    verify_candidates: int = 15
    tracking_weights: str = ""
    radar: RadarInputConfig = field(default_factory=RadarInputConfig)
    base_to_radar_x: float = 0.0
    base_to_radar_y: float = 0.0
    base_to_radar_yaw: float = 0.0
    retry_until_confident: bool = True
    localizer: GlobalLocalizerConfig = field(default_factory=GlobalLocalizerConfig)
    use_sequence: bool = True
    sequence: SequenceConfig = field(default_factory=SequenceConfig)

    def __post_init__(self) -> None:
        if not self.map_dir:
            raise BadInputError("parameter 'map_dir' is empty: pass the map store directory "
                                "(--ros-args -p map_dir:=/path/to/MAP)")
        for name in ("base_to_radar_x", "base_to_radar_y", "base_to_radar_yaw"):
            if not math.isfinite(getattr(self, name)):
                raise BadInputError(f"parameter '{name}' must be finite")
        if self.verify and not 1 <= self.verify_candidates <= self.localizer.top_k:
            raise BadInputError(f"parameter 'verify_candidates' must be in [1, localizer.top_k = "
                                f"{self.localizer.top_k}], got {self.verify_candidates}")


class GlobalLocalizerNode:
    """Composition over rclpy.Node (the class stays importable without a running ROS graph)."""

    def __init__(self) -> None:
        from rclpy.node import Node

        from radar_lidar_loc.mapping import MapStore
        from radar_lidar_loc.place_recognition.localizer import GlobalLocalizer

        self.node = Node("global_localizer")
        self.cfg: GlobalLocalizerNodeConfig = declare_config(self.node, GlobalLocalizerNodeConfig)
        self.params = self.cfg.radar.params()
        self.base_to_radar = Pose2(self.cfg.base_to_radar_x, self.cfg.base_to_radar_y, self.cfg.base_to_radar_yaw)
        t0 = time.perf_counter()
        # Weights first: a bad weights file is reported even when the map is also wrong.
        load_weights(self.cfg.weights or SHIPPED_WEIGHTS)
        store = MapStore(self.cfg.map_dir)
        verifier = None
        if self.cfg.verify:
            from radar_lidar_loc.tracking.localizer import Localizer, LocalizerConfig

            verifier = Localizer(store, LocalizerConfig(weights=self.cfg.tracking_weights,
                                                        verify_candidates=self.cfg.verify_candidates),
                                 base_to_radar=self.base_to_radar)
            verifier.warm_up()
        self.localizer = GlobalLocalizer(store, self.cfg.weights or None, self.cfg.localizer, verifier)
        self.log = ThrottledLog(self.node, 5.0)
        self.diag = DiagnosticsReporter(self.node, "global localization")
        for key in ("scans_received", "scans_rejected", "localizations", "confident", "unconfident", "published"):
            self.diag.count(key, 0)
        self.diag.set("keyframes", len(self.localizer))
        self.diag.set("weights_hash", self.localizer.model.hash)
        self.diag.set("verify_candidates", self.cfg.verify_candidates if self.cfg.verify else 0)
        self.diag.status(DiagnosticsReporter.WARN, "waiting for a radar scan")
        self.pub = self.node.create_publisher(PoseWithCovarianceStamped, "/global_localization/pose", latched_qos())
        self.node.create_subscription(Image, "/radar/polar", self._on_image, sensor_qos())
        self.node.create_subscription(CompressedImage, "/radar/polar/compressed", self._on_compressed, sensor_qos())
        self.node.create_service(Trigger, "~/relocalize", self._on_relocalize)
        self._latest: tuple[int, PolarScan] | None = None
        self._pending = True  # localize on the first scan
        self.sequence = SequenceLocalizer(self.localizer, self.cfg.sequence) if self.cfg.use_sequence else None
        self._odom = OdometryHistory(5 * ODOM_MAX_GAP_NS)
        # Scans waiting for odometry to reach their stamp, and the newest scan in the sequence.
        self._unpaired: deque[tuple[int, PolarScan]] = deque(maxlen=self.cfg.sequence.span)
        self._seq_newest: tuple[int, PolarScan] | None = None
        self.diag.count("odom_rejected", 0)
        self.diag.set("sequence_scans", 0)
        if self.sequence is not None:
            self.node.create_subscription(Odometry, "/odom", self._on_odom, ODOM_QOS)
        self.node.get_logger().info(
            f"global_localizer: {len(self.localizer)} keyframes from {self.cfg.map_dir}, weights "
            f"{self.localizer.model.path.name} ({self.localizer.model.hash}), ready in "
            f"{time.perf_counter() - t0:.1f} s; waiting for /radar/polar")

    # ------------------------------------------------------------------ input
    def _on_image(self, msg: Image) -> None:
        self._handle(msg, scan_from_image_msg)

    def _on_compressed(self, msg: CompressedImage) -> None:
        self._handle(msg, scan_from_compressed_msg)

    def _handle(self, msg, decode) -> None:
        try:
            stamp_ns = stamp_to_ns(msg.header.stamp)
            if stamp_ns <= 0:
                raise BadInputError(f"header.stamp is {stamp_ns} ns: set the driver's timestamps")
            scan = decode(msg, self.cfg.radar.layout, self.params)
            a, b = scan.shape
            if a != self.params.azimuths or b != self.params.range_bins:
                raise BadInputError(f"radar scan is {a} x {b}, parameters say {self.params.azimuths} azimuths x "
                                    f"{self.params.range_bins} bins")
        except BadInputError as exc:
            self._reject(exc)
            return
        self.diag.count("scans_received")
        self._latest = (stamp_ns, scan)
        if self.sequence is not None:
            self._unpaired.append((stamp_ns, scan))
            self._pair()
        if self._pending:
            self._localize()

    def _on_odom(self, msg: Odometry) -> None:
        try:
            self._odom.add_msg(msg)
        except BadInputError as exc:
            self.diag.count("odom_rejected")
            self.log.warn("odom", f"rejected {exc}")
            return
        self._pair()

    def _pair(self) -> None:
        """Move the scans that odometry has reached into the sequence, at their odometry poses."""
        while self._unpaired and self._odom.last_stamp is not None and self._unpaired[0][0] <= self._odom.last_stamp:
            stamp_ns, scan = self._unpaired.popleft()
            pose = self._odom.at(stamp_ns)
            if pose is None:
                continue  # a gap in the odometry: this scan stays out
            if self._seq_newest is not None and stamp_ns <= self._seq_newest[0]:
                self.sequence.reset()  # time jump (a replay restarted): the old scans are of no use
            try:
                self.sequence.add(scan, pose)
            except BadInputError as exc:
                self._reject(exc)
                continue
            self._seq_newest = (stamp_ns, scan)
            self.diag.set("sequence_scans", len(self.sequence))

    def _reject(self, exc: Exception) -> None:
        self.diag.count("scans_rejected")
        self.diag.set("last_rejection", str(exc))
        self.log.warn("reject", f"rejected radar message: {exc}")

    # ------------------------------------------------------------------ localization
    def _localize(self) -> tuple[bool, str]:
        if self._latest is None:
            return False, "no radar scan received yet: publish /radar/polar first"
        stamp_ns, scan = self._latest
        try:
            if self._sequence_ready(stamp_ns):
                stamp_ns, scan = self._seq_newest
                velocity = self._odom.velocity(stamp_ns, VELOCITY_WINDOW_S)
                result = self.sequence.localize(self.base_to_radar, scan, velocity)
            else:
                result = self.localizer.localize(scan, self.base_to_radar)
        except BadInputError as exc:
            self._reject(exc)
            self._latest = None
            return False, f"the latest radar scan was rejected: {exc}"
        self.diag.count("localizations")
        self.diag.set("query_ms", result.query_ms)
        self.diag.set("descriptor_distance", result.score)
        self.diag.set("last_reason", result.reason)
        if not result.confident:
            self.diag.count("unconfident")
            self.diag.status(DiagnosticsReporter.WARN, result.reason)
            self.log.warn("unconfident", f"global localization: {result.reason}")
            self._pending = self.cfg.retry_until_confident
            return False, result.reason
        self.diag.count("confident")
        p = result.pose
        msg = pose_to_msg(p, result.covariance, ns_to_stamp(stamp_ns), "map")
        self.pub.publish(msg)
        self.diag.count("published")
        self._pending = False
        text = (f"pose x={p.x:.2f} y={p.y:.2f} yaw={math.degrees(p.yaw):.1f} deg, sigma_xy "
                f"{math.sqrt(max(result.covariance[0, 0], result.covariance[1, 1])):.1f} m; {result.reason}")
        self.diag.status(DiagnosticsReporter.OK, "localized: " + text)
        self.node.get_logger().info(f"global localization published: {text} ({result.query_ms:.0f} ms)")
        return True, text

    def _sequence_ready(self, latest_ns: int) -> bool:
        """A full sequence whose newest scan is recent (odometry lags the radar by little)."""
        return (self.sequence is not None and self.sequence.ready and self._seq_newest is not None
                and latest_ns - self._seq_newest[0] <= ODOM_MAX_GAP_NS)

    def _on_relocalize(self, request, response):
        response.success, response.message = self._localize()
        if not response.success and self._latest is None:
            self._pending = True  # localize as soon as a scan arrives
        return response


def main(argv: list[str] | None = None) -> int:
    return run_node(lambda: GlobalLocalizerNode().node, argv)


if __name__ == "__main__":
    raise SystemExit(main())
