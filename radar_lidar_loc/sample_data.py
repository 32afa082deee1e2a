"""Where the real Oxford Radar RobotCar sample lives: 11 radar scans, 257 Velodyne sweeps, ground
truth (Barnes et al., ICRA 2020, CC BY-NC-SA 4.0). It is test and benchmark data only: read in
place beside the checkout (`../shared/data/oxford-radar-sample`, or `RLL_OXFORD_SAMPLE`), never
copied into the repository, never trained or tuned on."""

from __future__ import annotations

import os
from pathlib import Path

from radar_lidar_loc.errors import BadInputError

OXFORD_SAMPLE = Path(os.environ.get("RLL_OXFORD_SAMPLE")
                     or Path(__file__).resolve().parents[1].parent / "shared" / "data" / "oxford-radar-sample")


def oxford_sample(*parts: str) -> Path:
    """`OXFORD_SAMPLE / parts`; `BadInputError` naming the path when it is not there."""
    path = OXFORD_SAMPLE.joinpath(*parts)
    if not path.exists():
        raise BadInputError(f"the real Oxford sample is missing at {path}: put the dataset's sample folder "
                            "there (../shared/data/oxford-radar-sample beside the checkout) or set RLL_OXFORD_SAMPLE")
    return path
