"""The live inputs of the `Localizer` (`tracking.inputs`): odometry by stamp and global poses
from elsewhere, without ROS."""

import math

import numpy as np

from radar_lidar_loc.geometry import Pose2, interpolate_poses
from radar_lidar_loc.tracking.inputs import ODOM_MAX_GAP_NS, OdometryHistory, TopicGlobalLocalizer


def test_global_pose_is_carried_by_odometry_or_refused_when_too_old():
    """A verified global pose arrives seconds after its scan: odometry carries it to the newer scan;
    without odometry it is too old after `max_age_s`."""

    def odom_at(stamp_ns):  # driving straight at 10 m/s along odom x
        return Pose2(10.0 * stamp_ns * 1e-9, 0.0, 0.0)

    carried = TopicGlobalLocalizer(2.0, odom_at, 15.0)
    carried.offer(1_000_000_000, Pose2(100.0, 50.0, math.pi / 2), np.eye(3))
    carried.scan_stamp_ns = 5_500_000_000  # 4.5 s later
    gp = carried.localize(None)
    assert gp.confident and abs(gp.pose.x - 100.0) < 1e-9 and abs(gp.pose.y - 95.0) < 1e-9  # 45 m along its heading
    assert carried.localize(None) is None and "used already" in carried.reason  # used once only, never re-checked

    blind = TopicGlobalLocalizer(2.0, lambda _stamp: None, 15.0)
    blind.offer(1_000_000_000, Pose2(100.0, 50.0, 0.0), np.eye(3))
    blind.scan_stamp_ns = 5_500_000_000
    assert blind.localize(None) is None and "odometry does not carry it" in blind.reason
    carried.offer(1_000_000_000, Pose2(100.0, 50.0, 0.0), np.eye(3))
    carried.used_stamp = None
    carried.scan_stamp_ns = 20_000_000_000  # 19 s: beyond max_carry_s
    assert carried.localize(None) is None and "19.0 s from the scan" in carried.reason

    # An answer whose place the map source does not hold yet stays unused and says where the map
    # is wanted; once the map covers it, it is handed out (carried to the newer scan).
    have_map = {"ok": False}
    waiting = TopicGlobalLocalizer(2.0, odom_at, 15.0, covers=lambda _pose: have_map["ok"])
    waiting.offer(1_000_000_000, Pose2(100.0, 50.0, 0.0), np.eye(3))
    waiting.scan_stamp_ns = 2_000_000_000
    assert waiting.localize(None) is None and waiting.wanted is not None and abs(waiting.wanted.x - 110.0) < 1e-9
    assert waiting.has_new and "waiting for the map" in waiting.reason
    have_map["ok"] = True
    waiting.scan_stamp_ns = 3_000_000_000
    gp = waiting.localize(None)
    assert gp.confident and abs(gp.pose.x - 120.0) < 1e-9 and waiting.wanted is None and not waiting.has_new


def test_odometry_velocity_is_the_body_frame_velocity_around_a_stamp():
    """`OdometryHistory.velocity`: base_link's mean velocity in its own frame over a window centred
    on a scan's stamp (what the global localizer de-skews the scan with); None beyond the odometry."""

    v, w, t0 = 8.0, 0.2, 1_700_000_000_000_000_000  # a circle of 40 m radius at 8 m/s
    hist = OdometryHistory(keep_ns=60 * 10**9)
    for k in range(1000):
        t = k * 0.01
        yaw = 1.0 + w * t
        hist.add(t0 + k * 10_000_000, Pose2(40.0 * math.sin(yaw), -40.0 * math.cos(yaw), yaw))
    vx, vy, wz = hist.velocity(t0 + 5_000_000_000, 0.25)
    # The chord of a 0.25 s arc: forward v * sinc, sideways v * w * dt / 2; the turn rate exactly.
    assert abs(vx - v) < 0.01 and abs(vy - v * w * 0.125) < 0.01 and abs(wz - w) < 1e-6
    assert hist.velocity(t0 + 9_990_000_000 + ODOM_MAX_GAP_NS, 0.25) is None
    assert hist.velocity(t0 - ODOM_MAX_GAP_NS, 0.25) is None


def test_odometry_lookup_interpolates_between_the_bracketing_messages():
    """The nodes' odometry lookup (`OdometryHistory`, newest-first bracket search) equals
    interpolation over the whole history, clamps just before it, extrapolates just after it,
    refuses far stamps and forgets the past on a time jump."""

    t0 = 1_700_000_000_000_000_000
    stamps = [t0 + k * 10_000_000 for k in range(2000)]  # 100 Hz for 20 s, a curving drive
    poses = [Pose2(0.1 * k, 0.002 * k * k / 100, (0.004 * k + 3.0) % (2 * np.pi) - np.pi) for k in range(2000)]
    hist = OdometryHistory(keep_ns=60 * 10**9)
    for s, p in zip(stamps, poses, strict=True):
        hist.add(s, p)
    rel = np.array([s - t0 for s in stamps], dtype=np.float64)
    arr = np.array([p.as_array() for p in poses])
    for q in (t0 + 3_333_333, t0 + 5_000_000_000, t0 + 19_985_000_000, stamps[1234]):
        got = hist.at(q)
        want = interpolate_poses(rel, arr, np.array([float(q - t0)]))[0]
        np.testing.assert_allclose(got.as_array(), want, atol=1e-9)
    assert hist.at(t0 - 1000).as_array().tolist() == poses[0].as_array().tolist()
    assert hist.at(stamps[-1] + 5_000_000) is not None  # extrapolated
    assert hist.due(stamps[-1] + 5_000_000) and not hist.due(stamps[-1])
    assert hist.at(stamps[-1] + ODOM_MAX_GAP_NS + 1) is None
    assert hist.at(t0 - ODOM_MAX_GAP_NS - 1) is None
    hist.add(t0, poses[0])  # older than the newest: a replay restarted
    assert len(hist) == 1 and hist.last_stamp == t0
