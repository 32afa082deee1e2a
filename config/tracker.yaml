# Parameters of the `tracker` node (ros2 run radar_lidar_loc tracker --ros-args --params-file ...).
tracker:
  ros__parameters:
    radar.layout: oxford          # oxford | azimuth_rows | mulran
    radar.azimuths: 400
    radar.range_bins: 3768
    radar.range_resolution_m: 0.0432
    radar.encoder_size: 5600
    radar.rotation_hz: 4.0
    time_jump_threshold_s: 1.0    # a stamp this far backwards is a time jump (reset), less is out of order
