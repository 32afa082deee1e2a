"""`colcon build` in a temporary workspace, then the lookup `ros2 run radar_lidar_loc tracker` does."""

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from conftest import REPO

IGNORE = shutil.ignore_patterns(".venv", ".git", "build", "install", "log", "runs", "__pycache__", "*.egg-info",
                                ".pytest_cache", ".ruff_cache", ".cache")


def test_colcon_build_and_ros2_run_lookup(tmp_path, ros_env, processes):
    ws = tmp_path / "ws"
    shutil.copytree(REPO, ws / "src" / "radar_lidar_loc", ignore=IGNORE)
    colcon = Path(sys.executable).parent / "colcon"
    # The README's workspace command, as written.
    build = subprocess.run([str(colcon), "build", "--packages-select", "radar_lidar_loc"], cwd=ws,
                           capture_output=True, text=True, timeout=300, env=ros_env)
    assert build.returncode == 0, build.stdout + build.stderr
    prefix_dir = ws / "install" / "radar_lidar_loc"
    env = dict(ros_env)
    env["AMENT_PREFIX_PATH"] = f"{prefix_dir}{os.pathsep}{env.get('AMENT_PREFIX_PATH', '')}"
    site = next((prefix_dir / "lib").glob("python3*/site-packages"))
    env["PYTHONPATH"] = f"{site}{os.pathsep}{env.get('PYTHONPATH', '')}"
    lookup = subprocess.run([sys.executable, "-c",
                             "from ament_index_python.packages import get_package_prefix, get_package_share_directory;"
                             "print(get_package_prefix('radar_lidar_loc'));"
                             "print(get_package_share_directory('radar_lidar_loc'));"
                             "import radar_lidar_loc; print(radar_lidar_loc.__file__)"],
                            env=env, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert lookup.returncode == 0, lookup.stderr
    prefix, share, module_file = lookup.stdout.split()
    assert Path(module_file).is_relative_to(site), "the installed copy must be the one imported"
    assert Path(prefix) == prefix_dir
    assert (Path(share) / "package.xml").is_file() and (Path(share) / "config" / "tracker.yaml").is_file()
    assert (Path(share) / "config" / "foxglove_results.json").is_file()  # the result bags' layout
    for exe in ("tracker", "map_server", "global_localizer", "player", "rll"):
        path = Path(prefix) / "lib" / "radar_lidar_loc" / exe
        assert path.is_file() and os.access(path, os.X_OK), f"{path} missing or not executable"
    tracker = processes.start([str(Path(prefix) / "lib" / "radar_lidar_loc" / "tracker"), "--ros-args",
                               "--params-file", str(Path(share) / "config" / "tracker.yaml")], env)
    deadline = time.monotonic() + 30
    line = ""
    while time.monotonic() < deadline:
        line = tracker.stdout.readline()
        if "listening on /radar/polar" in line or tracker.poll() is not None:
            break
    assert "listening on /radar/polar" in line, line
    assert tracker.poll() is None
    tracker.terminate()
    tracker.wait(timeout=20)
