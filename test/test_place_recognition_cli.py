"""`rll train place-recognition` / `rll eval place-recognition`: bad input refused with one line; fine-tuning."""

from __future__ import annotations

import subprocess
import sys

import pytest

pytestmark = pytest.mark.heavy  # training runs: the slow tier (make test-all, CI)

@pytest.fixture(scope="module")
def sample_cache(tmp_path_factory):
    """One rendering of the tiny training world (campus seed 1, one route) for the training tests."""
    return tmp_path_factory.mktemp("pr_cache")


def _rll(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "radar_lidar_loc.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_training_refuses_evaluation_seeds(tmp_path):
    r = _rll("train", "place-recognition", "--out", str(tmp_path / "w.pt"), "--seeds", "999-1001")
    assert r.returncode == 2
    assert "seeds >= 1000 are evaluation worlds" in r.stderr
    assert not (tmp_path / "w.pt").exists()


def test_training_refuses_to_overwrite_and_validation_seed_clash(tmp_path):
    (tmp_path / "w.pt").write_bytes(b"x")
    r = _rll("train", "place-recognition", "--out", str(tmp_path / "w.pt"))
    assert r.returncode == 2 and "--force" in r.stderr
    r = _rll("train", "place-recognition", "--out", str(tmp_path / "v.pt"), "--seeds", "1-3", "--val-seed", "2")
    assert r.returncode == 2 and "also a training seed" in r.stderr


def test_eval_refuses_missing_inputs(tmp_path):
    r = _rll("eval", "place-recognition", "--map", str(tmp_path / "nomap"), "--query", str(tmp_path / "noq"),
             "--json", str(tmp_path / "out.json"))
    assert r.returncode == 2 and "does not exist" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out.json").exists()


def test_fine_tuning_starts_from_init_and_records_the_parent(tmp_path, sample_cache):
    """`--init`: training starts from the given weights (a tiny learning rate leaves them close to
    the parent, far from a random network) and the record carries the parent's record."""
    import yaml

    from radar_lidar_loc.nn import weights as weight_io
    from radar_lidar_loc.place_recognition.localizer import SHIPPED_WEIGHTS

    out = tmp_path / "ft.pt"
    r = _rll("train", "place-recognition", "--out", str(out), "--init", str(SHIPPED_WEIGHTS), "--presets", "campus",
             "--seeds", "1", "--routes-per-world", "1", "--epochs", "1", "--lr", "1e-6", "--routes-per-batch", "1",
             "--cache", str(sample_cache), timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    record = yaml.safe_load(out.with_suffix(".yaml").read_text())
    parent = yaml.safe_load(SHIPPED_WEIGHTS.with_suffix(".yaml").read_text())
    assert record["init"]["weights_sha256_16"] == weight_io.weights_hash(SHIPPED_WEIGHTS)
    assert record["init_record"]["command"] == parent["command"]
    assert record["config"]["routes_per_batch"] == 1
    new, _ = weight_io.load_weights(out)
    old, _ = weight_io.load_weights(SHIPPED_WEIGHTS)
    rel = max(float((new[k].float() - old[k].float()).norm() / (old[k].float().norm() + 1e-12))
              for k in old if old[k].is_floating_point() and "running" not in k)
    assert 0 < rel < 0.05, rel
    # Its ONNX twin, what inference runs, came with it: the fine-tuned weights, not the parent's.
    from radar_lidar_loc.nn.onnx_net import OnnxNet

    twin = OnnxNet(out, "place_recognition")
    assert twin.path == out.with_suffix(".onnx") and twin.source_hash == record["weights_sha256_16"]


def test_base_channels_sets_the_new_network_width(tmp_path, sample_cache):
    """`--base-channels`: a new network of that width, recorded in the weights' meta (which rebuilds it);
    with `--init` (whose weights fix the width) it is refused."""
    from radar_lidar_loc.nn import weights as weight_io
    from radar_lidar_loc.nn.place_recognition_net import PlaceRecognitionNet
    from radar_lidar_loc.place_recognition.localizer import SHIPPED_WEIGHTS

    out = tmp_path / "w8.pt"
    r = _rll("train", "place-recognition", "--out", str(out), "--base-channels", "8", "--presets", "campus",
             "--seeds", "1", "--routes-per-world", "1", "--epochs", "1", "--routes-per-batch", "1",
             "--cache", str(sample_cache), timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    state, meta = weight_io.load_weights(out)
    assert meta["config"]["base_channels"] == 8
    net = PlaceRecognitionNet.from_meta(meta)
    net.load_state_dict(state)
    assert net.unet.head.in_channels == 8
    r = _rll("train", "place-recognition", "--out", str(tmp_path / "x.pt"), "--base-channels", "8",
             "--init", str(SHIPPED_WEIGHTS))
    assert r.returncode == 2 and "--base-channels" in r.stderr and not (tmp_path / "x.pt").exists()


def test_fine_tuning_refuses_other_weights(tmp_path):
    from radar_lidar_loc.nn.weights import WEIGHTS_DIR

    r = _rll("train", "place-recognition", "--out", str(tmp_path / "w.pt"), "--init", str(WEIGHTS_DIR / "tracking.pt"),
             "--seeds", "1")
    assert r.returncode == 2 and "not a PlaceRecognitionNet" in r.stderr
    assert not (tmp_path / "w.pt").exists()


def test_eval_refuses_bad_sequence_options(tmp_path):
    base = ("eval", "place-recognition", "--map", str(tmp_path / "m"), "--query", str(tmp_path / "q"), "--json",
            str(tmp_path / "o.json"))
    r = _rll(*base, "--max-queries", "50")
    assert r.returncode == 2 and "needs every radar scan" in r.stderr
    r = _rll(*base, "--sequence", "1")
    assert r.returncode == 2 and "--sequence must be 0 or >= 2" in r.stderr
    assert not (tmp_path / "o.json").exists()
