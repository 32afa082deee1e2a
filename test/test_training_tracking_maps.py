"""Training pairs with map windows from a built map store (`BuiltMapSampler`)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from tracking_fixtures import WorldMap, make_world

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.tracking.map_window import binary_window
from radar_lidar_loc.training.tracking import BuiltMapSampler, parse_map_stores


class _Store(WorldMap):
    """A map source over a synthetic world with keyframes along a straight drive."""

    def __init__(self, world: np.ndarray, poses: np.ndarray) -> None:
        super().__init__(world)
        self._kf = SimpleNamespace(poses=poses)

    def keyframe_data(self):
        return self._kf



pytestmark = pytest.mark.heavy  # training runs: the slow tier (make test-all, CI)

def test_built_map_sampler_draws_places_on_the_drive_and_windows_from_the_store():
    poses = np.array([[100.0 + 2 * k, 150.0, 0.1] for k in range(40)])
    store = _Store(make_world(3), poses)
    gen = SimpleNamespace(base_to_radar=Pose2(), radar_scan=lambda pose, velocity: ("scan", pose, velocity))
    sampler = BuiltMapSampler(gen, store)
    rng = np.random.default_rng(0)
    p = sampler.random_road_pose(rng)
    assert np.min(np.hypot(poses[:, 0] - p.x, poses[:, 1] - p.y)) < 1e-9
    assert min(abs(math.remainder(p.yaw - y, 2 * math.pi)) for y in (0.1, 0.1 + math.pi)) < 1e-9
    near = sampler.road_poses_near(Pose2(140.0, 150.0, math.pi + 0.1), 10.0, 1.0, math.pi / 2)
    assert len(near) == 11 and all(abs(q.x - 140.0) <= 10.0 for q in near)
    assert all(abs(math.remainder(q.yaw - (math.pi + 0.1), 2 * math.pi)) < 1e-9 for q in near)  # heading kept
    anchor = Pose2(130.0, 151.0, 0.3)
    w = sampler.map_window(anchor, 64, 0.5)
    assert np.array_equal(w, binary_window(store, anchor, 64, 0.5)) and set(np.unique(w)) <= {0.0, 1.0}
    assert w.sum() > 0
    assert sampler.radar_scan(anchor, (1.0, 0.0, 0.0))[0] == "scan"


def test_map_store_entries_are_parsed_and_bad_ones_named():
    assert parse_map_stores(["urban:1=/data/u1", "campus:2=/d/c=2"]) == {("urban", 1): "/data/u1",
                                                                         ("campus", 2): "/d/c=2"}
    with pytest.raises(BadInputError, match="PRESET:SEED=DIR"):
        parse_map_stores(["urban-1=/x"])


def test_fine_tuning_records_its_parent(tmp_path):
    """`rll train tracking --init` on a few simulated pairs: the weights load, and their record
    carries the parent's record and the Doppler setting the localizer will follow."""
    import yaml

    from radar_lidar_loc.cli import main
    from radar_lidar_loc.nn.onnx_net import OnnxNet
    from radar_lidar_loc.nn.specs import DEFAULT_TRACKING_WEIGHTS, training_doppler_beta
    from radar_lidar_loc.nn.tracking_net import load_tracking_net
    from radar_lidar_loc.nn.weights import load_weights

    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("doppler_beta_s: 0.049\n")
    out = tmp_path / "t.pt"
    assert main(["train", "tracking", "--out", str(out), "--config", str(cfg), "--presets", "urban", "--seeds", "1",
                 "--pairs", "4", "--val-pairs", "1", "--epochs", "1", "--init", str(DEFAULT_TRACKING_WEIGHTS)]) == 0
    _, meta = load_tracking_net(out)
    record = yaml.safe_load(meta["record"])
    assert record["init_record"] == yaml.safe_load(load_weights(DEFAULT_TRACKING_WEIGHTS)[1]["record"])
    assert training_doppler_beta(meta) == 0.049 and len(record["validation"]) == 2
    assert (tmp_path / "t.yaml").is_file() and (tmp_path / "t_loss.png").is_file()
    # Its ONNX twin, what inference runs, came with it and names it.
    twin = OnnxNet(out, "tracking")
    assert twin.path == tmp_path / "t.onnx" and twin.meta["record"] == meta["record"]
