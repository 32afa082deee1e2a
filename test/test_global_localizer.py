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
    from radar_lidar_loc.config import load_config
    from radar_lidar_loc.mapping import MapStore
    from radar_lidar_loc.tracking.localizer import LocalizerConfig, make_verifier

    src, gen, poses = small_map
    store = MapStore(src)
    plain = GlobalLocalizer(store)
    gl = GlobalLocalizer(store, verifier=make_verifier(store, load_config(LocalizerConfig,
                                                                          {"verification": {"candidates": 5}})))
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
    strict = GlobalLocalizer(store, verifier=make_verifier(store, load_config(
        LocalizerConfig, {"verification": {"candidates": 5, "min_confidence": 0.999}})))
    res = strict.localize(gen.radar_scan(poses[100], day=1))
    assert not res.confident and "no hypothesis verified" in res.reason
    with pytest.raises(BadInputError, match="mounting"):
        gl.localize(gen.radar_scan(poses[100], day=1), base_to_radar=Pose2(1.0, 0.0, 0.0))


def test_precomputed_windows_verify_as_fetched_windows_and_are_cached_in_the_map(small_map, tmp_path):
    """Verification with the map's precomputed windows gives the verdicts of verification that
    fetches every window, at nearly the same poses, with fewer network passes; the windows are
    cached in the map store once, read back by the next process, rebuilt for another map."""
    import json

    from radar_lidar_loc.config import load_config
    from radar_lidar_loc.mapping import MapStore
    from radar_lidar_loc.tracking.localizer import LocalizerConfig, make_verifier

    src, gen, poses = small_map
    mdir = tmp_path / "map"
    shutil.copytree(src, mdir)
    for cached in (mdir / "keyframes").glob("windows_*"):
        shutil.rmtree(cached)  # another test's verifier on the shared map made them
    store = MapStore(mdir)
    fetched = make_verifier(store, load_config(LocalizerConfig, {"verification": {"precomputed_px": 0}}))
    fast = make_verifier(store)
    fast.prepare(embed=True)
    w = fast.windows
    assert w is not None and 0 < len(w) < len(poses) and w.embedded == len(w)
    cache = mdir / "keyframes" / f"windows_{w.scan_matcher.embedder.net.source_hash}_384px"
    assert sorted(p.name for p in cache.iterdir()) == sorted([*(f"{k}.npy" for k in range(len(w))), "index.json"])
    assert fetched.windows is None
    plain = GlobalLocalizer(store)
    outcomes = []
    for k, i in enumerate(range(60, len(poses) - 60, 30)):
        q = poses[i] @ Pose2(0.3, 0.7, math.radians(10.0 if k % 2 else -10.0))
        scan = gen.radar_scan(q, day=1, rng=np.random.default_rng(100 + k))
        gp = plain.localize(scan)
        before = fast.scan_matcher.matcher.windows_embedded
        a, b = fetched.verify(scan, gp), fast.verify(scan, gp)
        outcomes.append(a.outcome)
        assert a.outcome == b.outcome, (a.text, b.text)
        if a.accepted:
            # The same place at nearly the same pose: within the match's own uncertainty (along a
            # street its long axis is ~0.7 m), and near the truth.
            d = np.array([b.pose.x - a.pose.x, b.pose.y - a.pose.y])
            assert float(d @ np.linalg.solve(a.covariance[:2, :2], d)) < 4.0 and b.pose.distance(q) < 1.0
        assert fast.scan_matcher.matcher.windows_embedded - before < len(fast.hypotheses(gp))
    assert outcomes.count("verified") >= 2 and w.used > 0
    # The next process reads them; a map rebuilt (another metadata hash) gets its own.
    again = make_verifier(MapStore(mdir))
    again.prepare(embed=True)
    assert again.windows is not None and again.windows.embedded == 0 and len(again.windows) == len(w)
    index = cache / "index.json"
    meta = json.loads(index.read_text())
    index.write_text(json.dumps({**meta, "map_meta_sha": "another map"}))
    rebuilt = make_verifier(MapStore(mdir))
    rebuilt.prepare(embed=True)
    assert rebuilt.windows is not None and rebuilt.windows.embedded == len(w)
    assert json.loads(index.read_text())["map_meta_sha"] == store.meta_sha
    # Windows over a tile the store could not read are kept in memory, not cached beside the map.
    size = float(store.meta["tile_size_m"])
    x0, y0 = w.anchors[0, :2]
    (mdir / "tiles" / f"x{int(x0 // size)}_y{int(y0 // size)}.png").write_bytes(b"not a png")
    shutil.rmtree(cache)
    damaged = MapStore(mdir, bad_tiles="unknown")
    v = make_verifier(damaged)
    v.prepare(embed=True)
    assert damaged.bad_tiles and v.windows is not None and v.windows.embedded == len(w)
    assert len(list(cache.glob("*.npy"))) < len(w)
    # The handcrafted matcher's windows are the map itself: nothing to precompute.
    hand = make_verifier(store, load_config(LocalizerConfig, {"method": "handcrafted"}))
    hand.prepare(embed=True)
    assert hand.windows is None


