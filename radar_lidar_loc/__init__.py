"""radar_lidar_loc: localize a spinning radar on a lidar map built from an earlier drive.

The stable public API (DESIGN.md contract 5) is `radar_lidar_loc.radar.PolarScan` and
`radar_lidar_loc.mapping.MapStore`; everything else may move.
"""

__version__ = "0.1.0"
