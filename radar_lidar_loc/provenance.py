"""Which code produced a result: the git commit of the checkout the package runs from."""

from __future__ import annotations

import subprocess
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parents[1]


def git_commit() -> str:
    """HEAD of the checkout holding this package, with "-dirty" when tracked files are modified;
    "unknown" when it is not a git checkout (an installed package) or git is missing."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=PACKAGE_ROOT, capture_output=True, text=True,
                              timeout=10, check=False).stdout.strip()
        if not head:
            return "unknown"
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--"], cwd=PACKAGE_ROOT, capture_output=True,
                               timeout=10, check=False).returncode == 1
        return head + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


# What every weights record says about its data (issue: the real sample is test data).
DATA_POLICY = ("trained and validated on the built-in simulator only (training seeds < 1000, validation seeds "
               "900-999); the evaluation seeds (>= 1000) and the real Oxford sample are test data: no network "
               "was trained and no threshold tuned on them")


def simulator_provenance() -> dict:
    """The simulator a network was trained on, for its weights record: the radar model's and the
    drive model's fingerprints (the caches of simulated data are keyed by the same) and the data
    policy."""
    from radar_lidar_loc.sim.drives import DRIVE_MODEL
    from radar_lidar_loc.sim.radar_model import radar_model_fingerprint

    return {"radar_model": radar_model_fingerprint(), "drive_model": DRIVE_MODEL, "data_policy": DATA_POLICY}