def test_missing_map_and_bad_weights(tmp_path):
    from radar_lidar_loc.mapping import MapStore
    from radar_lidar_loc.nn.onnx_export import export_weights

    with pytest.raises(BadMapError):
        GlobalLocalizer(MapStore(tmp_path / "nowhere"))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a weights file")

    class _NoMapNeeded:  # weights are checked before the map is read
        def keyframes(self):
            raise AssertionError("map read before the weights were checked")

    # Inference runs a weights file's ONNX twin: without one, the error says how to make it.
    with pytest.raises(BadWeightsError, match="no ONNX twin") as err:
        GlobalLocalizer(_NoMapNeeded(), weights=bad)
    assert "\n" not in str(err.value) and str(bad) in str(err.value) and "rll export-onnx" in str(err.value)
    with pytest.raises(BadWeightsError, match="does not exist"):
        GlobalLocalizer(_NoMapNeeded(), weights=tmp_path / "missing.pt")
    assert SHIPPED_WEIGHTS.name == "place_recognition.pt"
    # Making the twin reads the .pt with torch's safe loader: garbage, malicious pickles (torch's own
    # archive format, and a bare pickle) and a torch file that is not ours are refused unread (the
    # payload would create a file), in one line that names the file, without torch's advice.
    import torch

    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    for wrong in (bad, *_malicious_weights(tmp_path), other):
        with pytest.raises(BadWeightsError) as err:
            export_weights(wrong)
        _assert_one_line_not_weights(str(err.value), wrong)
        assert not (tmp_path / "payload_ran").exists() and not wrong.with_suffix(".onnx").exists()
    # A corrupt twin, a twin of the other network, a twin of other weights: refused, named.
    bad.with_suffix(".onnx").write_bytes(b"\x08\x07garbage")
    with pytest.raises(BadWeightsError, match="corrupt or not an ONNX model|not a radar_lidar_loc"):
        GlobalLocalizer(_NoMapNeeded(), weights=bad)
    mine = tmp_path / "mine.pt"
    shutil.copy(SHIPPED_WEIGHTS.with_name("tracking.pt"), mine)
    shutil.copy(SHIPPED_WEIGHTS.with_name("tracking.onnx"), mine.with_suffix(".onnx"))
    with pytest.raises(BadWeightsError, match="not a radar_lidar_loc place_recognition network"):
        GlobalLocalizer(_NoMapNeeded(), weights=mine)
    shutil.copy(SHIPPED_WEIGHTS.with_suffix(".onnx"), mine.with_suffix(".onnx"))
    with pytest.raises(BadWeightsError, match="exported from other weights"):
        GlobalLocalizer(_NoMapNeeded(), weights=mine)


