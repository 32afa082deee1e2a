# Parameters of the `map_server` node (ros2 run radar_lidar_loc map_server --ros-args --params-file ...).
map_server:
  ros__parameters:
    map_dir: ""                  # map store built by `rll build-map` (required)
    window_size_m: 300.0         # side of the /map/local square (m); a tracker match reads 62 m around the radar
    window_resolution_m: 0.25    # /map/local cell size (m): the map store's own, as the tracker sees it from map_dir
    update_distance_m: 20.0      # re-publish /map/local after the centre moved this far (m)
    request_hold_s: 10.0         # after a /map/request, /radar_pose does not move the window for this long (wall s)
    full_map_resolution_m: 1.0   # /map cell size (m), rounded so whole cells fit a tile
    full_map_max_cells: 2048     # /map at most this many cells a side: a bigger map gets coarser cells
    cache_tiles: 64              # tiles kept in memory at most (0.25 m, 100 m tiles: ~0.2 MB each)
    frame_id: map                # frame of both grids; /radar_pose and /map/request must use it
