"""Converters: the real Oxford sample, and fixture folders in Oxford's and MulRan's own layouts;
mounting heights from the lidar's ground (plane fit), ground truth over every sensor's span, and
simulated wheel-like odometry (--odometry-noise)."""

from __future__ import annotations

import contextlib
import csv
import io
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from conftest import OXFORD_DIR

from radar_lidar_loc.cli import main as rll
from radar_lidar_loc.datasets import (
    TOPIC_GT,
    TOPIC_LIDAR,
    TOPIC_ODOM,
    TOPIC_RADAR,
    Session,
    get_converter,
    pointcloud2_to_array,
)
from radar_lidar_loc.datasets.ground import GroundEstimator, GroundFitConfig, fit_ground_plane
from radar_lidar_loc.datasets.odometry_noise import OdometryNoise, simulate_odometry_from_poses
from radar_lidar_loc.datasets.oxford import _lidar_to_radar
from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.mapping import MapStore
from radar_lidar_loc.radar import PolarScan

SAMPLE = OXFORD_DIR


def sample_pngs() -> list[Path]:
    pngs = sorted((SAMPLE / "radar").glob("*.png"))
    if not pngs:
        pytest.fail(f"real Oxford radar sample missing at {SAMPLE}: the tests read it from ../shared")
    return pngs


def sample_sweeps() -> list[int]:
    """Stamps (µs) of the sample's left Velodyne sweeps a conversion must keep: each valid line of
    `velodyne_left.timestamps` whose .bin exists (the one .bin the list lacks stays out)."""
    velo = SAMPLE / "velodyne_left"
    bins = sorted(velo.glob("*.bin"))
    listed = [int(line.split()[0]) for line in (SAMPLE / "velodyne_left.timestamps").read_text().splitlines()
              if line.split() and (len(line.split()) < 2 or int(line.split()[1]))]
    expected = [t for t in listed if (velo / f"{t}.bin").is_file()]
    if len(bins) < 2 or not expected:
        pytest.fail(f"real Oxford lidar missing at {velo}: see {SAMPLE / 'README.md'}")
    assert len(expected) < len(bins)  # the sample has a sweep its list does not name (README)
    return expected


def _rll_out(args: list[str]) -> tuple[int, str]:
    """`rll ARGS` in this process: (exit code, what it printed)."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = rll(args)
    return code, buf.getvalue()


@pytest.fixture(scope="module")
def oxford_session(tmp_path_factory) -> tuple[Path, str]:
    """The real sample converted once by `rll convert oxford SRC --out DIR`, nothing else given:
    (session path, what the command printed)."""
    out = tmp_path_factory.mktemp("oxford") / "oxford_session"
    code, printed = _rll_out(["convert", "oxford", str(SAMPLE), "--out", str(out)])
    assert code == 0
    return out, printed


ODOM_SPEC = "scale=1.05,yaw_bias_deg=0.29,sigma_m=0.02,seed=0"  # the wheel-like odometry


@pytest.fixture(scope="module")
def oxford_odom_session(tmp_path_factory) -> Path:
    """The real sample converted with simulated wheel-like odometry."""
    out = tmp_path_factory.mktemp("oxford_odom") / "session"
    assert rll(["convert", "oxford", str(SAMPLE), "--out", str(out), "--odometry-noise", ODOM_SPEC]) == 0
    return out


def _check_oxford_sample_lidar(session: Session) -> None:
    """The sample's real left Velodyne in the session: one sweep per `sample_sweeps()` stamp,
    each with all of its file's points, finite, in frame `lidar`."""
    velo = SAMPLE / "velodyne_left"
    expected = sample_sweeps()
    assert session.info.lidar["sensors"] == ["velodyne_left"]
    assert session.has(TOPIC_LIDAR) and session.topics[TOPIC_LIDAR] == len(expected)
    stamps = []
    for _, _, msg in session.messages([TOPIC_LIDAR]):
        assert msg.header.frame_id == "lidar"
        t_ns = int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)
        stamps.append(t_ns)
        pts = pointcloud2_to_array(msg)
        raw = np.fromfile(velo / f"{t_ns // 1000}.bin", dtype="<f4").reshape(4, -1)
        assert pts.shape == (raw.shape[1], 4) and raw.shape[1] > 10_000  # every point, ~21k per sweep
        assert np.isfinite(pts).all()
        assert np.array_equal(pts[:, 3], raw[3])  # intensity kept as recorded
        # A rigid transform (extrinsics): each point's distance from the sensor is kept, from wherever
        # the Velodyne sits on the radar's frame.
        p, r = pts[::97, :3].astype(np.float64), raw[:3, ::97].T.astype(np.float64)
        # |p - c|^2 = |r|^2 for the sensor's position c: linear in (c, |c|^2).
        centre = np.linalg.lstsq(np.column_stack([2 * p, -np.ones(len(p))]),
                                 (p**2).sum(1) - (r**2).sum(1), rcond=None)[0][:3]
        assert np.allclose(np.linalg.norm(pts[:, :3] - centre, axis=1), np.linalg.norm(raw[:3].T, axis=1),
                           atol=2e-3)
        assert centre[1] > 0.2, centre  # the left Velodyne sits left of the radar (REP-103 +y)
    assert stamps == [t * 1000 for t in expected]