def test_the_onnx_twin_describes_as_the_trained_network(tmp_path):
    """The place-recognition network the nodes run (its ONNX twin under OpenCV) gives the trained
    torch network's embeddings and descriptors on real radar scans; `rll export-onnx` writes the
    shipped twin byte for byte from the shipped weights."""
    import torch

    from radar_lidar_loc.cli import main
    from radar_lidar_loc.nn.place_recognition_net import PlaceRecognitionNet
    from radar_lidar_loc.nn.weights import load_into
    from radar_lidar_loc.place_recognition.localizer import EmbeddingModel
    from radar_lidar_loc.radar import PolarScan
    from radar_lidar_loc.sample_data import OXFORD_SAMPLE

    model = EmbeddingModel()
    images = np.stack([PolarScan.from_oxford_png(p).to_ring_sector(model.config.rings, model.config.sectors,
                                                                    model.config.max_range_m)
                       for p in sorted((OXFORD_SAMPLE / "radar").glob("*.png"))[:5]]).astype(np.float32)
    emb, desc = model.describe(images)
    net = PlaceRecognitionNet.from_meta(model.meta)
    load_into(net, SHIPPED_WEIGHTS)
    with torch.inference_mode():
        t_emb, t_desc = net.eval()(torch.from_numpy(images))
    assert np.abs(emb - t_emb.numpy()).max() < 1e-4 * float(np.abs(t_emb.numpy()).max())
    assert np.abs(desc - t_desc.numpy()).max() < 1e-5
    copy = tmp_path / "place_recognition.pt"
    shutil.copy(SHIPPED_WEIGHTS, copy)
    assert main(["export-onnx", str(copy)]) == 0
    assert copy.with_suffix(".onnx").read_bytes() == SHIPPED_WEIGHTS.with_suffix(".onnx").read_bytes()
    assert EmbeddingModel(copy).hash == model.hash


class _OpensAFile:
    """Pickles as a call of `open(path, "w")`: what a malicious weights file would run on load."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self):
        import builtins

        return (builtins.open, (str(self.path), "w"))


def _malicious_weights(tmp_path: Path) -> list[Path]:
    """Two files whose load would run code (create tmp_path/payload_ran): torch.save's zip archive
    of a dict shaped like ours, and torch's legacy (non-zip) format of the same."""
    import torch

    payload = _OpensAFile(tmp_path / "payload_ran")
    archive, legacy = tmp_path / "evil.pt", tmp_path / "evil_legacy.pt"
    torch.save({"state_dict": {}, "meta": payload}, archive)
    torch.save({"state_dict": {}, "meta": payload}, legacy, _use_new_zipfile_serialization=False)
    return [archive, legacy]


def _assert_one_line_not_weights(message: str, path: Path) -> None:
    assert "\n" not in message.strip(), message
    assert str(path) in message and "not a radar_lidar_loc weights file" in message, message
    assert "rll train" in message and "weights_only" not in message, message


# ---------------------------------------------------------------------------------------- the node

NODE = ["-m", "radar_lidar_loc.ros.global_localizer_node", "--ros-args"]


def _env(ros_env: dict) -> dict:
    return dict(ros_env)  # on the test's own random domain (conftest.ros_env)


