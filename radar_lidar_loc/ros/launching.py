"""Starting and stopping node processes: a small stand-in for `ros2 launch` where ROS 2 comes
from pip (no launch package). Used by `rll demo` and the end-to-end test.

Every process gets an environment that keeps DDS on loopback, on a domain of the run's own, with
the package's Fast DDS profile for large radar messages; its output goes to a log file. `stop()`
(also called on Ctrl-C and on any failure, through the context manager) interrupts every process,
then terminates and finally kills what is left.
"""

from __future__ import annotations

import contextlib
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

from radar_lidar_loc.errors import RllError

FASTDDS_PROFILE = "fastdds_large_messages.xml"
# The start-up line each node logs once it serves (`ProcessGroup.wait_for_log` waits for it): the
# one definition the demo, the fault runs and the tests use. The map server serves /map/local
# before its bounded whole-map /map is ready, so its line says that.
READY_LOGS = {"map_server": "tiles, serving /map/local", "global_localizer": "ready in",
              "tracker": "listening on /radar/polar"}


def profile_path() -> Path:
    """The shipped Fast DDS profile (source tree or installed share directory)."""
    repo = Path(__file__).resolve().parents[2]  # radar_lidar_loc/ros/launching.py -> the source tree
    for cand in (repo / "config" / FASTDDS_PROFILE,
                 Path(sys.prefix) / "share" / "radar_lidar_loc" / "config" / FASTDDS_PROFILE):
        if cand.is_file():
            return cand
    raise RllError(f"Fast DDS profile {FASTDDS_PROFILE} not found: reinstall the package")


def use_large_message_profile() -> None:
    """Select the shipped Fast DDS profile in this process (before `rclpy.init`) unless the user
    chose a profile or another RMW. Radar scans are 1.5 MB: the default 512 KB shared-memory
    segment would send them as UDP fragments, which best-effort delivery loses."""
    if any(os.environ.get(v) for v in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")):
        return
    if os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") != "rmw_fastrtps_cpp":
        return
    os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile_path())


def ros_environment(domain_id: int | None = None) -> dict[str, str]:
    """Environment for node processes: loopback discovery, a domain id, the DDS profile, one thread
    for the networks and the search (`RLL_TORCH_THREADS`, read by `nn.weights.set_threads`)."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    # An explicit id wins, then the caller's own ROS_DOMAIN_ID (the Makefile and CI set one per run),
    # else a random one.
    if domain_id is None:
        domain_id = int(env["ROS_DOMAIN_ID"]) if env.get("ROS_DOMAIN_ID", "").isdigit() else random.randint(1, 100)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(profile_path()))
    env["PYTHONUNBUFFERED"] = "1"
    # One thread per node (OpenCV's since the networks run without torch), whatever the caller uses
    # for itself (`make` exports 2 for offline work): several nodes share the cores, and with two
    # threads each their workers spin against each other. Measured in the demo on 2 cores with
    # torch: the global localizer's verification took 3.3-4.9 s with 2 threads and 0.8 s with 1.
    env["RLL_TORCH_THREADS"] = "1"
    return env


_ROS_VARS = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE")


@contextlib.contextmanager
def ros_variables(env: dict[str, str]):
    """Use `env`'s ROS variables in this process too (call `rclpy.init` inside), so a benchmark
    or tool can talk to the nodes it started with `env`; restores the old values on exit."""
    old = {k: os.environ.get(k) for k in _ROS_VARS}
    os.environ.update({k: env[k] for k in _ROS_VARS if k in env})
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _take_sigint() -> None:
    """Child `preexec_fn`: SIGINT (how a ProcessGroup stops its processes cleanly) acts even when this
    process was started as a background job without job control, which ignores SIGINT (inherited)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class ProcessGroup:
    """Named child processes with log files; a context manager that always stops them."""

    def __init__(self, log_dir: Path, env: dict[str, str]) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = env
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: dict[str, object] = {}

    def start(self, name: str, args: list[str]) -> subprocess.Popen:
        # Appended: a process started again under its name (a restarted node) keeps its earlier log.
        log = open(self.log_dir / f"{name}.log", "a")
        self._logs[name] = log
        proc = subprocess.Popen(args, env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                                preexec_fn=_take_sigint)
        self.procs[name] = proc
        return proc

    def start_module(self, name: str, module: str, args: list[str]) -> subprocess.Popen:
        return self.start(name, [sys.executable, "-m", module, *args])

    def log_text(self, name: str) -> str:
        path = self.log_dir / f"{name}.log"
        return path.read_text(errors="replace") if path.is_file() else ""

    def wait_for_log(self, name: str, needle: str, timeout_s: float) -> None:
        """Wait until process `name` logs `needle`; fail if it exits or the time runs out."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if needle in self.log_text(name):
                return
            if self.procs[name].poll() is not None:
                raise RllError(f"{name} exited with code {self.procs[name].returncode} during start-up; "
                               f"see {self.log_dir / (name + '.log')}:\n{self.log_text(name)[-2000:]}")
            time.sleep(0.2)
        raise RllError(f"{name} did not log '{needle}' within {timeout_s:.0f} s; see {self.log_dir / (name + '.log')}")

    def check_alive(self) -> None:
        for name, p in self.procs.items():
            if p.poll() is not None and p.returncode not in (0, -signal.SIGINT):
                raise RllError(f"{name} died with code {p.returncode}; see {self.log_dir / (name + '.log')}")

    def interrupt(self, name: str, timeout_s: float = 10.0) -> int | None:
        """SIGINT one process (it shuts down cleanly) and wait for it."""
        p = self.procs[name]
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        return p.returncode

    def stop(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 8
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.terminate()
        for p in self.procs.values():
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for log in self._logs.values():
            log.close()  # type: ignore[attr-defined]

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