def test_oxford_real_sample(oxford_session, tmp_path):
    out, _ = oxford_session
    pngs = sample_pngs()
    rows = {int(r["source_radar_timestamp"]): r for r in csv.DictReader(open(SAMPLE / "gt" / "radar_odometry.csv"))}
    with Session(out, require=[TOPIC_RADAR, TOPIC_GT]) as session:
        assert len(session) == len(pngs)
        assert session.info.provenance["source"] == "oxford"
        assert not session.has(TOPIC_ODOM)  # no vo/vo.csv in the sample
        _check_oxford_sample_lidar(session)
        frames = list(session.radar_frames())
        for frame, png in zip(frames, pngs, strict=True):
            scan = PolarScan.from_oxford_png(png)
            assert np.array_equal(frame.scan.to_oxford_array(), scan.to_oxford_array())
            assert frame.stamp_ns == scan.stamp_us * 1000
            assert frame.gt is not None
        gt_stamps, gt_poses = session.ground_truth()
        # Ground truth over the whole span any sensor covers: every lidar sweep has a pose, not
        # only those within the radar scans' 2.75 s (75 of the 257 sweeps before).
        sweeps = sample_sweeps()
        assert gt_stamps[0] <= sweeps[0] * 1000 and gt_stamps[-1] >= sweeps[-1] * 1000
        assert all(f.gt is not None for f in session.lidar_frames())
        # REP-103: the car drives forward (+x in its own frame), 1.5..2.6 m per scan.
        for a, b in zip(frames[:-1], frames[1:], strict=True):
            rel = a.gt.inverse() @ b.gt
            assert 1.5 < rel.x < 2.6 and abs(rel.y) < 0.1
        # The stored chain is (x, -y, -yaw) of the CSV rows, pose by pose.
        by_stamp = dict(zip(gt_stamps.tolist(), gt_poses, strict=True))
        for png in pngs[1:]:
            r = rows[int(png.stem)]
            p0 = Pose2.from_array(by_stamp[int(r["destination_timestamp"]) * 1000])
            p1 = Pose2.from_array(by_stamp[int(r["source_timestamp"]) * 1000])
            rel = p0.inverse() @ p1
            assert rel.x == pytest.approx(float(r["x"]), abs=1e-9)
            assert rel.y == pytest.approx(-float(r["y"]), abs=1e-9)
            assert rel.yaw == pytest.approx(-float(r["yaw"]), abs=1e-9)
    # existing output: refused without --force, and left as it was
    before = (out / "session.yaml").read_text()
    assert rll(["convert", "oxford", str(SAMPLE), "--out", str(out)]) == 2
    assert (out / "session.yaml").read_text() == before
    assert rll(["convert", "oxford", str(tmp_path / "missing"), "--out", str(tmp_path / "o2")]) == 2
    assert not (tmp_path / "o2").exists()


def test_oxford_real_sample_mount_heights_are_plausible(oxford_session):
    """The heights `rll convert oxford` estimates from the sample's own ground returns.

    Why these bounds: the Oxford RobotCar is a Nissan LEAF (about 1.55 m tall) with both
    Velodynes on its roof, so a Velodyne's optical centre is 1.4-2.2 m above the road; the radar
    sits on a mount on the roof: 1.5-2.6 m. The two heights must differ by the vertical offset
    between them in the SDK's extrinsics (a few cm of slack: the ground's tilt across their 0.46 m
    lateral offset). Ground fills a large part of an HDL-32E's returns 4-30 m away on a street
    (>= 20 %), a road is flat to a few cm (rms < 0.1 m), the roof does not move more than the
    suspension lets it (spread over the sweeps < 0.1 m) and a road's camber and grade are a few
    degrees (< 6 deg). Independently of the fit, the road straight ahead (|y| < 1.5 m, 5-12 m
    ahead) is the most common height there, and it lies at -mount_z_m (within 0.15 m)."""
    out, printed = oxford_session
    info = yaml.safe_load((out / "session.yaml").read_text())
    lidar = info["lidar"]
    rec = lidar["mount_heights"]
    velodyne, radar = rec["sensors_m"]["velodyne_left"], rec["sensors_m"]["radar"]
    assert rec["how"] == {"velodyne_left": "estimated from the lidar's ground returns",
                          "radar": "estimated from the lidar's ground returns"}
    assert rec["points_frame_origin"] == "radar"
    assert 1.4 <= velodyne <= 2.2 and 1.5 <= radar <= 2.6, rec
    # the points are in the radar frame: the lidar frame's origin height is the radar's
    assert lidar["mount_z_m"] == pytest.approx(radar, abs=1e-3)
    assert lidar["radar_mount_z_m"] == pytest.approx(radar, abs=1e-3)
    velodyne_in_radar = _lidar_to_radar(SAMPLE / "extrinsics", "velodyne_left")[:3, 3]
    assert radar - velodyne == pytest.approx(-velodyne_in_radar[2], abs=0.05)
    fit = rec["ground_fit"]
    assert fit["sweeps_used"] >= 50 and fit["sweeps_offered"] == len(sample_sweeps())
    assert fit["inlier_fraction"] >= 0.2 and fit["rms_residual_m"] < 0.1 and fit["height_spread_m"] < 0.1
    assert math.hypot(fit["ground_roll_deg"], fit["ground_pitch_deg"]) < 6.0
    assert np.linalg.norm(lidar["ground_normal"]) == pytest.approx(1.0, abs=1e-4)
    # printed for the user: the heights and how they were found
    assert f"radar {radar:.3f} m" in printed and "ground plane fit" in printed and "rms residual" in printed
    with Session(out) as session:
        z = []
        for k, frame in enumerate(session.lidar_frames()):
            if k % 10 == 0:
                p = frame.points
                z.append(p[(p[:, 0] > 5) & (p[:, 0] < 12) & (np.abs(p[:, 1]) < 1.5), 2])
    hist, edges = np.histogram(np.concatenate(z), bins=np.arange(-4.0, 2.0, 0.05))
    assert edges[np.argmax(hist)] + 0.025 == pytest.approx(-lidar["mount_z_m"], abs=0.15)


