"""The joint place-recognition head (issue 18, item 5): polar features of real Oxford scans, the
head's ONNX twin against torch, and a small training run compared with the separate network on a
simulated held-out drive."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from conftest import oxford_scan_paths, run_rll

from radar_lidar_loc.errors import BadInputError, BadWeightsError
from radar_lidar_loc.nn.joint_head import JointPlaceHead
from radar_lidar_loc.nn.onnx_net import OnnxNet
from radar_lidar_loc.nn.weights import WEIGHTS_DIR, save_weights
from radar_lidar_loc.place_recognition.descriptors import circular_correlation, estimate_yaw
from radar_lidar_loc.place_recognition.joint_model import JointHeadModel
from radar_lidar_loc.place_recognition.polar_features import polar_features
from radar_lidar_loc.radar import PolarScan
from radar_lidar_loc.tracking.bev import radar_bev


@pytest.fixture(scope="module")
def scan() -> PolarScan:
    return PolarScan.from_oxford_png(oxford_scan_paths()[2])


def test_polar_features_follow_the_ring_sector_layout_on_a_real_scan(scan):
    """The BEV resampled around the radar is the scan's own ring x sector image (same cells, same
    sector direction), and a yaw of the vehicle is a circular shift of it."""
    bev = radar_bev(scan, 0.5, 256)
    feats = polar_features(bev[None], 0.5, 40, 120, 56.0)
    assert feats.shape == (1, 40, 120) and feats.dtype == np.float32
    ring_sector = scan.to_ring_sector(40, 120, 56.0)
    corr = circular_correlation(feats[0], ring_sector)
    assert int(np.argmax(corr)) == 0 and corr[0] > 0.95
    turned = PolarScan(np.roll(scan.intensities, 40, axis=0), scan.timestamps_us, scan.encoder_values,
                       scan.range_resolution_m, scan.encoder_size)  # 36 deg counter-clockwise
    yaw, peak = estimate_yaw(polar_features(radar_bev(turned, 0.5, 256)[None], 0.5, 40, 120, 56.0)[0], feats[0])
    assert abs(math.degrees(yaw) - 36.0) < 1.5 and peak > 0.9
    with pytest.raises(BadInputError, match="exceeds"):
        polar_features(bev[None], 0.5, 40, 120, 80.0)
    with pytest.raises(BadInputError, match=r"\(C, W, W\)"):
        polar_features(bev, 0.5, 40, 120, 56.0)


def test_joint_head_twin_equals_torch_on_real_tracking_embeddings(scan, tmp_path):
    """The head's ONNX twin (what inference runs) gives torch's embeddings and descriptors on the
    tracking net's embedding of a real scan; other networks' files are refused as heads."""
    from radar_lidar_loc.tracking.matcher import LearnedEmbedder

    torch.manual_seed(0)
    head = JointPlaceHead().eval()
    path = tmp_path / "joint.pt"
    save_weights(head.state_dict(), path, head.meta())
    model = JointHeadModel(path)
    embedder = LearnedEmbedder(OnnxNet(WEIGHTS_DIR / "tracking.pt", "tracking"))
    embedding = embedder.embed(radar_bev(scan, 0.5, 256), "radar")
    emb, desc = model.describe([embedding], 0.5)
    feats = model.features(embedding, 0.5)
    with torch.no_grad():
        t_emb, t_desc = head(torch.from_numpy(feats[None]))
    np.testing.assert_allclose(emb, t_emb.numpy(), rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(desc, t_desc.numpy(), atol=1e-5)
    assert desc.shape == (1, 1024) and abs(np.linalg.norm(desc) - 1.0) < 1e-5
    with pytest.raises(BadWeightsError, match="joint_place_recognition"):
        JointHeadModel(WEIGHTS_DIR / "place_recognition.pt")
    with pytest.raises(BadInputError, match="4-channel"):
        model.features(embedding[:1], 0.5)


@pytest.mark.heavy
def test_joint_head_trains_and_is_compared_with_the_separate_network(tmp_path, sim_drive):
    """A short training run on a simulated training world's built map (places, features, the
    triplet loss, validation), then `compare` on the held-out drive: both methods answer every
    query, the verifier checks both, and the JSON has what the docs report."""
    from radar_lidar_loc.evaluation import joint_place_recognition as comparison
    from radar_lidar_loc.training import joint_place_recognition as jpr

    res = run_rll("simulate", "--world", "campus", "--seed", "2", "--length-m", "160", "--out", str(tmp_path / "w"))
    assert res.returncode == 0, res.stderr[-2000:]
    res = run_rll("build-map", str(tmp_path / "w" / "map_session"), "--out", str(tmp_path / "w" / "map"))
    assert res.returncode == 0, res.stderr[-2000:]
    world = f"campus:2={tmp_path / 'w' / 'map'}"
    out = tmp_path / "joint.pt"
    rc = jpr.main(["--world", world, "--val-world", world, "--out", str(out),
                   "--cache", str(tmp_path / "cache"), "--epochs", "2"])
    assert rc == 0 and out.is_file() and out.with_suffix(".onnx").is_file()
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 1
    record = out.with_suffix(".yaml").read_text()
    assert "tracking_weights_sha256_16" in record and "campus:2=" in record
    query, store = sim_drive
    js = tmp_path / "cmp.json"
    assert comparison.main(["--map", str(store), "--query", str(query), "--head", str(out),
                     "--verify-every", "40", "--json", str(js)]) == 0
    doc = json.loads(js.read_text())
    assert doc["queries"] > 50 and doc["verified_queries"] >= 2
    for name in ("separate", "joint"):
        m = doc["methods"][name]
        assert 0.0 <= m["R2L"] <= 100.0 and 0.0 <= m["R2L_verified"] <= 100.0 and m["descriptor_ms_median"] > 0
    assert doc["methods"]["separate"]["R2L"] > 50.0  # the shipped network on its kind of drive
    with pytest.raises(BadInputError, match="evaluation seed"):
        jpr.generate_places("urban", 1002, store, jpr.JointSampleConfig(), 0, progress=False)
