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