TRIGGER_CLIENT = """
import sys, rclpy
from std_srvs.srv import Trigger
rclpy.init()
n = rclpy.create_node("test_relocalize_client")
c = n.create_client(Trigger, "/global_localizer/relocalize")
if not c.wait_for_service(timeout_sec=30):
    print("NO SERVICE"); sys.exit(3)
f = c.call_async(Trigger.Request())
# A relocalization verifies 15 places: seconds when quiet, a minute or more on a loaded 2-core machine.
rclpy.spin_until_future_complete(n, f, timeout_sec=240)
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
    env = _env(ros_env)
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
                            timeout=300)
    assert client.stdout.startswith("SUCCESS"), client.stdout + client.stderr
    assert "pose x=" in client.stdout


class _Lines:
    """A process's output, read line by line in a thread (the test can wait for a line and still
    read everything at the end)."""

    def __init__(self, proc) -> None:
        import threading

        self.lines: list[str] = []
        self.thread = threading.Thread(target=self._read, args=(proc.stdout,), daemon=True)
        self.thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(line)

    def wait_for(self, needle: str, timeout: float) -> bool:
        import time

        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if any(needle in line for line in list(self.lines)):
                return True
            if not self.thread.is_alive():
                return False
            time.sleep(0.1)
        return False

    def text(self) -> str:
        return "".join(self.lines)


def _query_scans(gen, poses, out: Path, n: int = 3) -> list[Path]:
    """Query-day scans along the street (as in the test above) written as Oxford PNGs."""
    out.mkdir()
    paths = []
    for k, i in enumerate(range(60, 60 + 15 * n, 15)):
        truth = poses[i] @ Pose2(0.4, 0.6, math.radians(-15.0))
        scan = gen.radar_scan(truth, day=1, stamp_us=1_700_000_000_000_000 + k * 250_000,
                              rng=np.random.default_rng(7 + k))
        paths.append(out / f"{k:06d}.png")
        scan.to_oxford_png(paths[-1])
    return paths


def _damage_tiles_the_verifier_needs(mdir: Path, scan_png: Path) -> tuple[str, str]:
    """Overwrite with garbage the tile under the descriptor's answer for the scan (the verifier's
    first place: its map window is read first) and truncate the nearest other tile that window
    covers. Returns (garbage tile id, truncated tile id)."""
    from radar_lidar_loc.mapping import MapStore
    from radar_lidar_loc.mapping.tiles import parse_tile_id, tile_id
    from radar_lidar_loc.radar import PolarScan
    from radar_lidar_loc.tracking.localizer import LocalizerConfig

    store = MapStore(mdir)
    gp = GlobalLocalizer(store).localize(PolarScan.from_oxford_png(scan_png))  # descriptors only
    first = tile_id(*store.grid.tile_of(gp.pose.x, gp.pose.y))
    assert store.has_tile(first), first
    # The matcher's map window at a place: a square of this half-width around it, at any yaw, so
    # every tile closer than that to the place is read.
    m = LocalizerConfig().matcher
    reach = 0.5 * m.anchor_px * m.resolution_m
    t = store.grid.tile_size_m

    def distance(ij: tuple[int, int]) -> float:
        dx = max(ij[0] * t - gp.pose.x, 0.0, gp.pose.x - (ij[0] + 1) * t)
        dy = max(ij[1] * t - gp.pose.y, 0.0, gp.pose.y - (ij[1] + 1) * t)
        return math.hypot(dx, dy)

    near = sorted((distance(parse_tile_id(tid)), tid) for tid in store.tile_ids if tid != first)
    assert near and near[0][0] < 0.5 * reach, (near, reach)
    second = near[0][1]
    garbage = store.tile_path(first)
    garbage.write_bytes(np.random.default_rng(3).integers(0, 256, garbage.stat().st_size, dtype=np.uint8).tobytes())
    truncated = store.tile_path(second)
    truncated.write_bytes(truncated.read_bytes()[: truncated.stat().st_size // 2])
    return first, second


@pytest.mark.slow
def test_node_lives_on_with_unreadable_map_tiles(small_map, tmp_path, ros_env, processes):
    """Two tiles the verification needs are unreadable (garbage, truncated) in the node's map: it
    starts, localizes with those tiles read as unknown area, logs each bad tile once naming its file
    and what to do, reports them in /diagnostics (ERROR) and keeps answering ~/relocalize."""
    import json
    import subprocess
    import sys

    from conftest import TOOLS

    src, gen, poses = small_map
    env = _env(ros_env)
    mdir = tmp_path / "map"
    shutil.copytree(src, mdir)
    scans = _query_scans(gen, poses, tmp_path / "scans")
    garbage, truncated = _damage_tiles_the_verifier_needs(mdir, scans[0])
    node = processes.python([*NODE, "-p", f"map_dir:={mdir}"], env)
    log = _Lines(node)
    assert log.wait_for("waiting for /radar/polar", 120), log.text()  # started: the map opened fine
    diag_out = tmp_path / "diag.jsonl"
    diag_l = processes.python([str(TOOLS / "echo.py"), "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray",
                               str(diag_out), "--timeout", "150", "--until-contains",
                               '"key": "bad_tiles", "value": "2"'], env)
    pub = processes.python([str(TOOLS / "publish_radar.py"), str(scans[0].parent), "--rate", "1"], env)
    assert pub.wait(timeout=90) == 0
    assert diag_l.wait(timeout=160) == 0, log.text()
    assert node.poll() is None, log.text()
    status = [st for st in json.loads(diag_out.read_text().splitlines()[-1])["status"]
              if st["name"].startswith("global_localizer")][0]
    values = {kv["key"]: kv["value"] for kv in status["values"]}
    assert values["bad_tile_ids"] == ",".join(sorted((garbage, truncated)))
    assert int(values["localizations"]) >= 1 and values["localization_errors"] == "0"
    assert status["level"] in ([2], 2, b"\x02"), status["level"]  # ERROR
    assert status["message"].startswith("2 unreadable map tile(s)") and "rll build-map" in status["message"]
    # It still answers, twice (the second request localizes the same scan again: no new report).
    for _ in range(2):
        client = subprocess.run([sys.executable, "-c", TRIGGER_CLIENT], env=env, capture_output=True, text=True,
                                timeout=300)
        assert client.stdout.startswith(("SUCCESS", "FAILURE")), client.stdout + client.stderr
        assert node.poll() is None
    processes.stop_all()
    log.thread.join(timeout=10)
    out = log.text()
    assert node.returncode == 0, out
    assert "Traceback" not in out and "fatal" not in out, out
    for tid in (garbage, truncated):
        lines = [line for line in out.splitlines() if f"map tile '{tid}'" in line]
        assert len(lines) == 1, out  # once, however many localizations read the tile
        assert str(mdir / "tiles" / f"{tid}.png") in lines[0] and "rebuild the map with rll build-map" in lines[0]
    assert "truncated" in [line for line in out.splitlines() if f"'{truncated}'" in line][0]


@pytest.mark.slow
def test_node_counts_and_survives_other_localization_errors(small_map, tmp_path, ros_env, monkeypatch, capfd):
    """A map error the store raises while verifying (the store set back to its default "raise"
    policy, on a real unreadable tile) is not a bad scan: `_localize` answers a failure, counts it in
    /diagnostics, logs it throttled, and the node's callbacks keep working."""
    import rclpy
    from std_srvs.srv import Trigger

    from radar_lidar_loc.radar import PolarScan
    from radar_lidar_loc.ros.conversions import image_msg_from_scan, scan_from_image_msg
    from radar_lidar_loc.ros.diagnostics import DiagnosticsReporter
    from radar_lidar_loc.ros.global_localizer_node import GlobalLocalizerNode

    src, gen, poses = small_map
    env = _env(ros_env)
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "RLL_TORCH_THREADS"):
        monkeypatch.setenv(key, env[key])
    mdir = tmp_path / "map"
    shutil.copytree(src, mdir)
    scans = _query_scans(gen, poses, tmp_path / "scans", n=1)
    damaged = _damage_tiles_the_verifier_needs(mdir, scans[0])
    rclpy.init(args=["--ros-args", "-p", f"map_dir:={mdir}"])
    gln = None
    try:
        gln = GlobalLocalizerNode()
        assert gln.store.bad_tile_policy == "unknown"  # what the node opens its map with
        gln.store.bad_tile_policy = "raise"  # the store's default: a bad tile raises BadMapError
        msg = image_msg_from_scan(PolarScan.from_oxford_png(scans[0]))
        capfd.readouterr()
        gln.radar_input.handle(msg, scan_from_image_msg)  # the /radar/polar callback: localizes the first scan
        assert gln.diag.counters["localization_errors"] == 1
        assert gln.diag.counters["scans_received"] == 1 and gln.diag.counters["scans_rejected"] == 0
        assert gln.diag.level == DiagnosticsReporter.ERROR and "localization failed" in gln.diag.message
        (bad,) = gln.store.bad_tiles  # the first damaged tile the verification read raised
        assert bad in damaged and f"map tile '{bad}'" in gln.diag.values["last_error"]
        response = gln._on_relocalize(Trigger.Request(), Trigger.Response())  # the ~/relocalize service
        assert not response.success and response.message.startswith("localization failed: map tile")
        assert gln.diag.counters["localization_errors"] == 2
        # The bad tile is also reported as such (the store recorded it), once.
        assert gln.diag.values["bad_tiles"] == 1 and gln.diag.values["bad_tile_ids"] == bad
        err = capfd.readouterr().err
        assert err.count("global localization failed") == 1, err  # the second one within 5 s: throttled
        assert err.count(f"map tile '{bad}'") == 2, err  # that line, and the bad tile's own report once
        assert "rebuild the map with rll build-map and restart global_localizer" in err
        # The same node, the store back to "unknown": it localizes again.
        gln.store.bad_tile_policy = "unknown"
        response = gln._on_relocalize(Trigger.Request(), Trigger.Response())
        assert gln.diag.counters["localization_errors"] == 2 and gln.diag.counters["localizations"] == 1
        assert response.message and not response.message.startswith("localization failed")
        assert gln.diag.level == DiagnosticsReporter.ERROR  # the map still has bad tiles
        assert sorted(gln.store.bad_tiles) == sorted(damaged) and gln.diag.values["bad_tiles"] == 2
    finally:
        if gln is not None:
            gln.node.destroy_node()
        rclpy.shutdown()


