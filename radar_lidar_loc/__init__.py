"""radar_lidar_loc: localize a spinning radar on a lidar map built from an earlier drive.

The stable public API (docs/contracts.md §5) is `radar_lidar_loc.radar.PolarScan` and
`radar_lidar_loc.mapping.MapStore`; everything else may move.
"""

__version__ = "0.1.0"

# One BLAS thread unless the user says otherwise: on a small shared CPU, numpy's multi-threaded
# BLAS turns a 0.1 ms matrix-vector product (descriptor search) into 15 ms of thread contention.
# Must run before numpy is first imported, hence here.
import os as _os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
