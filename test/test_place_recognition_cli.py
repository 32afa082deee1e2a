"""`rll train place-recognition` / `rll eval place-recognition` refuse bad input with one line."""

from __future__ import annotations

import subprocess
import sys


def _rll(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "radar_lidar_loc.cli", *args], capture_output=True, text=True,
                          timeout=120)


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
