"""Shared test fixtures: paths to the real data, an isolated ROS 2 environment per test."""

from __future__ import annotations

import random
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from radar_lidar_loc.sample_data import OXFORD_SAMPLE

REPO = Path(__file__).resolve().parents[1]
OXFORD_DIR = OXFORD_SAMPLE  # the real data's one definition (radar_lidar_loc.sample_data)


def require_oxford(*parts: str) -> Path:
    """`OXFORD_DIR / parts`, or the test fails (missing real data is a failure, never a skip)."""
    path = OXFORD_DIR.joinpath(*parts)
    if not path.exists():
        pytest.fail(f"real Oxford sample missing at {path}: the tests read it from ../shared/data (or RLL_OXFORD_SAMPLE)")
    return path
TOOLS = Path(__file__).resolve().parent / "tools"


def oxford_scan_paths() -> list[Path]:
    paths = sorted((OXFORD_DIR / "radar").glob("*.png"))
    if not paths:
        pytest.fail(f"real Oxford radar sample missing at {OXFORD_DIR}: the tests read it from ../shared")
    return paths


@pytest.fixture
def ros_env() -> dict[str, str]:
    """Environment for ROS processes of one test: the nodes' own (loopback only, the large-message
    DDS profile, one torch thread) on a domain of the test's own."""
    from radar_lidar_loc.ros.launching import ros_environment

    return ros_environment(random.randint(1, 100))


def run_rll(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """`rll ARGS` in a child process with a minimal environment (one torch thread, no ROS variables)."""
    return subprocess.run([sys.executable, "-m", "radar_lidar_loc.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env={"RLL_TORCH_THREADS": "1", "PATH": "/usr/bin:/bin"})


def default_sigint() -> None:
    """`preexec_fn` for test processes: SIGINT means Ctrl-C in them however the test run was started
    (a shell's background job, e.g. `cmd &` without job control, ignores SIGINT, and children
    inherit that; Python then installs no KeyboardInterrupt handler)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Processes:
    """Starts processes for one test and always stops them (terminate, then kill)."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, args: list[str], env: dict[str, str], **kw) -> subprocess.Popen:
        p = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             preexec_fn=default_sigint, **kw)
        self.procs.append(p)
        return p

    def python(self, script_and_args: list[str], env: dict[str, str], **kw) -> subprocess.Popen:
        return self.start([sys.executable, *script_and_args], env, **kw)

    def stop_all(self) -> None:
        # SIGINT first: rclpy processes shut down cleanly on it.
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture
def processes():
    procs = Processes()
    yield procs
    procs.stop_all()


@pytest.fixture(scope="session")
def sim_drive(tmp_path_factory) -> tuple[Path, Path]:
    """(query session, map store) of a short simulated urban town drive (urban seed 1002, a 320 m
    map drive; an evaluation seed, never trained on), made once per test run and shared by every
    test that needs a simulated map: the live node tests and the offline evaluations."""
    root = tmp_path_factory.mktemp("sim_drive")
    res = run_rll("simulate", "--world", "urban", "--seed", "1002", "--length-m", "320", "--out", str(root / "sim"))
    assert res.returncode == 0, res.stderr[-3000:]
    res = run_rll("build-map", str(root / "sim" / "map_session"), "--out", str(root / "map"))
    assert res.returncode == 0, res.stderr[-3000:]
    return root / "sim" / "query_session", root / "map"