def test_oxford_real_sample_builds_a_map_with_no_config(oxford_session, tmp_path):
    """`rll convert oxford` then `rll build-map`, nothing hand-written: every lidar sweep of the
    sample is mapped (each has a ground-truth pose), at the heights session.yaml states."""
    out, _ = oxford_session
    info = yaml.safe_load((out / "session.yaml").read_text())
    code, printed = _rll_out(["build-map", str(out), "--out", str(tmp_path / "map"), "--no-progress"])
    assert code == 0, printed
    report = yaml.safe_load((tmp_path / "map" / "build_report.yaml").read_text())
    assert report["frames"] == len(sample_sweeps()) and report["frames_without_pose"] == 0
    assert report["distance_m"] > 40.0  # the README: about 48 m of driving
    store = MapStore(tmp_path / "map")
    band = store.meta["height_band"]
    assert band["radar_height_m"] == info["lidar"]["radar_mount_z_m"]
    assert band["lidar_height_m"] == info["lidar"]["mount_z_m"]
    assert band["ground_normal"] == pytest.approx(info["lidar"]["ground_normal"])
    assert report["keyframes"] >= 20  # one every 2 m


def test_oxford_real_sample_simulated_odometry(oxford_odom_session):
    """--odometry-noise on the real ground truth: /odom as the session contract defines it, said to
    be simulated, whose steps show the spec's scale, per-scan yaw bias and noise."""
    noise = OdometryNoise.parse(ODOM_SPEC)
    info = yaml.safe_load((oxford_odom_session / "session.yaml").read_text())
    odom_info = info["provenance"]["odometry"]
    assert odom_info["simulated"] is True and odom_info["source"] == "simulated"
    assert odom_info["parameters"] == {"scale": 1.05, "yaw_bias_deg": 0.29, "sigma_m": 0.02, "sigma_yaw_deg": 0.0,
                                       "seed": 0}
    with Session(oxford_odom_session, require=[TOPIC_ODOM, TOPIC_GT]) as session:
        gt_t, gt_p = session.ground_truth()
        od_t, od_p, od_tw = session.odometry()
        pose_cov, _ = session.odometry_covariances()
        for _, _, msg in session.messages([TOPIC_ODOM]):
            assert msg.header.frame_id == "odom" and msg.child_frame_id == "base_link"
        radar = list(session.radar_frames())
    assert np.array_equal(od_t, gt_t) and len(od_t) > 40  # one sample per ground-truth pose
    assert np.allclose(od_p[0], 0.0)  # odom starts at the identity
    assert all(f.odom is not None for f in radar)
    period_ns = 1e9 / 4.0  # the radar's rotation period: the unit of the bias and the noise
    f = np.diff(gt_t) / period_ns
    gt_steps = np.array([(Pose2.from_array(a).inverse() @ Pose2.from_array(b)).as_array()
                         for a, b in zip(gt_p[:-1], gt_p[1:], strict=True)])
    od_steps = np.array([(Pose2.from_array(a).inverse() @ Pose2.from_array(b)).as_array()
                         for a, b in zip(od_p[:-1], od_p[1:], strict=True)])
    # Yaw: exactly the bias per scan period (no heading noise in this spec).
    assert np.allclose(od_steps[:, 2] - gt_steps[:, 2], math.radians(0.29) * f, atol=1e-7)
    # Scale: least squares of odometry on ground-truth translation; noise: the rest, per scan.
    g, o = gt_steps[:, :2].ravel(), od_steps[:, :2].ravel()
    n = len(g)
    scale = float(g @ o / (g @ g))
    assert scale == pytest.approx(1.05, abs=4 * 0.02 / math.sqrt(g @ g))  # 4 standard errors
    resid = ((od_steps[:, :2] - 1.05 * gt_steps[:, :2]) / np.sqrt(f)[:, None]).ravel()
    assert abs(resid.mean()) < 4 * 0.02 / math.sqrt(n)
    assert resid.std() == pytest.approx(0.02, abs=4 * 0.02 / math.sqrt(2 * n))
    # Twist = the step over its time; covariance filled, growing with the drift.
    dt = np.diff(od_t) * 1e-9
    assert np.allclose(od_tw[1:, 0], od_steps[:, 0] / dt, rtol=1e-6, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(pose_cov) > 0)
    assert np.all(np.diff(pose_cov[:, 2, 2]) > 0) and np.all(np.diff(pose_cov[:, 0, 0] + pose_cov[:, 1, 1]) > 0)
    # Reproducible: the same spec gives the same odometry.
    again = simulate_odometry_from_poses(gt_t, gt_p, noise, 0.25)
    assert np.allclose(again.poses, od_p, atol=1e-9)