def test_node_refuses_to_start_without_map_or_with_bad_weights(tmp_path, ros_env, processes):
    env = _env(ros_env)
    p = processes.python([*NODE, "-p", f"map_dir:={tmp_path / 'no_map'}"], env)
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 1 and "map" in out.lower() and "fatal" in out
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00" * 64)
    evil = _malicious_weights(tmp_path)[0]
    corrupt = tmp_path / "corrupt.pt"
    shutil.copy(SHIPPED_WEIGHTS, corrupt)
    corrupt.with_suffix(".onnx").write_bytes(b"\x00" * 64)
    for weights, why in ((bad, "no ONNX twin"), (evil, "no ONNX twin"), (corrupt, "corrupt")):
        p = processes.python([*NODE, "-p", f"map_dir:={tmp_path}", "-p", f"weights:={weights}"], env)
        out, _ = p.communicate(timeout=60)
        assert p.returncode == 1 and why in out, out
        # One fatal line naming the file and what to do; no traceback.
        fatal = [line for line in out.splitlines() if "fatal" in line]
        assert len(fatal) == 1, out
        assert str(weights) in fatal[0] and "rll " in fatal[0], fatal[0]
        assert "Traceback" not in out and "Warning" not in out, out
    assert not (tmp_path / "payload_ran").exists()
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
    env = _env(ros_env)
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
                            timeout=300)
    assert client.stdout.startswith("SUCCESS"), client.stdout + client.stderr
    assert "from the sequence of 5 scans: verified" in client.stdout, client.stdout
    x = float(client.stdout.split("pose x=")[1].split()[0])
    y = float(client.stdout.split(" y=")[1].split()[0])
    assert math.hypot(x - drive[-1].x, y - drive[-1].y) <= 3.0, client.stdout
