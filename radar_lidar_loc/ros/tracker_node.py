"""`tracker` node (contract 4): radar scans in, `/radar_pose` out, through the core `Localizer`.

Subscribes
- `/radar/polar` (`sensor_msgs/Image`) and `/radar/polar/compressed` (`CompressedImage`, PNG),
  layout from `radar.layout`, sensor-data QoS. Every message goes through `ros.radar_input` and is
  decoded by the offline code (`radar.decode_image` / `decode_png`); a bad one is rejected with one throttled log line naming
  the field and value, counted in `/diagnostics`, and the node keeps running.
- `/odom` (`nav_msgs/Odometry`, optional): wheel odometry, interpolated at each scan's stamp
  (deep best-effort queue, so nothing is dropped while a scan is being tracked). While odometry is
  flowing, a scan waits until the first `/odom` message at or after its stamp has arrived (at most
  `odom_wait_s` of wall time; a newer scan also ends the wait): the `Localizer` then gets the
  same interpolated odometry as `rll eval tracking` gets from the session reader, never a
  constant-velocity extrapolation from the two newest messages (which was off by up to ~11 deg
  in turns when the radar callback ran before the queued odometry callbacks). Without /odom (none
  at all, or none near the scan's stamp) the scan is predicted by radar odometry, its motion
  matched against the previous scan (`tracking.radar_odometry`); the log says when the prior
  changes, /diagnostics `motion_prior` says which one the last scan had.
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
  `global_localizer_service` every `localizer.relocalization.every` scans.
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

One module, over 400 lines: one node whose callbacks share its state; everything that is not ROS
lives in the core (`tracking.inputs`, `tracking.map_requests`, the `Localizer`), the long docstring
is the node's interface.
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
from dataclasses import dataclass, field

import numpy as np
from geometry_msgs.msg import PointStamped, PoseWithCovarianceStamped
from nav_msgs.msg import OccupancyGrid, Odometry
from std_srvs.srv import Trigger

from radar_lidar_loc.datasets.session import RadarFrame
from radar_lidar_loc.errors import BadInputError, RllError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.radar import PolarScan, RadarInputConfig
from radar_lidar_loc.ros.conversions import odom_from_msg, pose_from_msg, pose_to_msg, stamp_to_ns
from radar_lidar_loc.ros.diagnostics import DiagnosticsReporter, ThrottledLog
from radar_lidar_loc.ros.node_main import run_node
from radar_lidar_loc.ros.parameters import declare_config
from radar_lidar_loc.ros.qos import ODOM_QOS, latched_qos, latest_sensor_qos, reliable_qos
from radar_lidar_loc.ros.radar_input import RadarInput, RadarMountConfig
from radar_lidar_loc.tracking.inputs import ODOM_MAX_GAP_NS, OdometryHistory, TopicGlobalLocalizer
from radar_lidar_loc.tracking.localizer import (
    PRIOR_CONSTANT_VELOCITY,
    PRIOR_RADAR,
    PRIOR_WHEEL,
    STATUS_LOST,
    VELOCITY_VARIANCES,
    Localizer,
    LocalizerConfig,
)
from radar_lidar_loc.tracking.map_requests import MapRequestConfig, MapRequester
from radar_lidar_loc.tracking.occupancy_window import OccupancyGridMap

_PRIOR_TEXT = {PRIOR_WHEEL: "wheel odometry (/odom)",
               PRIOR_RADAR: "radar odometry (no /odom at the scan's stamp: scan-to-scan radar matching)",
               PRIOR_CONSTANT_VELOCITY: "constant velocity (no /odom, and the scan did not match the one before)"}


@dataclass
class TrackerNodeConfig(RadarMountConfig):
    """Parameters of the tracker node (see config/tracker.yaml); `base_to_radar_*` from
    `RadarMountConfig`."""

    radar: RadarInputConfig = field(default_factory=RadarInputConfig)
    localizer: LocalizerConfig = field(default_factory=LocalizerConfig)
    time_jump_threshold_s: float = 1.0
    map_dir: str = ""
    publish_tf: bool = False
    global_pose_max_age_s: float = 2.0
    # An answer is carried by odometry as long as odometry covers the gap (a busy global localizer
    # answers late); the odometry history is kept this long.
    global_pose_max_carry_s: float = 60.0
    global_localizer_service: str = "/global_localizer/relocalize"
    relocalize_min_interval_s: float = 1.0  # wall s between an answer and the next request
    # Long enough for odometry delayed by a busy CPU: extrapolating it into a turn costs degrees.
    odom_wait_s: float = 1.0
    max_scan_age_s: float = 1.0  # a scan this far behind the newest odometry on arrival is dropped
    map_request: MapRequestConfig = field(default_factory=MapRequestConfig)

    def __post_init__(self) -> None:
        if self.relocalize_min_interval_s < 0:
            raise BadInputError(f"parameter 'relocalize_min_interval_s' must be >= 0, got {self.relocalize_min_interval_s}")
        if not self.max_scan_age_s > 0:
            raise BadInputError(f"parameter 'max_scan_age_s' must be > 0, got {self.max_scan_age_s}")
        if self.odom_wait_s <= 0:
            raise BadInputError(f"parameter 'odom_wait_s' must be > 0, got {self.odom_wait_s}")
        if self.time_jump_threshold_s <= 0:
            raise BadInputError(f"parameter 'time_jump_threshold_s' must be > 0, got {self.time_jump_threshold_s}")
        if not 0 < self.global_pose_max_age_s <= self.global_pose_max_carry_s:
            raise BadInputError("parameters 'global_pose_max_age_s' > 0 and 'global_pose_max_carry_s' >= it are needed, "
                                f"got {self.global_pose_max_age_s} and {self.global_pose_max_carry_s}")
        super().__post_init__()


class TrackerNode:
    """Composition over rclpy.Node so the class stays importable without a running ROS graph."""

    def __init__(self) -> None:
        from rclpy.node import Node

        self.node = Node("tracker")
        self.cfg: TrackerNodeConfig = declare_config(self.node, TrackerNodeConfig)
        self.log = ThrottledLog(self.node, 5.0)
        self.diag = DiagnosticsReporter(self.node, "radar input")
        for key in ("scans_received", "scans_rejected", "time_jumps", "initialposes_rejected", "odom_rejected",
                    "maps_received", "maps_rejected", "scans_tracked", "scans_skipped", "scans_stale",
                    "scans_without_map", "map_requests"):
            self.diag.count(key, 0)
        self.diag.status(DiagnosticsReporter.WARN, "waiting for radar scans")
        self._last_stamp_ns: int | None = None
        self.base_to_radar = self.cfg.base_to_radar()
        map_source = None
        if self.cfg.map_dir:
            from radar_lidar_loc.mapping.store import MapStore

            map_source = MapStore(self.cfg.map_dir, bad_tiles="unknown")
        self.global_source = TopicGlobalLocalizer(self.cfg.global_pose_max_age_s, self._carry_pose_at,
                                                  self.cfg.global_pose_max_carry_s, covers=self._covers)
        # The topic's answers are looked at on every scan (free when there is none); new ones are
        # asked for every `localizer.relocalization.every` scans (`_ask_global_localizer`).
        loc_cfg = dataclasses.replace(self.cfg.localizer, relocalization=dataclasses.replace(
            self.cfg.localizer.relocalization, every=1))
        self.localizer = Localizer(map_source, loc_cfg, self.global_source, base_to_radar=self.base_to_radar)
        self.localizer.warm_up()
        self.map_requester = MapRequester(self.cfg.map_request, self.localizer.map_radius_m())
        self._bad_tiles_reported: set[str] = set()
        self._motion_prior = ""  # the last scan's (logged when it changes)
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
        self._last_verification = ""
        self._tf = self._make_tf_broadcaster() if self.cfg.publish_tf else None
        self.pose_pub = self.node.create_publisher(PoseWithCovarianceStamped, "/radar_pose", reliable_qos(10))
        self.odom_pub = self.node.create_publisher(Odometry, "/radar_odom", reliable_qos(10))
        self.map_request_pub = self.node.create_publisher(PointStamped, "/map/request", reliable_qos(5))
        # Only the newest scan is kept: when tracking falls behind (a busy CPU), older scans are
        # superseded instead of queued, and the filter predicts across the gap with odometry.
        self.radar_input = RadarInput(self.node, self.cfg.radar, self.diag, self.log, self._on_radar_scan,
                                      latest_sensor_qos(), check_stamp=self._check_stamp)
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
            + ("map from " + self.cfg.map_dir if self.cfg.map_dir else "map from the map server (/map/local, "
               "asked for on /map/request)")
            + "; waiting for an initial pose (/initialpose or /global_localization/pose)")

    # ------------------------------------------------------------------ inputs
    def _make_tf_broadcaster(self):
        try:
            import tf2_ros
        except ImportError:
            self.node.get_logger().warning("publish_tf is set but tf2_ros is not importable: no map -> odom TF")
            return None
        return tf2_ros.TransformBroadcaster(self.node)

    def _on_radar_scan(self, stamp_ns: int, scan: PolarScan, stamp_msg) -> None:
        """A scan `RadarInput` accepted: skipped and stale scans counted, then `on_scan`."""
        last = self._last_stamp_ns
        self._last_stamp_ns = stamp_ns
        period_ns = 1e9 / self.radar_input.params.rotation_hz
        if last is not None and stamp_ns - last > 1.5 * period_ns:
            # Superseded in the subscription's one-deep queue while a scan was being tracked.
            self.diag.count("scans_skipped", int(round((stamp_ns - last) / period_ns)) - 1)
        # Stale: odometry (same time base as the scans, whatever the clock) is already this far
        # ahead of the scan, so the node is behind; the newer scans are what matter.
        newest = self._odom.last_stamp
        if newest is not None and newest - stamp_ns > self.cfg.max_scan_age_s * 1e9:
            self.diag.count("scans_stale")
            self.log.warn("stale", f"dropped a radar scan {(newest - stamp_ns) * 1e-9:.2f} s behind the odometry "
                                   f"(max_scan_age_s {self.cfg.max_scan_age_s}): the node is behind")
            return
        self.diag.set("decode_ms", self.radar_input.decode_ms)
        self.diag.set("last_scan_shape", f"{scan.shape[0]}x{scan.shape[1]}")
        self.on_scan(stamp_ns, scan, stamp_msg)

    def _on_odom(self, msg: Odometry) -> None:
        try:
            stamp, pose = odom_from_msg(msg)
        except BadInputError as exc:
            self.diag.count("odom_rejected")
            self.log.warn("odom", f"rejected {exc}")
            return
        self._odom.add(stamp, pose)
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

    def _carry_pose_at(self, stamp_ns: int) -> Pose2 | None:
        """What carries a global answer between scans: wheel odometry when /odom flows, else the
        localizer's radar-odometry trail (one source for both ends of a carry, never a mix)."""
        if len(self._odom):
            return self._odom_at(stamp_ns)
        odo = self.localizer.radar_odometry
        return odo.pose_at(stamp_ns) if odo is not None else None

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
        self._request_map(pose, None)
        self._prepare_window()  # the first scan then matches at once (when the map is here already)

    def _on_global(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            pose, cov = pose_from_msg(msg, "map")
        except BadInputError as exc:
            self.log.warn("global", f"rejected /global_localization/pose: {exc}")
            return
        stamp_ns = stamp_to_ns(msg.header.stamp)
        self.global_source.offer(stamp_ns, pose, cov)
        self.diag.count("global_poses_received")
        waiting = self._awaiting_pose
        if waiting is not None and not self.localizer.initialized:
            carried = self.global_source.carried(waiting[0])
            if carried is not None and not self._covers(carried):
                self._request_map(carried, None)  # verified once the map around it has come
            elif waiting[0] == stamp_ns:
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
        self._prepare_window()  # re-embedded now, not in the next scan's latency
        self.diag.set("map_window", f"x [{grid.origin_x:.0f}, {grid.origin_x + grid.image.shape[1] * grid.resolution_m:.0f}]"
                                    f" y [{grid.origin_y:.0f}, {grid.origin_y + grid.image.shape[0] * grid.resolution_m:.0f}]"
                                    f" at {grid.resolution_m:g} m")
        waiting = self._awaiting_pose
        if waiting is not None and not self.localizer.initialized and self.global_source.has_new:
            self._awaiting_pose = None
            self._track(*waiting)  # the scan that waited for the map around its global pose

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
            res = self.localizer.process(RadarFrame(stamp_ns, scan, None, odom))
        except RllError as exc:
            self.diag.count("scans_failed")
            self.log.warn(re.sub(r"[-0-9.]+", "#", str(exc)), f"tracking failed on this scan: {exc}")
            return
        finally:
            self._report_bad_tiles()
        if res is None:
            self._awaiting_pose = (stamp_ns, scan, stamp_msg)
            wanted = self.global_source.wanted
            if wanted is not None and self.global_source.has_new:
                self._request_map(wanted, None)
                text = (f"waiting for the map around the global pose ({wanted.x:.1f}, {wanted.y:.1f}) on /map/local "
                        f"(asked {self.map_requester.requests} times on /map/request)")
            else:
                if self.global_source.latest is not None:
                    self._ask_global_localizer()  # a global pose came but could not be used: ask for a new one
                text = ("waiting for an initial pose (/initialpose or /global_localization/pose): "
                        + (self.localizer.last_verification or self.global_source.reason))
            self.diag.status(DiagnosticsReporter.WARN, text[:300])
            self.log.warn("wait-pose", f"tracker: {text[:300]}")
            return
        self._awaiting_pose = None
        self.diag.count("scans_tracked")
        if res.map_missing:
            self.diag.count("scans_without_map")
        if res.status == STATUS_LOST or res.failures_in_row >= 2:
            self._ask_global_localizer()  # in doubt already: the answer is on its way when the loss comes
        if self.global_source.wanted is not None and self.global_source.has_new:
            self._request_map(self.global_source.wanted, None)  # a relocalization answer waits for its map
        else:
            self._request_map(res.pose, res.velocity)
        self.pose_pub.publish(pose_to_msg(res.pose, res.covariance, stamp_msg, "map"))
        self.odom_pub.publish(self._odometry_msg(res, stamp_msg))
        if self._tf is not None and odom is not None:
            self._publish_tf(res.pose @ odom.inverse(), stamp_msg)
        self._report(res)
        self._prepare_window()  # the next scan's map window, now that this pose is out

    def _prepare_window(self) -> None:
        """Embed the next scan's map window now, between scans (`Localizer.prepare_next`): after a
        published pose, an initial pose, or a new `/map/local` (which drops the embedded window)."""
        try:
            self.localizer.prepare_next()
        except RllError as exc:
            self.log.warn(re.sub(r"[-0-9.]+", "#", str(exc)), f"preparing the next map window failed: {exc}")

    def _report_bad_tiles(self) -> None:
        """With `map_dir`: each tile the map store found unreadable (read as unknown area) once in
        the log, naming the file, and in /diagnostics for as long as the node runs."""
        bad = getattr(self.localizer.map_store, "bad_tiles", None)
        if not bad:
            return
        for tid in sorted(set(bad) - self._bad_tiles_reported):
            self._bad_tiles_reported.add(tid)
            self.node.get_logger().error(f"{bad[tid]} (the tracker reads it as unknown area meanwhile)")
        self.diag.set("bad_tiles", ",".join(sorted(bad)))

    def _covers(self, base: Pose2) -> bool:
        """Whether the current map source holds what a match at base pose `base` reads."""
        return self.localizer.covers(base)

    def _request_map(self, base: Pose2, velocity) -> None:
        """Publish /map/request when the map source does not hold the map around `base` (with the
        look-ahead along `velocity`); repeated every map_request.retry_s while unanswered."""
        if self.cfg.map_dir:
            return  # a map store of our own holds everything
        now = time.monotonic()
        centre = self.map_requester.request(now, self.localizer.map_store, base, velocity)
        waiting = self.map_requester.waiting_s(now)
        self.diag.set("map_wait_s", round(waiting, 2))
        if centre is None:
            return
        msg = PointStamped()
        msg.header.frame_id = "map"
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.point.x, msg.point.y = float(centre[0]), float(centre[1])
        self.map_request_pub.publish(msg)
        self.diag.count("map_requests")
        self.diag.set("last_map_request", f"({centre[0]:.1f}, {centre[1]:.1f})")
        if waiting > 0:
            self.log.warn("map-wait", f"tracker: no map around ({base.x:.1f}, {base.y:.1f}) yet; asked the map server "
                                      f"on /map/request ({self.map_requester.requests} requests, waiting "
                                      f"{waiting:.1f} s): is map_server running with the right map_dir?")

    def _ask_global_localizer(self) -> None:
        """While lost (or without a usable initial pose): ask the global localizer node for a pose
        every `localizer.relocalization.every` scans."""
        self._scans_since_reloc_call += 1
        busy = self._reloc_future is not None and not self._reloc_future.done()
        if busy or self._scans_since_reloc_call < self.cfg.localizer.relocalization.every:
            return
        now = time.monotonic()
        if self._reloc_future is not None and self._reloc_answered is None:
            self._reloc_answered = now  # first seen done now
        # Each request costs the global localizer a verification (0.5-5 s of CPU on 2 cores): back
        # to back they starve this node on a small machine, so it gets a rest after each answer.
        # An answer waiting for an agreeing one is the exception: the next answer is what ends the loss.
        if (self._reloc_answered is not None and now - self._reloc_answered < self.cfg.relocalize_min_interval_s
                and not self.localizer.awaiting_confirmation):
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
        msg.twist.covariance = [float(v) for v in cov3_to_ros6x6(np.diag(VELOCITY_VARIANCES))]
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
        """The scan's outcome in /diagnostics and, at debug level, the log."""
        d = self.diag
        # One line per scan at debug level (`--ros-args --log-level tracker:=debug`).
        self.node.get_logger().debug(
            f"scan {res.stamp_ns}: {res.status}, match confidence "
            f"{res.match.confidence if res.match is not None else float('nan'):.3f}, update "
            f"{'accepted' if res.update is not None and res.update.accepted else 'none'}, failed in a row "
            f"{res.failures_in_row}, map {'missing' if res.map_missing else 'ok'}, position std "
            f"{math.sqrt(max(res.covariance[0, 0], res.covariance[1, 1])):.2f} m, {res.runtime_ms:.0f} ms")
        d.set("scan_stamp_ns", res.stamp_ns)  # the scan this status is about
        if res.motion_prior:
            d.set("motion_prior", res.motion_prior)
            d.count(f"scans_predicted_by_{res.motion_prior}")
            if res.motion_prior != self._motion_prior:
                self.node.get_logger().info(f"tracker: motion prior now {_PRIOR_TEXT[res.motion_prior]}")
                self._motion_prior = res.motion_prior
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
        d.set("position_std_m", round(float(math.sqrt(max(res.covariance[0, 0], res.covariance[1, 1]))), 3))
        if self._bad_tiles_reported:
            d.status(DiagnosticsReporter.ERROR, f"{len(self._bad_tiles_reported)} unreadable map tile(s) read as "
                                                f"unknown area (rebuild the map): {res.status}")
        elif res.status == STATUS_LOST:
            d.status(DiagnosticsReporter.WARN, "lost: dead reckoning, waiting for global localization to relocalize")
        elif res.map_missing:
            d.status(DiagnosticsReporter.WARN, "dead reckoning: no map around the vehicle yet (waiting for /map/local)")
        else:
            d.status(DiagnosticsReporter.OK, "tracking")
        # State changes in the log (the diagnostics carry the details).
        p = res.pose
        where = f"x {p.x:.1f} y {p.y:.1f} yaw {math.degrees(p.yaw):.1f} deg"
        verification = self.localizer.last_verification
        if res.relocalized:
            self.node.get_logger().info(f"tracker: (re)initialised from global localization at {where}; "
                                        f"{verification[:300]}")
        elif res.status == STATUS_LOST and verification and verification != self._last_verification:
            self.node.get_logger().info(f"tracker: relocalization attempt at scan {res.stamp_ns}: {verification[:300]}")
        self._last_verification = verification
        if not res.relocalized and res.status != self._last_status:
            if res.status == STATUS_LOST:
                self.node.get_logger().warning(f"tracker: track lost at {where}: {res.loss_reason}")
            elif self._last_status == STATUS_LOST:
                self.node.get_logger().info(f"tracker: track recovered at {where}")
        self._last_status = res.status

    # ------------------------------------------------------------------ checks
    def _check_stamp(self, stamp_ns: int) -> None:
        """A radar stamp must be newer than the last; a jump back of `time_jump_threshold_s` or
        more resets the node (a replay restarted), a smaller one is rejected (out of order)."""
        last = self._last_stamp_ns
        if last is not None and stamp_ns <= last:
            back_s = (last - stamp_ns) * 1e-9
            if back_s < self.cfg.time_jump_threshold_s:
                raise BadInputError(f"header.stamp went backwards by {back_s:.3f} s ({last} -> {stamp_ns} ns)")
            self.diag.count("time_jumps")
            self.node.get_logger().warning(f"time jumped back by {back_s:.1f} s: resetting")
            self.reset()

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


__all__ = ["TrackerNode", "TrackerNodeConfig", "main"]