def test_simulated_odometry_statistics_over_a_long_drive():
    """The error model on 4000 steps of a weaving drive, with heading noise too: the statistics
    match the spec tightly, the bias and the noise scale with the step's length in scan periods,
    and the yaw variance the covariance reports is what the spec's budget adds up to."""
    rng = np.random.default_rng(5)
    n = 4001
    dt_ns = rng.choice([125_000_000, 250_000_000, 500_000_000], n - 1)  # steps of 0.5, 1 and 2 scan periods
    stamps = 10**18 + np.concatenate([[0], np.cumsum(dt_ns)])
    poses = [Pose2()]
    for k in range(n - 1):
        f = dt_ns[k] / 250e6
        poses.append(poses[-1] @ Pose2(2.0 * f, 0.05 * f * math.sin(k / 30), 0.02 * f * math.sin(k / 50)))
    gt = np.array([p.as_array() for p in poses])
    noise = OdometryNoise(scale=0.97, yaw_bias_deg=-0.2, sigma_m=0.03, sigma_yaw_deg=0.1, seed=11)
    sim = simulate_odometry_from_poses(stamps, gt, noise, 0.25)
    f = dt_ns / 250e6
    steps = lambda p: np.array([(Pose2.from_array(a).inverse() @ Pose2.from_array(b)).as_array()  # noqa: E731
                                for a, b in zip(p[:-1], p[1:], strict=True)])
    g, o = steps(gt), steps(sim.poses)
    dyaw = np.angle(np.exp(1j * (o[:, 2] - g[:, 2])))
    yaw_resid = (dyaw - math.radians(-0.2) * f) / np.sqrt(f)
    assert abs(yaw_resid.mean()) < 4 * math.radians(0.1) / math.sqrt(n)
    assert yaw_resid.std() == pytest.approx(math.radians(0.1), rel=0.05)
    t_resid = ((o[:, :2] - 0.97 * g[:, :2]) / np.sqrt(f)[:, None]).ravel()
    assert t_resid.std() == pytest.approx(0.03, rel=0.04) and abs(t_resid.mean()) < 0.002
    expected_yaw_var = np.cumsum(math.radians(0.1) ** 2 * f + (math.radians(0.2) * f) ** 2 + 1e-8) + 1e-8
    assert np.allclose(sim.pose_covs[1:, 2, 2], expected_yaw_var, rtol=1e-9)
    other = simulate_odometry_from_poses(stamps, gt, OdometryNoise(0.97, -0.2, 0.03, 0.1, seed=12), 0.25)
    assert not np.allclose(other.poses, sim.poses)
    with pytest.raises(BadInputError, match="strictly increasing"):
        simulate_odometry_from_poses(stamps[::-1], gt, noise, 0.25)


