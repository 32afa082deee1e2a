"""mapping: build map stores from sessions (`build_map`), open them (`MapStore`), keyframe submaps."""

from radar_lidar_loc.mapping.store import GridWindow, KeyframeData, MapStore

__all__ = ["GridWindow", "KeyframeData", "MapStore", "build_map", "MapBuildConfig"]


def __getattr__(name: str):
    # build pulls in the session reader (rosbags); import it only when asked for.
    if name in ("build_map", "MapBuildConfig"):
        from radar_lidar_loc.mapping import build

        return getattr(build, name)
    raise AttributeError(name)
