"""The public Python API (docs/contracts.md §5): `from radar_lidar_loc import Localizer, MapStore,
Session`, the README's "Python API" example run verbatim on the real Oxford sample, and a wheel
(`pip install .`, not editable) that carries `rll` and the shipped weights."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, require_oxford, run_rll

from radar_lidar_loc.datasets.session import RadarFrame, Session
from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2, interpolate_poses
from radar_lidar_loc.tracking.localizer import Localizer, LocalizerConfig

PUBLIC = ["Localizer", "LocalizerConfig", "MapStore", "PolarScan", "Pose2", "Session", "TrackResult"]
COPY_IGNORE = shutil.ignore_patterns(".venv", ".git", "build", "install", "log", "runs", "__pycache__",
                                     "*.egg-info", ".pytest_cache", ".ruff_cache", ".mypy_cache", ".cache", "dist")


def _python(code: str, cwd: Path, python: str = sys.executable, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {"PATH": f"{Path(python).parent}:/usr/bin:/bin", "RLL_TORCH_THREADS": "1", "HOME": str(cwd)}
    res = subprocess.run([python, "-c", code], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, res.stderr[-4000:]
    return res


def readme_python_example() -> str:
    """The ```python block of the README's "Python API" section."""
    section = (REPO / "README.md").read_text().split("\n## Python API\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"^```python\n(.*?)^```", section, flags=re.S | re.M)
    assert len(blocks) == 1, "the README's Python API section must hold one ```python block"
    return blocks[0]


@pytest.fixture(scope="module")
def oxford_workdir(tmp_path_factory) -> Path:
    """A folder with sessions/oxford_sample and maps/oxford_sample, made as the README's sample block does."""
    root = tmp_path_factory.mktemp("python_api")
    res = run_rll("convert", "oxford", str(require_oxford()), "--out", str(root / "sessions/oxford_sample"))
    assert res.returncode == 0, res.stderr[-3000:]
    res = run_rll("build-map", str(root / "sessions/oxford_sample"), "--out", str(root / "maps/oxford_sample"),
                  "--no-progress")
    assert res.returncode == 0, res.stderr[-3000:]
    return root


def test_top_level_names_load_lazily_after_the_blas_setting(tmp_path):
    res = _python(
        "import os, sys\n"
        "os.environ.pop('OPENBLAS_NUM_THREADS', None)\n"
        "import radar_lidar_loc as r\n"
        "assert os.environ['OPENBLAS_NUM_THREADS'] == '1'\n"
        "light = not any(m in sys.modules for m in ('numpy', 'torch', 'rosbags'))\n"
        "from radar_lidar_loc import Localizer, MapStore, Session\n"
        "import radar_lidar_loc.tracking.localizer as tl, radar_lidar_loc.mapping.store as ms\n"
        "import radar_lidar_loc.datasets.session as ds\n"
        "assert Localizer is tl.Localizer and MapStore is ms.MapStore and Session is ds.Session\n"
        "print(light, sorted(r.__all__), all(n in dir(r) for n in r.__all__))\n"
        "try:\n    r.NoSuchName\nexcept AttributeError as e:\n    print('AttributeError', e)\n", tmp_path)
    assert res.stdout.splitlines()[0] == f"True {PUBLIC} True"
    assert "AttributeError" in res.stdout and "NoSuchName" in res.stdout


def test_session_iterates_its_radar_frames(oxford_workdir):
    with Session(oxford_workdir / "sessions/oxford_sample") as session:
        frames = list(session)
        assert [f.stamp_ns for f in frames] == [int(t) for t in session.radar_stamps()]
        assert len(frames) == len(session) == 11 and all(f.gt is not None for f in frames)


def test_process_rejects_what_is_not_a_radar_frame():
    loc = Localizer(None, LocalizerConfig(method="odometry_only"))
    assert loc.global_localizer is None  # nothing to localize on without a map
    scan = _tiny_scan()
    with pytest.raises(BadInputError, match="stamp_ns, scan and odom"):
        loc.process((0, scan, None))
    with pytest.raises(BadInputError, match="stamp_ns must be an integer"):
        loc.process(RadarFrame(0.5, scan, None, None))
    with pytest.raises(BadInputError, match="PolarScan"):
        loc.process(RadarFrame(0, np.zeros((4, 4)), None, None))
    with pytest.raises(BadInputError, match="frame.odom must be a Pose2"):
        loc.process(RadarFrame(0, scan, None, "east"))
    loc.set_initial_pose(Pose2(1.0, 2.0, 0.5))
    res = loc.process(RadarFrame(np.int64(1000), scan, None, (0.0, 0.0, 0.0)))  # a 3-sequence is a pose
    assert res is not None and res.stamp_ns == 1000 and res.pose.distance(Pose2(1.0, 2.0, 0.5)) < 1e-9


