"""`global_localizer` node: radar place recognition on the map store's keyframes (contract 4).

Subscribes `/radar/polar` (`sensor_msgs/Image`, layout from `radar.layout`; also
`/radar/polar/compressed` PNG). On the first good scan, and whenever `~/relocalize`
(`std_srvs/Trigger`) is called, it localizes the latest scan with `GlobalLocalizer` and publishes
`/global_localization/pose` (`PoseWithCovarianceStamped`, frame `map`, reliable + transient_local)
with the covariance of the match. An unconfident match is never published as a pose: the Trigger
response says `success: false` with the reason, `/diagnostics` says so, and the node keeps trying on
the following scans. With `verify` (default), the top `tracking.verification.candidates` places are checked with
the tracking matcher against the map (`GlobalLocalizer`'s verifier, docs/place_recognition.md) and
only a verified place is published, with the match's covariance. Bad scans are rejected with a
throttled log line and counted. Missing map or bad weights: one clear line and exit code 1 at start.
A map tile that turns out unreadable (truncated, corrupt, garbage) when the verifier needs it is read
as unknown area: it is logged once, naming the file, counted in `/diagnostics` (`bad_tiles`, status
ERROR until the map is rebuilt), and the node keeps answering. Any other error while localizing is
logged (throttled), counted (`localization_errors`) and answered as a failure; the node lives on.

With `use_sequence` (default) and wheel odometry on `/odom` (`nav_msgs/Odometry`, optional), each
scan also enters a `SequenceLocalizer` once odometry has reached its stamp (interpolated there, as
offline); when the sequence is full, localization answers from the sequence's newest scan
(docs/place_recognition.md, "Sequences"), checked by the verifier as `SequenceLocalizer.localize`
does it.
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
from collections import deque
from dataclasses import dataclass, field

from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from std_srvs.srv import Trigger

from radar_lidar_loc.errors import BadInputError, RllError
from radar_lidar_loc.nn.onnx_net import OnnxNet
from radar_lidar_loc.place_recognition.localizer import SHIPPED_WEIGHTS, GlobalLocalizerConfig
from radar_lidar_loc.place_recognition.sequence import VELOCITY_WINDOW_S, SequenceConfig, SequenceLocalizer
from radar_lidar_loc.radar import PolarScan, RadarInputConfig
from radar_lidar_loc.ros.conversions import ns_to_stamp, odom_from_msg, pose_to_msg
from radar_lidar_loc.ros.diagnostics import DiagnosticsReporter, ThrottledLog
from radar_lidar_loc.ros.node_main import run_node
from radar_lidar_loc.ros.parameters import declare_config
from radar_lidar_loc.ros.qos import ODOM_QOS, latched_qos, sensor_qos
from radar_lidar_loc.ros.radar_input import RadarInput, RadarMountConfig
from radar_lidar_loc.tracking.inputs import ODOM_MAX_GAP_NS, OdometryHistory
from radar_lidar_loc.tracking.localizer import LocalizerConfig


@dataclass
class GlobalLocalizerNodeConfig(RadarMountConfig):
    """Parameters of the global_localizer node (config/global_localizer.yaml).

    map_dir: map store directory (required). weights: place-recognition weights file ('' = the
    shipped ones). base_to_radar_* (`RadarMountConfig`): pose of the radar in base_link (m, rad). retry_until_confident:
    after an unconfident answer, try again on each following scan until one is confident.
    verify: check the top candidates with the tracking matcher and publish only a verified place;
    tracking: the tracker's own `localizer` configuration (the same `LocalizerConfig`, parameters
    `tracking.*` here), so both verify alike: `tracking.weights` ('' = shipped),
    `tracking.verification.candidates` distinct places checked (~0.1 s each on a 2-core CPU), and
    the rest of `tracking.verification.*`. use_sequence: with odometry on /odom, answer from a sequence of
    scans once it is full (`sequence`: its `SequenceConfig`).
    """

    map_dir: str = ""
    weights: str = ""
    verify: bool = True
    tracking: LocalizerConfig = field(default_factory=LocalizerConfig)
    radar: RadarInputConfig = field(default_factory=RadarInputConfig)
    retry_until_confident: bool = True
    localizer: GlobalLocalizerConfig = field(default_factory=GlobalLocalizerConfig)
    use_sequence: bool = True
    sequence: SequenceConfig = field(default_factory=SequenceConfig)

    def __post_init__(self) -> None:
        if not self.map_dir:
            raise BadInputError("parameter 'map_dir' is empty: pass the map store directory "
                                "(--ros-args -p map_dir:=/path/to/MAP)")
        super().__post_init__()
        if self.verify and self.tracking.method == "odometry_only":
            raise BadInputError("parameter 'tracking.method' is 'odometry_only': verification needs a matcher "
                                "(shared_embedding or handcrafted), or set verify:=false")
        if self.verify and not self.tracking.verification.candidates <= self.localizer.top_k:
            raise BadInputError(f"parameter 'tracking.verification.candidates' must be <= localizer.top_k = "
                                f"{self.localizer.top_k}, got {self.tracking.verification.candidates}")


class GlobalLocalizerNode:
    """Composition over rclpy.Node (the class stays importable without a running ROS graph)."""

    def __init__(self) -> None:
        from rclpy.node import Node

        from radar_lidar_loc.mapping import MapStore
        from radar_lidar_loc.place_recognition.localizer import GlobalLocalizer

        self.node = Node("global_localizer")
        self.cfg: GlobalLocalizerNodeConfig = declare_config(self.node, GlobalLocalizerNodeConfig)
        self.base_to_radar = self.cfg.base_to_radar()
        t0 = time.perf_counter()
        # Weights first: a bad weights file is reported even when the map is also wrong.
        OnnxNet(self.cfg.weights or SHIPPED_WEIGHTS, "place_recognition")
        # "unknown": a tile found unreadable while verifying is unknown area (reported by
        # `_report_bad_tiles`) instead of an exception that would stop the node.
        store = MapStore(self.cfg.map_dir, bad_tiles="unknown")
        self.store = store
        verifier = None
        if self.cfg.verify:
            from radar_lidar_loc.tracking.localizer import make_verifier

            verifier = make_verifier(store, self.cfg.tracking, self.base_to_radar)
            verifier.scan_matcher.warm_up()
            verifier.prepare(embed=True)  # the map's windows for verification, now, not in the first answer
        self.localizer = GlobalLocalizer(store, self.cfg.weights or None, self.cfg.localizer, verifier)
        self.log = ThrottledLog(self.node, 5.0)
        self.diag = DiagnosticsReporter(self.node, "global localization")
        for key in ("scans_received", "scans_rejected", "localizations", "confident", "unconfident", "published",
                    "localization_errors"):
            self.diag.count(key, 0)
        self._bad_tiles_reported: set[str] = set()
        self._last_status = (DiagnosticsReporter.WARN, "waiting for a radar scan")
        self.diag.set("bad_tiles", 0)
        self.diag.set("keyframes", len(self.localizer))
        self.diag.set("weights_hash", self.localizer.model.hash)
        self.diag.set("search", self.localizer.index.backend)
        self.diag.set("verify_candidates", self.cfg.tracking.verification.candidates if self.cfg.verify else 0)
        self._status(*self._last_status)
        self.pub = self.node.create_publisher(PoseWithCovarianceStamped, "/global_localization/pose", latched_qos())
        self.radar_input = RadarInput(self.node, self.cfg.radar, self.diag, self.log, self._on_radar_scan,
                                      sensor_qos())
        self.node.create_service(Trigger, "~/relocalize", self._on_relocalize)
        self._latest: tuple[int, PolarScan] | None = None
        self._pending = True  # localize on the first scan
        self._answered_stamp: int | None = None  # stamp of the scan answered last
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
            f"{self.localizer.model.path.name} ({self.localizer.model.hash}), {self.localizer.search_note}; ready in "
            f"{time.perf_counter() - t0:.1f} s; waiting for /radar/polar")

    # ------------------------------------------------------------------ input
    def _on_radar_scan(self, stamp_ns: int, scan: PolarScan, _stamp_msg) -> None:
        """A scan `RadarInput` accepted: the latest, into the sequence, localized when pending."""
        self._latest = (stamp_ns, scan)
        if self.sequence is not None:
            self._unpaired.append((stamp_ns, scan))
            self._pair()
        if self._pending:
            self._localize()

    def _on_odom(self, msg: Odometry) -> None:
        try:
            stamp, pose = odom_from_msg(msg)
        except BadInputError as exc:
            self.diag.count("odom_rejected")
            self.log.warn("odom", f"rejected {exc}")
            return
        self._odom.add(stamp, pose)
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
                self.radar_input.reject(exc)
                continue
            self._seq_newest = (stamp_ns, scan)
            self.diag.set("sequence_scans", len(self.sequence))

    # ------------------------------------------------------------------ localization
    def _localize(self) -> tuple[bool, str]:
        """Localize the latest scan: (success, the answer in words), as ~/relocalize answers."""
        try:
            return self._localize_latest()
        except RllError as exc:  # anything but a bad scan (handled inside): say so, count it, live on
            self.diag.count("localization_errors")
            self.diag.set("last_error", str(exc))
            self._status(DiagnosticsReporter.ERROR, f"localization failed: {exc}")
            self.log.error("error:" + re.sub(r"[-0-9.]+", "#", str(exc)), f"global localization failed: {exc}")
            self._pending = self.cfg.retry_until_confident
            return False, f"localization failed: {exc}"
        finally:
            self._report_bad_tiles()

    def _localize_latest(self) -> tuple[bool, str]:
        if self._latest is None:
            return False, "no radar scan received yet: publish /radar/polar first"
        stamp_ns, scan = self._latest
        if stamp_ns == self._answered_stamp:
            # Asked again before a new scan came (the node was busy): the same scan would give the
            # same answer, so answer the next scan instead.
            self._pending = True
            return False, "the latest radar scan was answered already: answering the next one"
        try:
            result = None
            if self._sequence_ready(stamp_ns):
                seq_ns, seq_scan = self._seq_newest
                velocity = self._odom.velocity(seq_ns, VELOCITY_WINDOW_S)
                result = self.sequence.localize(self.base_to_radar, seq_scan, velocity)
                if result.confident:
                    stamp_ns, scan = seq_ns, seq_scan
                else:
                    # The sequence may span a jump (a kidnap, a gap in the odometry): the latest scan
                    # alone is asked at once rather than on the next request.
                    seq_reason = result.reason
                    result = self.localizer.localize(scan, self.base_to_radar)
                    result = dataclasses.replace(result, reason=f"{result.reason} (the sequence of scans: {seq_reason})")
            if result is None:
                result = self.localizer.localize(scan, self.base_to_radar)
            self._answered_stamp = stamp_ns
        except BadInputError as exc:
            self.radar_input.reject(exc)
            self._latest = None
            return False, f"the latest radar scan was rejected: {exc}"
        self.diag.count("localizations")
        self.diag.set("query_ms", result.query_ms)
        self.diag.set("descriptor_distance", result.score)
        self.diag.set("last_reason", result.reason)
        if not result.confident:
            self.diag.count("unconfident")
            self._status(DiagnosticsReporter.WARN, result.reason)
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
        self._status(DiagnosticsReporter.OK, "localized: " + text)
        self.node.get_logger().info(f"global localization published: {text} ({result.query_ms:.0f} ms)")
        return True, text

    def _report_bad_tiles(self) -> None:
        """Log each map tile the store found unreadable once, and keep /diagnostics on it."""
        bad = dict(self.store.bad_tiles)  # tile id -> the store's message (names the file)
        new = sorted(set(bad) - self._bad_tiles_reported)
        if not new:
            return
        for tid in new:
            self._bad_tiles_reported.add(tid)
            what = re.sub(r";\s*rebuild the map.*$", "", bad[tid])  # said once, below
            path = str(self.store.tile_path(tid))
            if path not in what:
                what = f"map tile '{tid}' ({path}): {what}"
            self.node.get_logger().error(
                f"{what}. The verifier reads this tile as unknown area, so places on it may not verify: "
                f"rebuild the map with rll build-map and restart global_localizer")
        self.diag.set("bad_tiles", len(bad))
        self.diag.set("bad_tile_ids", ",".join(sorted(bad)))
        self._status(*self._last_status)

    def _status(self, level: int, message: str) -> None:
        """The /diagnostics status; ERROR, saying so first, while the map has unreadable tiles."""
        self._last_status = (level, message)
        bad = self.store.bad_tiles
        if bad:
            level = DiagnosticsReporter.ERROR
            message = (f"{len(bad)} unreadable map tile(s) ({', '.join(sorted(bad))}) read as unknown area: rebuild "
                       f"the map with rll build-map; {message}")
        self.diag.status(level, message)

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
