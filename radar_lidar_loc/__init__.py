"""radar_lidar_loc: localize a spinning radar on a lidar map built from an earlier drive.

The stable public API (docs/contracts.md §5), importable from here:

    from radar_lidar_loc import Localizer, MapStore, Session

    session = Session("sessions/query")                     # a session bag (rll simulate / rll convert)
    loc = Localizer(MapStore("maps/town"), base_to_radar=session.info.base_to_radar)
    for frame in session:
        result = loc.process(frame)                          # TrackResult, or None before the first pose

also `LocalizerConfig`, `TrackResult`, `PolarScan` and `Pose2`; everything else may move. The names
are loaded on first use (PEP 562), so `import radar_lidar_loc` stays light (no numpy, no torch).
"""

__version__ = "0.1.0"

# One BLAS thread unless the user says otherwise: on a small shared CPU, numpy's multi-threaded
# BLAS turns a 0.1 ms matrix-vector product (descriptor search) into 15 ms of thread contention.
# Must run before numpy is first imported, hence here.
import os as _os
from typing import TYPE_CHECKING

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

# public name -> the module that defines it
_PUBLIC = {
    "Localizer": "radar_lidar_loc.tracking.localizer",
    "LocalizerConfig": "radar_lidar_loc.tracking.localizer",
    "TrackResult": "radar_lidar_loc.tracking.localizer",
    "MapStore": "radar_lidar_loc.mapping.store",
    "Session": "radar_lidar_loc.datasets.session",
    "PolarScan": "radar_lidar_loc.radar",
    "Pose2": "radar_lidar_loc.geometry",
}

__all__ = ["Localizer", "LocalizerConfig", "MapStore", "PolarScan", "Pose2", "Session", "TrackResult"]

if TYPE_CHECKING:  # what type checkers and IDEs see; at run time `__getattr__` loads them
    from radar_lidar_loc.datasets.session import Session
    from radar_lidar_loc.geometry import Pose2
    from radar_lidar_loc.mapping.store import MapStore
    from radar_lidar_loc.radar import PolarScan
    from radar_lidar_loc.tracking.localizer import Localizer, LocalizerConfig, TrackResult


def __getattr__(name: str):
    # Imported on first use: the BLAS setting above must come before numpy, and a CLI start
    # (`rll --help`) must not pay for torch.
    if name in _PUBLIC:
        import importlib

        value = getattr(importlib.import_module(_PUBLIC[name]), name)
        globals()[name] = value  # later look-ups skip this function
        return value
    raise AttributeError(f"module 'radar_lidar_loc' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_PUBLIC))
