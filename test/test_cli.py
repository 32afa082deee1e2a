"""The `rll` command: every contract-3 command is there; bad input gives one line and exit 2."""

import subprocess
import sys

import pytest

from radar_lidar_loc.cli import COMMANDS, main

COMMAND_WORDS = [words for words, _m, _h in COMMANDS]


def test_every_design_command_is_registered():
    assert set(COMMAND_WORDS) == {
        ("simulate",), ("build-map",), ("train", "place-recognition"), ("train", "tracking"),
        ("eval", "place-recognition"), ("eval", "tracking"), ("eval", "radar-odometry"), ("convert",), ("play",),
        ("demo",), ("config",), ("export-onnx",),
    }


@pytest.mark.parametrize("words", COMMAND_WORDS, ids=["-".join(w) for w in COMMAND_WORDS])
def test_help_of_each_command(words, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*words, "--help"])
    assert exc.value.code == 0
    assert "usage: rll" in capsys.readouterr().out


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    p = subprocess.run([sys.executable, "-m", "radar_lidar_loc.cli", "build-map", str(tmp_path / "nope"), "--out",
                        str(tmp_path / "map")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("rll: error:") and "nope" in lines[0], p.stderr
    assert not (tmp_path / "map").exists()
    p = subprocess.run([sys.executable, "-m", "radar_lidar_loc.cli", "demo", "--rate", "0", "--cache-dir",
                        str(tmp_path / "c"), "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "--rate must be positive" in p.stderr
