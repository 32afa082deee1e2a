"""GlobalLocalizer on a real (small) map store built by the map builder from simulated drives.

The map: lidar sweeps every metre along ~240 m of street of an evaluation world (seed >= 1000,
never used in training), built with `build_map_from_frames`; the query: a radar scan of another
day (other parked cars, other noise) on that street.
"""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from radar_lidar_loc.errors import BadInputError, BadMapError, BadWeightsError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.place_recognition.localizer import SHIPPED_WEIGHTS, GlobalLocalizer, GlobalLocalizerConfig

WORLD = ("riverside", 1003)  # urban is the weak preset (see docs/place_recognition.md)


@dataclass
class _RadarFrame:
    stamp_ns: int
    scan: object


def route_poses(gen, rng_seed: int = 0, radius_m: float = 120.0, spacing_m: float = 1.0) -> list[Pose2]:
    """Poses along the street through a random road pose, in driving order."""
    rng = np.random.default_rng(rng_seed)
    start = gen.random_road_pose(rng)
    poses = gen.road_poses_near(start, radius_m, spacing_m, math.pi / 2)
    fwd = [p for p in poses[1:] if math.cos(math.atan2(p.y - start.y, p.x - start.x) - start.yaw) >= 0]
    back = [p for p in poses[1:] if p not in fwd]
    return back[::-1] + [start] + fwd


