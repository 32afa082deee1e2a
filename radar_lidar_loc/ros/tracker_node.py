"""`tracker` node (contract 4): radar scans in, `/radar_pose` out, through the core `Localizer`.

Subscribes
- `/radar/polar` (`sensor_msgs/Image`) and `/radar/polar/compressed` (`CompressedImage`, PNG),
  layout from `radar.layout`, sensor-data QoS. Every message is decoded by the offline code
  (`radar.decode_image` / `decode_png`); a bad one is rejected with one throttled log line naming
  the field and value, counted in `/diagnostics`, and the node keeps running.
- `/odom` (`nav_msgs/Odometry`, optional): wheel odometry, interpolated at each scan's stamp
  (deep best-effort queue, so nothing is dropped while a scan is being tracked). While odometry is
  flowing, a scan waits until the first `/odom` message at or after its stamp has arrived (at most
  `odom_wait_s` of wall time; a newer scan also ends the wait): the `Localizer` then gets the
  same interpolated odometry as `rll eval tracking` gets from the session reader, never a
  constant-velocity extrapolation from the two newest messages (which was off by up to ~11 deg
  in turns when the radar callback ran before the queued odometry callbacks).
- `/initialpose` (`PoseWithCovarianceStamped`): frame must be `map`, values finite, covariance
  positive definite (an all-zero covariance means "use localizer.initial_std_*"); else rejected.
- `/global_localization/pose` (`PoseWithCovarianceStamped`, transient_local): the global
  localizer's answer for the scan of its stamp; carried to the current scan by odometry, used
  to start and, while lost, to relocalize (the `Localizer` verifies it with the tracking matcher
  before accepting it). A scan that found no initial pose is kept, and tracked again as soon as
  the global pose for it arrives (so the first scan gets a pose, as offline). A global pose is
  used up to `global_pose_max_age_s` after its stamp, or up to `global_pose_max_carry_s` when
  odometry carries it to the scan (the global localizer's verification takes 0.5-5 s). While lost,
  and while waiting for an initial pose after a global pose could not be used, the node calls
  `global_localizer_service` every `localizer.relocalize_every` scans.
- `/map/local` (`nav_msgs/OccupancyGrid`, transient_local): the map around the vehicle (or
  `map_dir` to read a map store directly).
Publishes `/radar_pose` (`PoseWithCovarianceStamped`, frame `map`, reliable), `/radar_odom`
(`nav_msgs/Odometry`, map -> base_link, twist in base_link), `/diagnostics` (status, match
confidence and distance, innovation, covariance ellipse, lost scans, relocalizations, per-scan
latency), TF `map -> odom` when `tf2_ros` is importable and `publish_tf` is true.
Service `~/relocalize` (`std_srvs/Trigger`): drops the current track and asks the global
localizer (`global_localizer_service`) for a new pose.

Time: a header stamp that goes backwards by less than `time_jump_threshold_s` is an out-of-order
message and is rejected; a larger backward jump (a looping bag, a restarted player) resets the
localizer cleanly (it waits for a new initial pose). Honours `use_sim_time` (rclpy's parameter).
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import OccupancyGrid, Odometry
from sensor_msgs.msg import CompressedImage, Image
from std_srvs.srv import Trigger

from radar_lidar_loc.errors import BadInputError, RllError
from radar_lidar_loc.geometry import Pose2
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
    pose_from_msg,
    pose_to_msg,
    reliable_qos,
    run_node,
    scan_from_compressed_msg,
    scan_from_image_msg,
    sensor_qos,
    stamp_to_ns,
)
from radar_lidar_loc.tracking.localizer import STATUS_LOST, Localizer, LocalizerConfig
from radar_lidar_loc.tracking.occupancy_window import OccupancyGridMap


@dataclass
class TrackerNodeConfig:
    """Parameters of the tracker node (see config/tracker.yaml)."""

    radar: RadarInputConfig = field(default_factory=RadarInputConfig)
    localizer: LocalizerConfig = field(default_factory=LocalizerConfig)
    time_jump_threshold_s: float = 1.0
    map_dir: str = ""
    base_to_radar_x: float = 0.0
    base_to_radar_y: float = 0.0
    base_to_radar_yaw: float = 0.0
    publish_tf: bool = False
    global_pose_max_age_s: float = 2.0
    global_pose_max_carry_s: float = 15.0
    global_localizer_service: str = "/global_localizer/relocalize"
    relocalize_min_interval_s: float = 2.0  # wall s between an answer and the next request
    odom_wait_s: float = 0.3

    def __post_init__(self) -> None:
        if self.relocalize_min_interval_s < 0:
            raise BadInputError(f"parameter 'relocalize_min_interval_s' must be >= 0, got {self.relocalize_min_interval_s}")
        if self.odom_wait_s <= 0:
            raise BadInputError(f"parameter 'odom_wait_s' must be > 0, got {self.odom_wait_s}")
        if self.time_jump_threshold_s <= 0:
            raise BadInputError(f"parameter 'time_jump_threshold_s' must be > 0, got {self.time_jump_threshold_s}")
        if not 0 < self.global_pose_max_age_s <= self.global_pose_max_carry_s:
            raise BadInputError("parameters 'global_pose_max_age_s' > 0 and 'global_pose_max_carry_s' >= it are needed, "
                                f"got {self.global_pose_max_age_s} and {self.global_pose_max_carry_s}")
        if not all(math.isfinite(v) for v in (self.base_to_radar_x, self.base_to_radar_y, self.base_to_radar_yaw)):
            raise BadInputError("parameters 'base_to_radar_*' must be finite")


class TopicGlobalLocalizer:
    """The `Localizer`'s global localizer, fed by `/global_localization/pose` messages.

    `localize` hands out the newest pose not used before, if it is no older than `max_age_s`
    relative to the scan (the global localizer node answers a scan we also see), or `max_carry_s`
    when odometry carries it. The pose is of base_link at the global pose's stamp;
    `odom_at(stamp_ns) -> Pose2 | None` (odometry) carries it to the scan's stamp when both are
    known.
    """

    def __init__(self, max_age_s: float, odom_at=None, max_carry_s: float | None = None) -> None:
        self.max_age_ns = int(max_age_s * 1e9)
        self.max_carry_ns = int((max_carry_s if max_carry_s is not None else max_age_s) * 1e9)
        self.latest: tuple[int, Pose2, np.ndarray] | None = None
        self.used_stamp: int | None = None
        self.scan_stamp_ns = 0
        self.odom_at = odom_at

    def offer(self, stamp_ns: int, pose: Pose2, cov: np.ndarray) -> None:
        self.latest = (stamp_ns, pose, cov)

    def localize(self, scan: PolarScan, base_to_radar: Pose2 = Pose2()):
        from radar_lidar_loc.place_recognition.localizer import GlobalPose

        if self.latest is None:
            return GlobalPose(Pose2(), np.eye(3), math.inf, False, "no /global_localization/pose received yet")
        stamp, pose, cov = self.latest
        if stamp == self.used_stamp:
            return GlobalPose(pose, cov, math.inf, False, "the latest global pose was used already")
        age = abs(self.scan_stamp_ns - stamp)
        carry = None
        if self.odom_at is not None and stamp != self.scan_stamp_ns:
            o_g, o_s = self.odom_at(stamp), self.odom_at(self.scan_stamp_ns)
            if o_g is not None and o_s is not None:
                carry = o_g.inverse() @ o_s
        if age > (self.max_carry_ns if carry is not None else self.max_age_ns):
            return GlobalPose(pose, cov, math.inf, False, f"the latest global pose is too old ({age * 1e-9:.1f} s)")
        self.used_stamp = stamp
        if carry is not None:
            pose = pose @ carry
        return GlobalPose(pose, cov, 0.0, True, "from /global_localization/pose")


class TrackerNode:
    """Composition over rclpy.Node so the class stays importable without a running ROS graph."""

    def __init__(self) -> None:
        from rclpy.node import Node

        self.node = Node("tracker")
        self.cfg: TrackerNodeConfig = declare_config(self.node, TrackerNodeConfig)
        self.params = self.cfg.radar.params()
        self.log = ThrottledLog(self.node, 5.0)
        self.diag = DiagnosticsReporter(self.node, "radar input")
        for key in ("scans_received", "scans_rejected", "time_jumps", "initialposes_rejected", "odom_rejected",
                    "maps_received", "maps_rejected", "scans_tracked"):
            self.diag.count(key, 0)
        self.diag.status(DiagnosticsReporter.WARN, "waiting for radar scans")
        self._last_stamp_ns: int | None = None
        self.base_to_radar = Pose2(self.cfg.base_to_radar_x, self.cfg.base_to_radar_y, self.cfg.base_to_radar_yaw)
        self.global_source = TopicGlobalLocalizer(self.cfg.global_pose_max_age_s, self._odom_at,
                                                  self.cfg.global_pose_max_carry_s)
        map_source = None
        if self.cfg.map_dir:
            from radar_lidar_loc.mapping.store import MapStore

            map_source = MapStore(self.cfg.map_dir)
        self.localizer = Localizer(map_source, self.cfg.localizer, self.global_source, base_to_radar=self.base_to_radar)
        self.localizer.warm_up()
        # Odometry history by time, not count: a global pose up to global_pose_max_carry_s old is
        # carried by it whatever the driver's rate.
        self._odom = OdometryHistory(int((self.cfg.global_pose_max_carry_s + 1.0) * 1e9) + ODOM_MAX_GAP_NS)
        # A scan waiting for the odometry that brackets its stamp: (stamp, scan, header stamp, wall s).
        self._pending: tuple[int, PolarScan, object, float] | None = None
        # The last scan that found no initial pose, tracked again when its global pose arrives.
        self._awaiting_pose: tuple[int, PolarScan, object] | None = None
        self._reloc_future = None
        self._scans_since_reloc_call = 0
        self._reloc_answered: float | None = None  # monotonic s when the last request was seen answered
        self._last_status = ""
        self._tf = self._make_tf_broadcaster() if self.cfg.publish_tf else None
        self.pose_pub = self.node.create_publisher(PoseWithCovarianceStamped, "/radar_pose", reliable_qos(10))
        self.odom_pub = self.node.create_publisher(Odometry, "/radar_odom", reliable_qos(10))
        self.node.create_subscription(Image, "/radar/polar", self._on_image, sensor_qos())
        self.node.create_subscription(CompressedImage, "/radar/polar/compressed", self._on_compressed, sensor_qos())
        self.node.create_subscription(Odometry, "/odom", self._on_odom, ODOM_QOS)
        self.node.create_subscription(PoseWithCovarianceStamped, "/initialpose", self._on_initialpose, reliable_qos(5))
        self.node.create_subscription(PoseWithCovarianceStamped, "/global_localization/pose", self._on_global,
                                      latched_qos())
        self.node.create_subscription(OccupancyGrid, "/map/local", self._on_map, latched_qos())
        self.node.create_service(Trigger, "~/relocalize", self._on_relocalize)
        self._gl_client = self.node.create_client(Trigger, self.cfg.global_localizer_service)
        from rclpy.clock import Clock, ClockType

        # Wall clock: the wait for odometry must end even when /clock stops.
        self.node.create_timer(0.05, self._on_wait_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.node.get_logger().info(
            f"tracker: method {self.cfg.localizer.method}, listening on /radar/polar (layout {self.cfg.radar.layout}); "
            + ("map from " + self.cfg.map_dir if self.cfg.map_dir else "waiting for a map on /map/local")
            + "; waiting for an initial pose (/initialpose or /global_localization/pose)")

    # ------------------------------------------------------------------ inputs
    def _make_tf_broadcaster(self):
        try:
            import tf2_ros
        except ImportError:
            self.node.get_logger().warning("publish_tf is set but tf2_ros is not importable: no map -> odom TF")
            return None
        return tf2_ros.TransformBroadcaster(self.node)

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
        self.on_scan(stamp_ns, scan, msg.header.stamp)

    def _on_odom(self, msg: Odometry) -> None:
        try:
            stamp = self._odom.add_msg(msg)
        except BadInputError as exc:
            self.diag.count("odom_rejected")
            self.log.warn("odom", f"rejected {exc}")
            return
        if self._pending is not None and stamp >= self._pending[0]:
            self._flush_pending()  # the scan's stamp is bracketed now: interpolate, as offline

    def _on_wait_timer(self) -> None:
        if self._pending is not None and time.monotonic() - self._pending[3] > self.cfg.odom_wait_s:
            self.diag.count("odom_wait_timeouts")
            self._flush_pending()

    def _flush_pending(self) -> None:
        stamp_ns, scan, stamp_msg, _ = self._pending
        self._pending = None
        self._track(stamp_ns, scan, stamp_msg)

    def _odom_at(self, stamp_ns: int) -> Pose2 | None:
        """Odometry pose at a scan stamp (`OdometryHistory.at`), counting extrapolations."""
        pose = self._odom.at(stamp_ns)
        if pose is not None and stamp_ns > self._odom.last_stamp:
            self.diag.count("odom_extrapolated")
        return pose

    def _on_initialpose(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            pose, cov = pose_from_msg(msg, "map")
            if not np.any(cov):
                cov = None
            self.localizer.set_initial_pose(pose, cov)
        except BadInputError as exc:
            self.diag.count("initialposes_rejected")
            self.diag.set("last_rejection", f"/initialpose: {exc}")
            self.node.get_logger().warning(f"rejected /initialpose: {exc}")
            return
        self.node.get_logger().info(f"initial pose set from /initialpose: x {pose.x:.2f} y {pose.y:.2f} "
                                    f"yaw {math.degrees(pose.yaw):.1f} deg")

    def _on_global(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            pose, cov = pose_from_msg(msg, "map")
        except BadInputError as exc:
            self.log.warn("global", f"rejected /global_localization/pose: {exc}")
            return
        stamp_ns = stamp_to_ns(msg.header.stamp)
        self.global_source.offer(stamp_ns, pose, cov)
        waiting = self._awaiting_pose
        if waiting is not None and not self.localizer.initialized and waiting[0] == stamp_ns:
            self._awaiting_pose = None
            self._track(*waiting)  # the answer for the scan that is still waiting for a pose

    def _on_map(self, msg: OccupancyGrid) -> None:
        if self.cfg.map_dir:
            return  # a map store was given: it wins
        try:
            grid = OccupancyGridMap.from_msg_fields(msg.header.frame_id, int(msg.info.width), int(msg.info.height),
                                                    float(msg.info.resolution), msg.info.origin.position.x,
                                                    msg.info.origin.position.y, msg.info.origin.orientation,
                                                    np.asarray(msg.data, dtype=np.int8))
        except BadInputError as exc:
            self.diag.count("maps_rejected")
            self.log.warn("map", f"rejected /map/local: {exc}")
            return
        self.diag.count("maps_received")
        self.localizer.set_map_source(grid)

    def _on_relocalize(self, request, response):
        self.localizer.reset()
        if self._gl_client.service_is_ready():
            self._gl_client.call_async(Trigger.Request())
            response.success = True
            response.message = "track dropped; asked the global localizer for a new pose"
        else:
            response.success = False
            response.message = (f"track dropped, but {self.cfg.global_localizer_service} is not available: "
                                "publish /initialpose or start the global_localizer node")
        self.node.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------------ per scan
    def on_scan(self, stamp_ns: int, scan: PolarScan, stamp_msg) -> None:
        """A decoded scan: track it now, or once the odometry after its stamp has arrived."""
        if self.localizer.map_store is None:
            self.diag.status(DiagnosticsReporter.WARN, "waiting for a map on /map/local")
            self.log.warn("wait-map", "tracker: scan received, still waiting for a map on /map/local")
            return
        if self._pending is not None:
            self._flush_pending()  # a newer scan is here: the older one waits no longer
        if self._odom.due(stamp_ns):
            self._pending = (stamp_ns, scan, stamp_msg, time.monotonic())
            return
        self._track(stamp_ns, scan, stamp_msg)

    def _track(self, stamp_ns: int, scan: PolarScan, stamp_msg) -> None:
        self.global_source.scan_stamp_ns = stamp_ns
        odom = self._odom_at(stamp_ns)
        try:
            res = self.localizer.process(stamp_ns, scan, odom)
        except RllError as exc:
            self.diag.count("scans_failed")
            self.log.warn(re.sub(r"[-0-9.]+", "#", str(exc)), f"tracking failed on this scan: {exc}")
            return
        if res is None:
            self._awaiting_pose = (stamp_ns, scan, stamp_msg)
            if self.global_source.latest is not None:
                self._ask_global_localizer()  # a global pose came but could not be used: ask for a new one
            self.diag.status(DiagnosticsReporter.WARN, "waiting for an initial pose (/initialpose or global localization)")
            self.log.warn("wait-pose", "tracker: waiting for an initial pose (/initialpose or /global_localization/pose)")
            return
        self._awaiting_pose = None
        self.diag.count("scans_tracked")
        if res.status == STATUS_LOST:
            self._ask_global_localizer()
        self.pose_pub.publish(pose_to_msg(res.pose, res.covariance, stamp_msg, "map"))
        self.odom_pub.publish(self._odometry_msg(res, stamp_msg))
        if self._tf is not None and odom is not None:
            self._publish_tf(res.pose @ odom.inverse(), stamp_msg)
        self._report(res)

    def _ask_global_localizer(self) -> None:
        """While lost (or without a usable initial pose): ask the global localizer node for a pose
        every `relocalize_every` scans."""
        self._scans_since_reloc_call += 1
        busy = self._reloc_future is not None and not self._reloc_future.done()
        if busy or self._scans_since_reloc_call < self.cfg.localizer.relocalize_every:
            return
        now = time.monotonic()
        if self._reloc_future is not None and self._reloc_answered is None:
            self._reloc_answered = now  # first seen done now
        # Each request costs the global localizer a verification (0.5-5 s of CPU on 2 cores): back
        # to back they starve this node on a small machine, so it gets a rest after each answer.
        if self._reloc_answered is not None and now - self._reloc_answered < self.cfg.relocalize_min_interval_s:
            return
        if not self._gl_client.service_is_ready():
            self.log.warn("reloc-service", f"lost, and {self.cfg.global_localizer_service} is not available: "
                                           "publish /initialpose or start the global_localizer node")
            return
        self._scans_since_reloc_call = 0
        self._reloc_answered = None
        self._reloc_future = self._gl_client.call_async(Trigger.Request())
        self.diag.count("relocalization_requests")

    def _odometry_msg(self, res, stamp_msg) -> Odometry:
        from radar_lidar_loc.geometry import cov3_to_ros6x6

        msg = Odometry()
        msg.header.stamp = stamp_msg
        msg.header.frame_id = "map"
        msg.child_frame_id = "base_link"
        pm = pose_to_msg(res.pose, res.covariance, stamp_msg, "map")
        msg.pose = pm.pose
        vx, vy, wz = res.velocity
        msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.angular.z = vx, vy, wz
        msg.twist.covariance = [float(v) for v in cov3_to_ros6x6(np.diag([0.25, 0.25, 0.01]))]
        return msg

    def _publish_tf(self, map_to_odom: Pose2, stamp_msg) -> None:
        from geometry_msgs.msg import TransformStamped

        from radar_lidar_loc.geometry import yaw_to_quaternion

        t = TransformStamped()
        t.header.stamp = stamp_msg
        t.header.frame_id = "map"
        t.child_frame_id = "odom"
        t.transform.translation.x, t.transform.translation.y = map_to_odom.x, map_to_odom.y
        q = yaw_to_quaternion(map_to_odom.yaw)
        r = t.transform.rotation
        r.x, r.y, r.z, r.w = q
        self._tf.sendTransform(t)

    def _report(self, res) -> None:
        d = self.diag
        d.set("latency_ms", round(res.runtime_ms, 2))
        d.set("lost_scans", res.lost_scans)
        d.set("relocalizations", res.relocalizations)
        d.set("failed_matches_in_row", res.failures_in_row)
        d.set("confidence_baseline", round(res.confidence_baseline, 4))
        d.set("loss_reason", res.loss_reason)
        if res.relocalized or res.status == STATUS_LOST:
            d.set("last_verification", self.localizer.last_verification)
        if res.match is not None:
            d.set("match_confidence", round(res.match.confidence, 4))
            d.set("match_distance", round(res.match.min_distance, 6))
        if res.update is not None:
            d.set("innovation_mahalanobis_sq", round(res.update.mahalanobis_sq, 3))
            d.set("innovation_m", round(float(np.hypot(*res.update.innovation[:2])), 3))
            d.set("update_accepted", res.update.accepted)
        evals, evecs = np.linalg.eigh(res.covariance[:2, :2])
        d.set("ellipse_major_m", round(float(math.sqrt(max(evals[1], 0.0))), 4))
        d.set("ellipse_minor_m", round(float(math.sqrt(max(evals[0], 0.0))), 4))
        d.set("ellipse_angle_deg", round(math.degrees(math.atan2(evecs[1, 1], evecs[0, 1])), 2))
        d.set("yaw_std_deg", round(math.degrees(math.sqrt(res.covariance[2, 2])), 4))
        if res.status == STATUS_LOST:
            d.status(DiagnosticsReporter.WARN, "lost: waiting for global localization to relocalize")
        else:
            d.status(DiagnosticsReporter.OK, "tracking")
        # State changes in the log (the diagnostics carry the details).
        p = res.pose
        where = f"x {p.x:.1f} y {p.y:.1f} yaw {math.degrees(p.yaw):.1f} deg"
        if res.relocalized:
            self.node.get_logger().info(f"tracker: (re)initialised from global localization at {where}; "
                                        f"{self.localizer.last_verification[:300]}")
        elif res.status != self._last_status:
            if res.status == STATUS_LOST:
                self.node.get_logger().warning(f"tracker: track lost at {where}: {res.loss_reason}")
            elif self._last_status == STATUS_LOST:
                self.node.get_logger().info(f"tracker: track recovered at {where}")
        self._last_status = res.status

    # ------------------------------------------------------------------ checks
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
        self._odom.clear()
        self._pending = None
        self._awaiting_pose = None
        self.localizer.reset()


def main(argv: list[str] | None = None) -> int:
    return run_node(lambda: TrackerNode().node, argv)


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["TrackerNode", "TrackerNodeConfig", "main", "ns_to_stamp"]