def _tiny_scan():
    from radar_lidar_loc.radar import PolarScan

    a = 8
    return PolarScan(np.zeros((a, 16), np.float32), np.arange(a, dtype=np.int64), (np.arange(a) * 700).astype(np.uint16))


def test_localizer_on_a_map_store_localizes_globally_by_default(oxford_workdir):
    from radar_lidar_loc.mapping.store import MapStore
    from radar_lidar_loc.place_recognition.localizer import GlobalLocalizer

    store = MapStore(oxford_workdir / "maps/oxford_sample")
    assert isinstance(Localizer(store, LocalizerConfig(method="odometry_only")).global_localizer, GlobalLocalizer)
    assert Localizer(store, LocalizerConfig(method="odometry_only"), global_localizer=None).global_localizer is None


@pytest.mark.slow
def test_readme_python_example_runs_verbatim_on_the_real_sample(oxford_workdir):
    code = readme_python_example()
    res = _python(code, oxford_workdir)
    rows = [line.split() for line in res.stdout.splitlines()]
    with Session(oxford_workdir / "sessions/oxford_sample") as session:
        gt_t, gt_p = session.ground_truth()
        stamps = session.radar_stamps()
    # Every scan gets a pose: place recognition finds the first one on the first scan.
    assert [int(r[0]) for r in rows] == [int(t) for t in stamps], res.stdout
    got = np.array([[float(r[i].split("=")[1]) for i in (2, 3, 4)] for r in rows])
    truth = interpolate_poses(gt_t - gt_t[0], gt_p, (stamps - gt_t[0]).astype(np.float64))
    err = np.hypot(*(got[:, :2] - truth[:, :2]).T)
    assert all(r[1] == "tracking" for r in rows), res.stdout
    assert err.max() < 1.0, err  # the README's figure: 0.23 m RMSE on this sample
    assert all(float(r[5].split("=")[1]) > 0 for r in rows)


@pytest.mark.slow
def test_wheel_installs_rll_and_the_shipped_weights(tmp_path):
    """`pip install .` as a wheel into a fresh virtual environment (not editable): the package and
    its weights come from the wheel, the dependencies from .venv (a .pth, added after the install
    so pip never sees the editable install there)."""
    src = tmp_path / "src"
    shutil.copytree(REPO, src, ignore=COPY_IGNORE)
    pip = [sys.executable, "-m", "pip"]
    build = subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-q", str(src), "-w", str(tmp_path / "dist")],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert build.returncode == 0, build.stderr[-3000:]
    wheel = next((tmp_path / "dist").glob("radar_lidar_loc-*.whl"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    inst = subprocess.run([*pip, "--python", str(python), "install", "--no-deps", "--no-index", "-q", str(wheel)],
                          capture_output=True, text=True, timeout=300)
    assert inst.returncode == 0, inst.stderr[-3000:]
    site = next((venv / "lib").glob("python3*/site-packages"))
    deps = [p for p in map(Path, sys.path) if p.name == "site-packages" and p.is_dir() and p != site]
    (site / "_rll_dependencies.pth").write_text("".join(f"{p}\n" for p in deps))

    out = _python("import radar_lidar_loc, radar_lidar_loc.nn.weights as w; from radar_lidar_loc import Localizer;"
                  "print(radar_lidar_loc.__file__); print(w.WEIGHTS_DIR)", tmp_path, str(python))
    module_file, weights_dir = map(Path, out.stdout.split())
    assert module_file.is_relative_to(site), f"{module_file}: the package must come from the wheel"
    assert weights_dir.is_relative_to(site)
    for name in ("tracking", "place_recognition"):
        assert all((weights_dir / f"{name}{ext}").is_file() for ext in (".pt", ".onnx", ".yaml")), name
    assert sorted(p.name for p in (site / "radar_lidar_loc/sim/presets").glob("*.yaml"))

    rll = venv / "bin" / "rll"
    env = {"PATH": f"{venv / 'bin'}:/usr/bin:/bin", "RLL_TORCH_THREADS": "1", "HOME": str(tmp_path)}
    res = subprocess.run([str(rll), "--help"], capture_output=True, text=True, timeout=60, env=env)
    assert res.returncode == 0 and "usage: rll" in res.stdout, res.stderr
    # One tiny evaluation on the wheel's tracking weights: 3 real Oxford scans, 2 pairs.
    scans = tmp_path / "scans"
    scans.mkdir()
    for png in sorted(require_oxford("radar").glob("*.png"))[:3]:
        os.symlink(png, scans / png.name)
    res = subprocess.run([str(rll), "eval", "radar-odometry", str(scans), "--gt",
                          str(require_oxford("gt", "radar_odometry.csv")), "--json", str(tmp_path / "ro.json")],
                         capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    doc = json.loads((tmp_path / "ro.json").read_text())
    assert len(doc["pairs"]) == 2 and all(p["used"] for p in doc["pairs"]), doc["pairs"]
    assert doc["median_translation_error_m"] < 0.5, doc  # README: 0.08 m median over the 10 pairs