def build_small_map(out: Path) -> tuple[object, list[Pose2]]:
    """Map store of one street of WORLD; returns (sample generator, route poses)."""
    from radar_lidar_loc.mapping.build import LidarSweep, MapBuildConfig, build_map_from_frames
    from radar_lidar_loc.sim.samples import SampleGenerator

    gen = SampleGenerator(*WORLD)
    poses = route_poses(gen)
    rng = np.random.default_rng(1)
    boxes = gen.cars(0, t_s=0.0, near=poses[len(poses) // 2])
    # Lidar sweeps every 5 m, as the simulated sessions record them (2 Hz at 10 m/s).
    sweeps = [LidarSweep(int(i * 1e8), gen.lidar_scan(p, cars=boxes, rng=rng), p)
              for i, p in enumerate(poses) if i % 5 == 0]
    radar = [_RadarFrame(int(i * 1e8), gen.radar_scan(poses[i], day=0, cars=boxes, rng=rng))
             for i in range(0, len(poses), 8)]
    build_map_from_frames(sweeps, out, gen.base_to_lidar, gen.lidar_params.mount_height_m, gen.radar_model.mount_height_m,
                          MapBuildConfig(), radar_frames=iter(radar), progress=False)
    return gen, poses


@pytest.fixture(scope="module")
def small_map(tmp_path_factory):
    out = tmp_path_factory.mktemp("pr_map") / "map"
    gen, poses = build_small_map(out)
    return out, gen, poses


@pytest.mark.slow
def test_localizes_a_query_day_radar_scan(small_map, tmp_path):
    from radar_lidar_loc.mapping import MapStore

    src, gen, poses = small_map
    mdir = tmp_path / "map"
    shutil.copytree(src, mdir)
    gl = GlobalLocalizer(MapStore(mdir))
    assert gl.cache_file is not None and gl.cache_file.name == f"descriptors_{gl.model.hash}.npz"
    hits, yaw_err, confident = 0, [], 0
    queries = [poses[i] for i in range(60, len(poses) - 60, 15)]
    for k, truth in enumerate(queries):
        # A query-day pose: 0.8 m off the mapping drive's lane position, turned 20 deg.
        q = truth @ Pose2(0.3, 0.7, math.radians(20.0 if k % 2 else -20.0))
        scan = gen.radar_scan(q, day=1, rng=np.random.default_rng(k))
        res = gl.localize(scan)
        assert res.covariance.shape == (3, 3) and np.all(np.linalg.eigvalsh(res.covariance) > 0)
        if res.confident:
            # Never a confident wrong answer: what the node publishes must be right.
            assert res.pose.distance(q) <= 3.0, res.reason
            confident += 1
        if res.pose.distance(q) <= 3.0:
            hits += 1
            yaw_err.append(abs(math.degrees(math.remainder(res.pose.yaw - q.yaw, 2 * math.pi))))
    # One street is the hardest case (every candidate is a look-alike place along it).
    assert hits >= 0.6 * len(queries), f"{hits}/{len(queries)} within 3 m"
    assert confident >= 2
    assert np.median(yaw_err) < 4.0
    # The second start reads the cached descriptors instead of recomputing them.
    before = gl.cache_file.stat().st_mtime_ns
    gl2 = GlobalLocalizer(MapStore(mdir))
    assert gl2.cache_file == gl.cache_file and gl.cache_file.stat().st_mtime_ns == before
    np.testing.assert_allclose(gl2.index.descriptors, gl.index.descriptors, atol=1e-6)


@pytest.mark.slow
def test_unconfident_when_thresholds_forbid_and_bad_inputs(small_map):
    from radar_lidar_loc.mapping import MapStore

    src, gen, poses = small_map
    strict = GlobalLocalizer(MapStore(src), config=GlobalLocalizerConfig(max_descriptor_distance=1e-6))
    res = strict.localize(gen.radar_scan(poses[100], day=1))
    assert not res.confident and "descriptor distance" in res.reason
    assert res.covariance[0, 0] >= 100.0**2 - 1e-6
    scan = gen.radar_scan(poses[100], day=1)
    scan.intensities[:] = 0.0
    with pytest.raises(BadInputError, match="blank"):
        strict.localize(scan)


@pytest.mark.slow
def test_verification_by_the_tracking_matcher(small_map):
    """With a verifier, the answer is the matched pose (finer than the 2 m keyframes) or a refusal."""
    from radar_lidar_loc.mapping import MapStore
    from radar_lidar_loc.tracking.localizer import Localizer, LocalizerConfig

    src, gen, poses = small_map
    store = MapStore(src)
    plain = GlobalLocalizer(store)
    gl = GlobalLocalizer(store, verifier=Localizer(store, LocalizerConfig(verify_candidates=5)))
    errors, answered = [], 0
    for k, i in enumerate(range(60, len(poses) - 60, 30)):
        q = poses[i] @ Pose2(0.3, 0.7, math.radians(10.0 if k % 2 else -10.0))
        scan = gen.radar_scan(q, day=1, rng=np.random.default_rng(100 + k))
        res = gl.localize(scan)
        base = plain.localize(scan)
        assert [c[0] for c in res.candidates] == [c[0] for c in base.candidates]  # the same descriptor search
        if res.confident:
            answered += 1
            errors.append(res.pose.distance(q))
            assert "verified" in res.reason and np.all(np.linalg.eigvalsh(res.covariance) > 0)
            assert res.covariance[0, 0] < 2.0  # the match's covariance, not the descriptor's 1.5 m floor
        else:
            assert "no confident match" in res.reason and res.covariance[0, 0] >= 100.0**2 - 1e-6
    assert answered >= 2 and max(errors) < 1.0, errors
    # A verifier that cannot pass anything refuses instead of publishing the descriptor's guess.
    strict = GlobalLocalizer(store, verifier=Localizer(store, LocalizerConfig(verify_candidates=5,
                                                                              verify_min_confidence=0.999)))
    res = strict.localize(gen.radar_scan(poses[100], day=1))
    assert not res.confident and "no hypothesis verified" in res.reason
    with pytest.raises(BadInputError, match="mounting"):
        gl.localize(gen.radar_scan(poses[100], day=1), base_to_radar=Pose2(1.0, 0.0, 0.0))


def test_missing_map_and_bad_weights(tmp_path):
    from radar_lidar_loc.mapping import MapStore

    with pytest.raises(BadMapError):
        GlobalLocalizer(MapStore(tmp_path / "nowhere"))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a weights file")

    class _NoMapNeeded:  # weights are checked before the map is read
        def keyframes(self):
            raise AssertionError("map read before the weights were checked")

    with pytest.raises(BadWeightsError, match="corrupt"):
        GlobalLocalizer(_NoMapNeeded(), weights=bad)
    with pytest.raises(BadWeightsError, match="does not exist"):
        GlobalLocalizer(_NoMapNeeded(), weights=tmp_path / "missing.pt")
    assert SHIPPED_WEIGHTS.name == "place_recognition.pt"


# ---------------------------------------------------------------------------------------- the node

NODE = ["-m", "radar_lidar_loc.ros.global_localizer_node", "--ros-args"]


def _env(ros_env: dict, domain: int) -> dict:
    env = dict(ros_env)
    env["ROS_DOMAIN_ID"] = str(domain)  # this helper's range: 130-139
    return env


TRIGGER_CLIENT = """
import sys, rclpy
from std_srvs.srv import Trigger
rclpy.init()
n = rclpy.create_node("test_relocalize_client")
c = n.create_client(Trigger, "/global_localizer/relocalize")
if not c.wait_for_service(timeout_sec=30):
    print("NO SERVICE"); sys.exit(3)
f = c.call_async(Trigger.Request())
rclpy.spin_until_future_complete(n, f, timeout_sec=60)
r = f.result()
print("SUCCESS" if r.success else "FAILURE", r.message, flush=True)
"""


@pytest.mark.slow
def test_node_publishes_pose_near_truth_rejects_bad_scans_and_relocalizes(small_map, tmp_path, ros_env, processes):
    import json
    import subprocess
    import sys

    from conftest import TOOLS

    from radar_lidar_loc.geometry import quaternion_to_yaw

    mdir, gen, poses = small_map
    env = _env(ros_env, 131)
    # A few query-day scans along the street: the node localizes the first and retries on the
    # following ones until a match is confident.
    scans = tmp_path / "scans"
    scans.mkdir()
    truths = {}
    for k, i in enumerate(range(60, 110, 15)):
        truth = poses[i] @ Pose2(0.4, 0.6, math.radians(-15.0))
        scan = gen.radar_scan(truth, day=1, stamp_us=1_700_000_000_000_000 + k * 250_000,
                              rng=np.random.default_rng(7 + k))
        scan.to_oxford_png(scans / f"{k:06d}.png")
        truths[scan.stamp_us * 1000] = truth
    node = processes.python([*NODE, "-p", f"map_dir:={mdir}"], env)
    pose_out = tmp_path / "pose.jsonl"
    diag_out = tmp_path / "diag.jsonl"
    pose_l = processes.python([str(TOOLS / "echo.py"), "/global_localization/pose",
                               "geometry_msgs/msg/PoseWithCovarianceStamped", str(pose_out), "--qos", "latched",
                               "--timeout", "90"], env)
    diag_l = processes.python([str(TOOLS / "echo.py"), "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray",
                               str(diag_out), "--timeout", "120", "--until-contains",
                               '"key": "scans_rejected", "value": "5"'], env)
    pub = processes.python([str(TOOLS / "publish_radar.py"), str(scans), "--bad", "--rate", "2"], env)
    assert pose_l.wait(timeout=120) == 0, node.stdout.read() if node.poll() is not None else "no pose"
    msg = json.loads(pose_out.read_text().splitlines()[0])
    assert msg["header"]["frame_id"] == "map"
    stamp_ns = msg["header"]["stamp"]["sec"] * 10**9 + msg["header"]["stamp"]["nanosec"]
    truth = truths[stamp_ns]
    p, o = msg["pose"]["pose"]["position"], msg["pose"]["pose"]["orientation"]
    assert math.hypot(p["x"] - truth.x, p["y"] - truth.y) <= 3.0
    yaw = quaternion_to_yaw(o["x"], o["y"], o["z"], o["w"])
    assert abs(math.degrees(math.remainder(yaw - truth.yaw, 2 * math.pi))) < 5.0
    cov = np.array(msg["pose"]["covariance"]).reshape(6, 6)
    assert 0 < cov[0, 0] < 25.0 and np.all(np.diag(cov) > 0)
    assert pub.wait(timeout=60) == 0
    # Five of the publisher's six bad messages are malformed (the sixth only has an older stamp,
    # which a one-shot localizer accepts); all are rejected and counted, the node lives on.
    assert diag_l.wait(timeout=120) == 0, "scans_rejected never reached 5"
    assert node.poll() is None
    client = subprocess.run([sys.executable, "-c", TRIGGER_CLIENT], env=env, capture_output=True, text=True,
                            timeout=120)
    assert client.stdout.startswith("SUCCESS"), client.stdout + client.stderr
    assert "pose x=" in client.stdout


def test_node_refuses_to_start_without_map_or_with_bad_weights(tmp_path, ros_env, processes):
    env = _env(ros_env, 132)
    p = processes.python([*NODE, "-p", f"map_dir:={tmp_path / 'no_map'}"], env)
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 1 and "map" in out.lower() and "fatal" in out
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00" * 64)
    p = processes.python([*NODE, "-p", f"map_dir:={tmp_path}", "-p", f"weights:={bad}"], env)
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 1 and "corrupt" in out
    p = processes.python(NODE[:2], env)
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 1 and "map_dir" in out


@pytest.mark.slow
def test_sequence_of_scans_linked_by_odometry(small_map):
    """SequenceLocalizer on the real one-street map: query-day scans every 2 m with odometry; the
    sequence answer is at least as often right as the newest scan's alone, confident answers are at
    the right place, and odometry that contradicts the drive (scans placed the other way) costs accuracy."""
    from radar_lidar_loc.mapping import MapStore
    from radar_lidar_loc.place_recognition.sequence import SequenceConfig, SequenceLocalizer

    src, gen, poses = small_map
    gl = GlobalLocalizer(MapStore(src))
    cfg = SequenceConfig(scans=5, step=2)
    seq, wrong_way = SequenceLocalizer(gl, cfg), SequenceLocalizer(gl, cfg)
    drive = [poses[i] @ Pose2(0.2, 0.5, math.radians(8.0)) for i in range(30, len(poses) - 30, 2)]
    odom_origin = Pose2(-50.0, 20.0, 1.0)  # the odometry frame is not the map frame
    seq_hits = single_hits = reversed_hits = n = confident = 0
    with pytest.raises(BadInputError, match="add more"):
        seq.localize()
    for k, q in enumerate(drive):
        scan = gen.radar_scan(q, day=1, rng=np.random.default_rng(300 + k))
        image = gl.model.radar_image(scan)
        odo = odom_origin @ drive[0].inverse() @ q
        seq.add_image(image, odo)
        # The same scans with each step's motion mirrored: the earlier scans land on the wrong side.
        wrong_way.add_image(image, odom_origin @ Pose2(-(drive[0].inverse() @ q).x, 0.0, 0.0))
        if not seq.ready:
            assert len(seq) == k + 1
            continue
        n += 1
        res = seq.localize()
        assert res.covariance.shape == (3, 3) and len(res.candidates) >= 2
        seq_hits += res.pose.distance(q) <= 3.0
        single_hits += gl.localize_image(image).pose.distance(q) <= 3.0
        reversed_hits += wrong_way.localize().pose.distance(q) <= 3.0
        if res.confident:
            confident += 1
            # Never another place, and the error within 3 sigma of the reported covariance.
            sigma = math.sqrt(np.linalg.eigvalsh(res.covariance[:2, :2]).max())
            assert res.pose.distance(q) <= max(3.0, 3.0 * sigma), (res.reason, sigma)
    assert n >= 20 and len(seq) == cfg.span
    assert seq_hits >= single_hits and seq_hits >= 0.8 * n, (seq_hits, single_hits, n)
    assert reversed_hits < seq_hits, (reversed_hits, seq_hits)
    assert confident >= 1
    with pytest.raises(BadInputError, match="not finite"):
        seq.add_image(image, Pose2(float("nan"), 0.0, 0.0))
    with pytest.raises(BadInputError, match="blank"):
        seq.add_image(np.zeros_like(image), odo)
    with pytest.raises(BadInputError, match="scans >= 2"):
        SequenceConfig(scans=1)


@pytest.mark.slow
def test_node_answers_from_a_sequence_when_odometry_flows(small_map, tmp_path, ros_env, processes):
    """The node pairs scans with /odom from a replayed session bag and, once its sequence is
    full, answers a relocalize request from the sequence (checked by the verifier) near the truth."""
    import subprocess
    import sys

    from radar_lidar_loc.datasets.session import SessionInfo, SessionWriter

    mdir, gen, poses = small_map
    env = _env(ros_env, 133)
    bag = tmp_path / "drive"
    drive = [poses[i] @ Pose2(0.2, 0.5, math.radians(8.0)) for i in range(30, 70, 2)]  # 20 scans, 2 m apart
    t0 = 1_700_000_000_000_000_000
    odom_origin = Pose2(-50.0, 20.0, 1.0)  # the odometry frame is not the map frame
    with SessionWriter(bag, SessionInfo(radar=gen.radar_params, provenance={"source": "test"})) as w:
        for k in range(len(drive) - 1):  # odometry at 20 Hz, from the first scan to the last
            for j in range(5):
                a = drive[k].interpolate(drive[k + 1], j / 5)
                w.write_odom(t0 + (5 * k + j) * 50_000_000, odom_origin @ drive[0].inverse() @ a, (8.0, 0.0, 0.0))
        w.write_odom(t0 + 5 * (len(drive) - 1) * 50_000_000, odom_origin @ drive[0].inverse() @ drive[-1], (8.0, 0.0, 0.0))
        for k, q in enumerate(drive):
            w.write_radar(gen.radar_scan(q, day=1, stamp_us=(t0 + k * 250_000_000) // 1000,
                                         rng=np.random.default_rng(500 + k)))
    node = processes.python([*NODE, "-p", f"map_dir:={mdir}", "-p", "sequence.scans:=5", "-p", "sequence.step:=2"],
                            env)
    player = processes.python(["-m", "radar_lidar_loc.ros.player_node", str(bag), "--rate", "0.5",
                               "--wait-for-subscribers", "90"], env)
    assert player.wait(timeout=180) == 0, player.stdout.read()
    assert node.poll() is None
    client = subprocess.run([sys.executable, "-c", TRIGGER_CLIENT], env=env, capture_output=True, text=True,
                            timeout=120)
    assert client.stdout.startswith("SUCCESS"), client.stdout + client.stderr
    assert "from the sequence of 5 scans: verified" in client.stdout, client.stdout
    x = float(client.stdout.split("pose x=")[1].split()[0])
    y = float(client.stdout.split(" y=")[1].split()[0])
    assert math.hypot(x - drive[-1].x, y - drive[-1].y) <= 3.0, client.stdout
