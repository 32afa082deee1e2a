"""Which map window the tracker needs next from the map server, and when to ask again.

The tracker's map, when it has no map store of its own, is the latest `/map/local` window of the
map server: an axis-aligned square around the centre last asked for. A match reads the map within
`need_radius_m` of the radar (the matcher's scored disc plus its search). `MapRequester` says
when the window no longer holds that disc plus a `margin_m` around the pose where the map is
needed (the tracked pose, or before tracking the initial or global pose), and where to centre the
next one: ahead of the vehicle along its velocity, so one window lasts. A request that is not
answered is repeated every `retry_s` (wall time) until a window covers the place: a map server
that starts late, or dies and comes back, is asked again.

Frames: map frame, metres; velocities in base_link (vx, vy m/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2


@dataclass
class MapRequestConfig:
    """When and where the tracker asks the map server for a window (node parameters `map_request.*`).

    margin_m: ask for a new window once the map a match needs plus this margin (m) is no longer
      inside the current one; lookahead_s: centre the request this far ahead (s of travel at the
      current velocity, at most margin_m); retry_s: wall seconds between requests while waiting.
    """

    margin_m: float = 30.0
    lookahead_s: float = 3.0
    retry_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("margin_m", "lookahead_s", "retry_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise BadInputError(f"parameter 'map_request.{name}' must be >= 0, got {v}")
        if self.retry_s <= 0:
            raise BadInputError(f"parameter 'map_request.retry_s' must be > 0, got {self.retry_s}")


class MapRequester:
    """Decides the `/map/request` points (module docstring); holds no ROS objects."""

    def __init__(self, cfg: MapRequestConfig, need_radius_m: float) -> None:
        self.cfg = cfg
        self.need_radius_m = float(need_radius_m)
        self.requests = 0
        self._last_request_s = -math.inf
        self.waiting_since_s: float | None = None  # wall s since the map has not covered the need
        self.last_centre: tuple[float, float] | None = None

    def covered(self, map_source, where: Pose2, margin_m: float) -> bool:
        """Whether `map_source` (None = no map yet) holds the map within need_radius_m + margin_m of
        `where`; a source without `covers` (a whole map store) always does."""
        if map_source is None:
            return False
        covers = getattr(map_source, "covers", None)
        return covers is None or bool(covers(where.x, where.y, self.need_radius_m + margin_m))

    def request(self, now_s: float, map_source, where: Pose2 | None,
                velocity: tuple[float, float, float] | None = None) -> tuple[float, float] | None:
        """The centre (x, y) to ask for now, or None (covered, nothing to ask about, or asked less
        than retry_s ago). `where`: base_link's pose where the map is needed (the
        margin absorbs the radar's mounting offset); `velocity`: base_link's
        (vx, vy, wz) for the look-ahead (None = none)."""
        if where is None:
            return None
        if self.covered(map_source, where, self.cfg.margin_m):
            self.waiting_since_s = None
            return None
        if self.covered(map_source, where, 0.0):
            self.waiting_since_s = None  # still usable: the next window is asked for ahead of need
        elif self.waiting_since_s is None:
            self.waiting_since_s = now_s
        if now_s - self._last_request_s < self.cfg.retry_s:
            return None
        ahead = 0.0
        vx = vy = 0.0
        if velocity is not None:
            vx, vy = float(velocity[0]), float(velocity[1])
            ahead = min(math.hypot(vx, vy) * self.cfg.lookahead_s, self.cfg.margin_m)
        if ahead > 0:
            heading = where.yaw + math.atan2(vy, vx)
            centre = (where.x + ahead * math.cos(heading), where.y + ahead * math.sin(heading))
        else:
            centre = (where.x, where.y)
        self._last_request_s = now_s
        self.requests += 1
        self.last_centre = centre
        return centre

    def waiting_s(self, now_s: float) -> float:
        """Wall seconds the map has not covered where it is needed (0 when it does)."""
        return 0.0 if self.waiting_since_s is None else now_s - self.waiting_since_s