@pytest.mark.parametrize("spec, message", [
    ("scale=1.05,wheel_base=2.7", "key 'wheel_base' is unknown: use scale, yaw_bias_deg, sigma_m, sigma_yaw_deg, seed"),
    ("scale=1.05x", "scale='1.05x' is not a number"),
    ("sigma_m=", "part 'sigma_m=' is not key=value"),
    ("scale", "part 'scale' is not key=value"),
    ("scale=1.05,scale=1.1", "key 'scale' is given twice"),
    ("", "is empty"),
    ("seed=1.5", "seed='1.5' is not a non-negative integer"),
    ("seed=-1", "seed must be a non-negative integer"),
    ("sigma_m=-0.02", "must be >= 0"),
    ("scale=105", "scale must be in [0.5, 2]"),
    ("yaw_bias_deg=nan", "yaw_bias_deg must be a finite number"),
])
def test_bad_odometry_noise_specs_are_refused(spec, message, tmp_path, capsys):
    out = tmp_path / "session"
    assert rll(["convert", "oxford", str(SAMPLE), "--out", str(out), "--odometry-noise", spec]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "--odometry-noise" in err[0] and message in err[0], err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_bad_mount_heights_are_refused(tmp_path, capsys):
    for value in ("-1.9", "nan", "25"):
        assert rll(["convert", "oxford", str(SAMPLE), "--out", str(tmp_path / "s"), "--radar-height-m", value]) == 2
        assert "--radar-height-m must be a height above the ground in metres" in capsys.readouterr().err
    seq = tmp_path / "radar_only"
    (seq / "radar").mkdir(parents=True)
    (seq / "radar" / sample_pngs()[0].name).symlink_to(sample_pngs()[0])
    assert rll(["convert", "oxford", str(seq), "--out", str(tmp_path / "s"), "--lidar-height-m", "1.6"]) == 2
    assert "no Velodyne sweeps" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def _ground_sweep(rng: np.random.Generator, height: float, normal: np.ndarray, n_ground: int = 2500,
                  n_clutter: int = 2500) -> tuple[np.ndarray, np.ndarray]:
    """A synthetic sweep, REP-103 lidar frame: (points (N, 3), is_ground (N,)). A ground plane
    `normal . p + height = 0` seen 2-40 m away with 1.5 cm noise, and outliers a street has: walls
    on both sides, a canopy above the sensor, a loading platform 0.8 m above the road (a weaker
    horizontal plane), scattered clutter, and the ego vehicle's own roof 0.25 m below the sensor
    within 1.5 m, with more points than the ground (a near-horizontal plane below the sensor)."""
    r = np.sqrt(rng.uniform(2.0 ** 2, 40.0 ** 2, n_ground))
    a = rng.uniform(0, 2 * np.pi, n_ground)
    x, y = r * np.cos(a), r * np.sin(a)
    z = -(height + normal[0] * x + normal[1] * y) / normal[2] + rng.normal(0, 0.015, n_ground)
    k = n_clutter // 5
    wall_x = rng.uniform(-30, 30, 2 * k)
    walls = np.c_[wall_x, np.repeat([9.0, -7.0], k), rng.uniform(-height, 4.0, 2 * k)]
    canopy = np.c_[rng.uniform(4, 15, k), rng.uniform(-5, 5, k), np.full(k, 1.2)]
    platform = np.c_[rng.uniform(10, 16, k), rng.uniform(3, 8, k), np.full(k, 0.8 - height)]
    clutter = rng.uniform([-30, -30, -height], [30, 30, 3.0], (k, 3))
    n_roof = int(1.2 * n_ground)
    roof = np.c_[rng.uniform(-1.2, 1.2, n_roof), rng.uniform(-0.8, 0.8, n_roof), np.full(n_roof, -0.25)]
    points = np.concatenate([np.c_[x, y, z], walls, canopy, platform, clutter, roof])
    return points, np.arange(len(points)) < n_ground


def test_ground_plane_fit_on_synthetic_points():
    """Known height and tilt, with more outliers than ground points (a denser ego roof and a
    weaker platform plane as traps): RANSAC + refit recovers the ground; a sweep without ground is
    counted, and a drive with no ground at all is refused with what to do."""
    rng = np.random.default_rng(3)
    height = 1.73
    tilt = np.radians([2.0, -1.0])  # the ground rises 2 deg to the left and falls 1 deg ahead
    normal = np.array([-math.sin(tilt[1]), -math.sin(tilt[0]), 1.0])
    normal /= np.linalg.norm(normal)
    # Why the range cut: with every point, the ego vehicle's roof is the largest plane below the sensor.
    pts, _ = _ground_sweep(rng, height, normal)
    trap = fit_ground_plane(pts, GroundFitConfig(min_range_m=0.0))
    assert trap is not None and trap.height(np.zeros(3)) == pytest.approx(0.25, abs=0.03)
    config = GroundFitConfig(max_sweeps=16)
    est = GroundEstimator(31, config)  # every other sweep is fitted
    share = []
    for k in range(30):
        # the body rolls and bounces a little on its suspension (1 cm)
        pts, is_ground = _ground_sweep(rng, height + rng.normal(0, 0.01), normal)
        est.add(pts)
        r = np.hypot(pts[:, 0], pts[:, 1])
        near = (r >= config.min_range_m) & (r <= config.max_range_m)
        if k % 2 == 0:
            share.append(is_ground[near].mean())
    walls_only = rng.uniform([-30, -30, -2], [30, 30, 3], (3000, 3))
    walls_only[:, 1] = np.where(walls_only[:, 1] > 0, 9.0, -7.0)
    est.add(walls_only)  # the 31st sweep, fitted: no ground in view
    ground = est.finish()
    assert ground.height(np.zeros(3)) == pytest.approx(height, abs=0.01)
    assert math.degrees(math.acos(min(1.0, float(ground.plane.normal @ normal)))) < 0.2
    assert ground.tilt_deg[0] == pytest.approx(2.0, abs=0.2) and ground.tilt_deg[1] == pytest.approx(-1.0, abs=0.2)
    p = np.array([0.3, 0.5, 0.4])  # any point of the frame, e.g. a radar beside the lidar
    assert ground.height(p) == pytest.approx(height + float(normal @ p), abs=0.01)
    rec = ground.record()
    assert rec["sweeps_used"] == 15 and rec["sweeps_without_ground"] == 1 and rec["sweeps_offered"] == 31
    assert rec["rms_residual_m"] < 0.03  # the ground's 1.5 cm noise and 1 cm bounce
    # the inliers are the ground points (clutter within 8 cm of the plane adds a little)
    assert rec["inlier_fraction"] == pytest.approx(float(np.mean(share)) * 15 / 16, abs=0.03)
    empty = GroundEstimator(3)
    for _ in range(3):
        empty.add(walls_only)
    with pytest.raises(BadInputError, match="no ground found.*--lidar-height-m"):
        empty.finish()
    assert fit_ground_plane(walls_only) is None


def _write_oxford_fixture(root: Path, with_extrinsics: bool = True) -> dict:
    """3 real scans (symlinked), radar odometry and VO rows, a left Velodyne with 2 sweeps."""
    pngs = sample_pngs()[:3]
    (root / "radar").mkdir(parents=True)
    for p in pngs:
        (root / "radar" / p.name).symlink_to(p)
    stamps = [int(p.stem) for p in pngs]
    (root / "radar.timestamps").write_text("".join(f"{t} 1\n" for t in stamps))
    header = ("source_timestamp,destination_timestamp,x,y,z,roll,pitch,yaw,"
              "source_radar_timestamp,destination_radar_timestamp\n")
    (root / "gt").mkdir()
    lines = [header]
    prev = stamps[0] - 250_000
    for t in stamps:
        lines.append(f"{t + 125_000},{prev + 125_000},2.0,0.1,0,0,0,0.05,{t},{prev}\n")
        prev = t
    (root / "gt" / "radar_odometry.csv").write_text("".join(lines))
    (root / "vo").mkdir()
    vo = ["source_timestamp,destination_timestamp,x,y,z,roll,pitch,yaw\n"]
    prev = stamps[0] - 500_000
    for _ in range(6):
        t = prev + 200_000
        vo.append(f"{t},{prev},1.6,0,0,0,0,-0.02\n")
        prev = t
    (root / "vo" / "vo.csv").write_text("".join(vo))
    velo = root / "velodyne_left"
    velo.mkdir()
    rng = np.random.default_rng(1)
    sweeps = []
    for k in range(2):
        pts = rng.normal(size=(4, 100 + k)).astype("<f4")  # planar: x..., y..., z..., i...
        t = stamps[0] + 50_000 * k
        pts.tofile(velo / f"{t}.bin")
        sweeps.append((t, pts))
    (root / "velodyne_left.timestamps").write_text("".join(f"{t} 1\n" for t, _ in sweeps))
    if with_extrinsics:
        (root / "extrinsics").mkdir()
        (root / "extrinsics" / "radar.txt").write_text("0 0 0 0 0 0\n")
        (root / "extrinsics" / "velodyne_left.txt").write_text("0.5 0.3 -0.2 0 0 0.1\n")
    return {"stamps": stamps, "sweeps": sweeps}


def test_oxford_fixture_lidar_vo_and_extrinsics(tmp_path):
    fx = _write_oxford_fixture(tmp_path / "seq")
    out = tmp_path / "session"
    # the fixture's sweeps are random points (no ground to fit): the Velodyne's height is given
    summary = get_converter("oxford")(tmp_path / "seq", out, storage="sqlite3", progress=False, lidar_height_m=1.8)
    assert summary["covered_by_ground_truth"] == {"radar": [3, 3], "velodyne_left": [2, 2]}
    with Session(out, require=[TOPIC_RADAR, TOPIC_LIDAR, TOPIC_GT, TOPIC_ODOM]) as session:
        assert len(session) == 3
        frames = list(session.lidar_frames())
        assert [f.stamp_ns for f in frames] == [t * 1000 for t, _ in fx["sweeps"]]
        for frame, (_, planar) in zip(frames, fx["sweeps"], strict=True):
            x, y, z, i = planar.astype(np.float64)
            # Oxford sensor frame (y right, z down), lidar at (0.5, 0.3, -0.2) yawed 0.1 rad clockwise
            ox = 0.5 + math.cos(0.1) * x - math.sin(0.1) * y
            oy = 0.3 + math.sin(0.1) * x + math.cos(0.1) * y
            oz = -0.2 + z
            expect = np.stack([ox, -oy, -oz, i], axis=1)  # REP-103 radar frame
            assert np.allclose(frame.points, expect, atol=1e-5)
        radar = list(session.radar_frames())
        rel = radar[0].gt.inverse() @ radar[1].gt
        assert rel.x == pytest.approx(2.0, abs=0.05) and rel.y < 0 and rel.yaw == pytest.approx(-0.05, abs=1e-3)
        ts, poses, twists = session.odometry()
        assert len(ts) >= 4
        assert np.allclose(twists[1:, 0], 1.6 / 0.2) and np.allclose(twists[1:, 2], 0.02 / 0.2)
        assert radar[1].odom is not None


@pytest.mark.parametrize("flags, velodyne, radar, how", [
    # the fixture's Velodyne sits 0.2 m above the radar (extrinsics z -0.2, Oxford z down)
    (["--lidar-height-m", "1.8"], 1.8, 1.6, ("given", "given height of velodyne_left + vertical offset")),
    (["--radar-height-m", "2.0"], 2.2, 2.0, ("given height of radar + vertical offset", "given")),
    (["--lidar-height-m", "1.7", "--radar-height-m", "2.1"], 1.7, 2.1, ("given", "given")),
])
def test_oxford_given_heights(flags, velodyne, radar, how, tmp_path):
    """Given heights win; the other sensor follows from the extrinsics; nothing is estimated."""
    _write_oxford_fixture(tmp_path / "seq")
    out = tmp_path / "session"
    code, printed = _rll_out(["convert", "oxford", str(tmp_path / "seq"), "--out", str(out), *flags])
    assert code == 0
    lidar = yaml.safe_load((out / "session.yaml").read_text())["lidar"]
    rec = lidar["mount_heights"]
    assert rec["sensors_m"] == {"velodyne_left": pytest.approx(velodyne), "radar": pytest.approx(radar)}
    assert rec["how"]["velodyne_left"].startswith(how[0]) and rec["how"]["radar"].startswith(how[1])
    assert lidar["mount_z_m"] == pytest.approx(radar) and lidar["radar_mount_z_m"] == pytest.approx(radar)
    assert "ground_fit" not in rec and "ground_normal" not in lidar  # level: build-map uses z
    assert f"radar {radar:.3f} m" in printed


def test_oxford_bad_inputs(tmp_path):
    _write_oxford_fixture(tmp_path / "seq", with_extrinsics=False)
    with pytest.raises(BadInputError, match="extrinsics"):
        get_converter("oxford")(tmp_path / "seq", tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()
    (tmp_path / "noradar").mkdir()
    with pytest.raises(BadInputError, match="no radar/ folder"):
        get_converter("oxford")(tmp_path / "noradar", tmp_path / "out", progress=False)
    (tmp_path / "seq" / "gt" / "radar_odometry.csv").write_text("a,b\n1,2\n")
    (tmp_path / "seq" / "extrinsics").mkdir()
    (tmp_path / "seq" / "extrinsics" / "radar.txt").write_text("0 0 0 0 0 0\n")
    (tmp_path / "seq" / "extrinsics" / "velodyne_left.txt").write_text("0 0 0 0 0\n")
    with pytest.raises(BadInputError, match="lacks column"):
        get_converter("oxford")(tmp_path / "seq", tmp_path / "out", progress=False)
    with pytest.raises(BadInputError, match="unknown"):
        get_converter("kitti")


def test_oxford_ins_ground_truth(tmp_path):
    seq = tmp_path / "seq"
    pngs = sample_pngs()[:2]
    (seq / "radar").mkdir(parents=True)
    for p in pngs:
        (seq / "radar" / p.name).symlink_to(p)
    (seq / "gps").mkdir()
    t0 = int(pngs[0].stem) - 500_000
    rows = ["timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,"
            "velocity_north,velocity_east,velocity_down,roll,pitch,yaw\n"]
    for k in range(20):  # heading east (INS yaw pi/2) at 10 m/s
        rows.append(f"{t0 + k * 100_000},INS_SOLUTION_GOOD,51.7,-1.2,100,5735000.0,{620000.0 + k},0,30U,"
                    f"0,10,0,0,0,{math.pi / 2}\n")
    (seq / "gps" / "ins.csv").write_text("".join(rows))
    out = tmp_path / "s"
    get_converter("oxford")(seq, out, progress=False)
    with Session(out) as session:
        frame = session[0]
        assert frame.gt.yaw == pytest.approx(0.0, abs=1e-9)  # east = +x of the ENU map
        assert frame.gt.x == pytest.approx((frame.stamp_ns / 1000 - t0) * 1e-5, abs=1e-6)
        assert frame.gt.y == pytest.approx(0.0)


MULRAN_OUSTER_H = 1.82  # the fixture's Ouster above its ground (m)


def _write_mulran_fixture(root: Path) -> dict:
    rng = np.random.default_rng(2)
    polar = root / "sensor_data" / "radar" / "polar"
    polar.mkdir(parents=True)
    ouster = root / "sensor_data" / "Ouster"
    ouster.mkdir(parents=True)
    t0 = 1_566_535_000_000_000_000
    radar, lidar = [], []
    for k in range(3):
        img = np.zeros((3360, 400), dtype=np.uint8)  # range rows x azimuth columns
        img[rng.integers(0, 3360, 2000), rng.integers(0, 400, 2000)] = rng.integers(1, 256, 2000)
        t = t0 + k * 250_000_000
        cv2.imwrite(str(polar / f"{t}.png"), img)
        radar.append((t, img))
    # MulRan's Oxford-layout variant of the same product
    var = PolarScan.from_mulran(radar[0][1], (t0 + 750_000_000) // 1000).to_oxford_array()
    cv2.imwrite(str(polar / f"{t0 + 750_000_000}.png"), var)
    radar.append((t0 + 750_000_000, radar[0][1]))
    cv2.imwrite(str(polar / f"{t0 + 5_000_000_000}.png"), radar[0][1])  # not listed in data_stamp.csv
    level = np.array([0.0, 0.0, 1.0])
    for k in range(4):
        xyz, _ = _ground_sweep(rng, MULRAN_OUSTER_H, level, n_ground=1500, n_clutter=500)
        pts = np.c_[xyz, rng.uniform(0, 1, len(xyz))].astype("<f4")
        t = t0 + k * 100_000_000
        pts.tofile(ouster / f"{t}.bin")
        lidar.append((t, pts))
    poses = []
    lines = []
    for k in range(12):
        t = t0 - 100_000_000 + k * 100_000_000
        yaw = 0.3 + 0.01 * k
        c, s = math.cos(yaw), math.sin(yaw)
        x, y = 353_000.0 + 1.0 * k, 4_026_000.0 + 0.5 * k
        lines.append(",".join(str(v) for v in (t, c, -s, 0, x, s, c, 0, y, 0, 0, 1, 20.0)) + "\n")
        poses.append((t, x, y, yaw))
    (root / "global_pose.csv").write_text("".join(lines))
    stamps = [(t, "radar") for t, _ in radar] + [(t, "ouster") for t, _ in lidar] + [(t0, "gps")]
    (root / "sensor_data" / "data_stamp.csv").write_text("".join(f"{t},{n}\n" for t, n in sorted(stamps)))
    return {"radar": radar, "lidar": lidar, "poses": poses}


def test_mulran_fixture(tmp_path):
    fx = _write_mulran_fixture(tmp_path / "KAIST01")
    out = tmp_path / "session"
    assert rll(["convert", "mulran", str(tmp_path / "KAIST01"), "--out", str(out),
                "--base-to-lidar", "1.7,0,3.14159"]) == 0
    with Session(out, require=[TOPIC_RADAR, TOPIC_LIDAR, TOPIC_GT]) as session:
        assert session.info.radar.range_bins == 3360
        assert session.info.radar.range_resolution_m == pytest.approx(0.0595238)
        assert session.info.base_to_lidar == Pose2(1.7, 0.0, 3.14159)
        x0, y0 = session.info.provenance["map_origin"]
        assert (x0, y0) == (353_000.0, 4_026_000.0)
        frames = list(session.radar_frames())
        assert len(frames) == len(fx["radar"])  # the file missing from data_stamp.csv is left out
        for frame, (t, img) in zip(frames, fx["radar"], strict=True):
            assert frame.stamp_ns == t
            assert frame.scan.shape == (400, 3360)
            assert np.array_equal(np.rint(frame.scan.intensities * 255).astype(np.uint8), img.T)
            k = (t - fx["poses"][0][0]) / 100_000_000
            assert frame.gt.x == pytest.approx(1.0 * k, abs=1e-6) and frame.gt.y == pytest.approx(0.5 * k, abs=1e-6)
            assert frame.gt.yaw == pytest.approx(0.3 + 0.01 * k, abs=1e-9)
        lidar = list(session.lidar_frames())
        assert [f.stamp_ns for f in lidar] == [t for t, _ in fx["lidar"]]
        for frame, (_, pts) in zip(lidar, fx["lidar"], strict=True):
            assert np.array_equal(frame.points, pts)
            assert frame.gt is not None
        # the Ouster's height from its ground; the radar's vertical offset is unknown: said so
        rec = session.info.lidar["mount_heights"]
        assert session.info.lidar["mount_z_m"] == pytest.approx(MULRAN_OUSTER_H, abs=0.02)
        assert rec["how"]["ouster"] == "estimated from the lidar's ground returns"
        assert rec["how"]["radar"].startswith("assumed at the lidar's height")
        assert session.info.lidar["radar_mount_z_m"] == session.info.lidar["mount_z_m"]
        assert not session.has(TOPIC_ODOM)


def test_mulran_tilted_ground_heights_map_and_odometry(tmp_path):
    """A MulRan folder whose Ouster is rolled 4 deg against the road, beside a wall: the converter
    finds the height and the tilt, and `rll build-map` (no config) maps the wall and not the
    ground, which a level-frame height (z + mount_z_m) would lift into the band beyond ~3 m to
    the side. With --radar-height-m and --odometry-noise: the radar as given, /odom simulated."""
    seq = tmp_path / "DCC01"
    ouster = seq / "sensor_data" / "Ouster"
    ouster.mkdir(parents=True)
    rng = np.random.default_rng(4)
    height, roll = 1.9, math.radians(4.0)
    normal = np.array([0.0, -math.sin(roll), math.cos(roll)])
    t0 = 1_566_000_000_000_000_000
    for k in range(6):  # the car stands still: the lidar frame is the map frame
        ground, _ = _ground_sweep(rng, height, normal, n_ground=6000, n_clutter=0)
        wy = rng.uniform(-10, 10, 1500)  # a wall across the road 12 m ahead, 0.5..2.5 m high
        wz = rng.uniform(0.5, 2.5, 1500) - height - normal[1] * wy / normal[2]
        pts = np.concatenate([ground, np.c_[np.full(1500, 12.0), wy, wz]])
        np.c_[pts, np.ones(len(pts))].astype("<f4").tofile(ouster / f"{t0 + k * 100_000_000}.bin")
    (seq / "global_pose.csv").write_text("".join(
        f"{t0 + k * 250_000_000},1,0,0,100.0,0,1,0,200.0,0,0,1,5.0\n" for k in range(-1, 5)))
    out = tmp_path / "session"
    code, printed = _rll_out(["convert", "mulran", str(seq), "--out", str(out)])
    assert code == 0 and "ground plane fit" in printed
    lidar = yaml.safe_load((out / "session.yaml").read_text())["lidar"]
    assert lidar["mount_z_m"] == pytest.approx(height, abs=0.02)
    assert np.degrees(np.arccos(np.clip(np.dot(lidar["ground_normal"], normal), -1, 1))) < 0.3
    assert lidar["mount_heights"]["ground_fit"]["ground_roll_deg"] == pytest.approx(4.0, abs=0.3)

    def occupied(session: Path, name: str) -> np.ndarray:
        code, _ = _rll_out(["build-map", str(session), "--out", str(tmp_path / name), "--no-progress"])
        assert code == 0
        g = MapStore(tmp_path / name).occupancy_grid_window(0.0, 0.0, 80.0, 0.25)
        rows, cols = np.nonzero(g.data > 0)
        return np.c_[g.origin_x + (cols + 0.5) * 0.25, g.origin_y + (rows + 0.5) * 0.25]

    cells = occupied(out, "map")
    assert len(cells) > 40 and np.all(np.abs(cells[:, 0] - 12.0) < 0.5)  # the wall, only
    level = tmp_path / "level"  # the same session with session.yaml's ground_normal taken away
    shutil.copytree(out, level)
    info = yaml.safe_load((level / "session.yaml").read_text())
    del info["lidar"]["ground_normal"]
    (level / "session.yaml").write_text(yaml.safe_dump(info))
    cells_level = occupied(level, "map_level")
    assert (np.abs(cells_level[:, 0] - 12.0) >= 0.5).sum() > 10 * len(cells)  # ground to the left

    out2 = tmp_path / "session2"
    assert rll(["convert", "mulran", str(seq), "--out", str(out2), "--radar-height-m", "2.05",
                "--odometry-noise", "scale=1.02,seed=3"]) == 0
    with Session(out2, require=[TOPIC_ODOM]) as session:
        rec = session.info.lidar["mount_heights"]
        assert rec["how"] == {"ouster": "estimated from the lidar's ground returns", "radar": "given"}
        assert session.info.lidar["radar_mount_z_m"] == 2.05
        assert session.info.provenance["odometry"]["parameters"]["scale"] == 1.02
        assert session.topics[TOPIC_ODOM] == 6


def test_mulran_bad_inputs(tmp_path):
    seq = tmp_path / "seq"
    (seq / "sensor_data" / "radar" / "polar").mkdir(parents=True)
    with pytest.raises(BadInputError, match="no radar"):
        get_converter("mulran")(seq, tmp_path / "o", progress=False)
    cv2.imwrite(str(seq / "sensor_data" / "radar" / "polar" / "100.png"), np.zeros((300, 300), np.uint8))
    with pytest.raises(BadInputError, match="shape"):
        get_converter("mulran")(seq, tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["seq"]
    (seq / "global_pose.csv").write_text("1,2,3\n")
    with pytest.raises(BadInputError, match="13 values"):
        get_converter("mulran")(seq, tmp_path / "o", progress=False)
