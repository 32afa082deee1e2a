# Parameters of the `tracker` node (ros2 run radar_lidar_loc tracker --ros-args --params-file ...).
# Every field of TrackerNodeConfig / LocalizerConfig (radar_lidar_loc/tracking/localizer.py) can be
# set here; a bad value stops the node at start with a message naming the parameter.
tracker:
  ros__parameters:
    radar.layout: oxford          # oxford | azimuth_rows | mulran
    radar.azimuths: 400
    radar.range_bins: 3768
    radar.range_resolution_m: 0.0432
    radar.encoder_size: 5600
    radar.rotation_hz: 4.0
    time_jump_threshold_s: 1.0    # a stamp this far backwards is a time jump (reset), less is out of order
    map_dir: ""                   # "" = the map server's /map/local, asked for on /map/request; or read this map store
    base_to_radar_x: 0.0          # radar mounting on base_link (m, m, rad)
    base_to_radar_y: 0.0
    base_to_radar_yaw: 0.0
    publish_tf: false             # map -> odom TF (needs tf2_ros)
    global_pose_max_age_s: 2.0    # a /global_localization/pose older than this (vs the scan) is not used ...
    global_pose_max_carry_s: 60.0 # ... unless odometry carries it to the scan: then up to this
    global_localizer_service: /global_localizer/relocalize   # called while lost
    relocalize_min_interval_s: 1.0   # wall s between an answer and the next request (each costs a verification)
    odom_wait_s: 1.0              # wall s a scan waits for the /odom message after its stamp (then extrapolates)
    max_scan_age_s: 1.0           # a scan this far behind the newest /odom on arrival is dropped: the node is behind
    map_request.margin_m: 30.0    # ask for a new /map/local when the map a match reads + this is not in the window
    map_request.lookahead_s: 3.0  # centre the request this far ahead along the velocity (s)
    map_request.retry_s: 1.0      # repeat an unanswered request after this (wall s)
    localizer.method: shared_embedding      # shared_embedding | handcrafted | odometry_only
    localizer.weights: ""                   # "" = shipped radar_lidar_loc/nn/weights/tracking.pt
    localizer.motion_compensation: true
    localizer.doppler_beta_s: 0.049         # radar range shift per radial speed (s; Navtech CTS350-X), undone with the de-skew
                                            #   unless the tracking weights were trained without it (their record says)
    localizer.min_confidence: 0.1           # 1 - normalised entropy of the candidates; below: no update
    localizer.health.lost_after_failures: 3     # failed matches in a row -> lost
    localizer.health.lost_position_std_m: 5.0   # position std above this -> lost
    localizer.health.weak_ratio: 0.5            # a match below this x the running confidence baseline is weak (failed)
    localizer.failure_doubt_m: 1.5          # published covariance grows by this std (squared) per failed match in a row
    localizer.failure_doubt_deg: 2.0
    localizer.relocalization.every: 2           # while lost: scans between global-localization attempts
    localizer.verification.candidates: 15       # global hypotheses checked with the matcher (one per /global_localization/pose)
    localizer.verification.window_px: 320       # map window per checked place (px; 0 = matcher.anchor_px)
    localizer.verification.precomputed_px: 384  # windows embedded once per map store for the places (px; 0 = off)
    localizer.verification.ratio: 0.7           # a verified place needs confidence >= 0.5, or this x the running baseline if lower
    localizer.relocalization.confirmations: 2   # while lost: agreeing answers needed for a place outside the dead-reckoning gate
    localizer.relocalization.spacing_m: 4.0     #   taken at least this far apart
    localizer.health.probation_scans: 8         # after a relocalization: matches whose median confidence must hold up
    localizer.initial_std_m: 1.0            # /initialpose without covariance
    localizer.initial_std_deg: 2.0
    localizer.matcher.search_px: 12         # +-6 m at 0.5 m/px
    localizer.matcher.rotation_step_deg: 1.5
    localizer.matcher.rotation_steps: 4     # +-6 deg
    localizer.filter.gate_probability: 0.999
    localizer.radar_odometry.enabled: true          # scans without /odom: predicted by matching the previous scan
    localizer.radar_odometry.min_confidence: 0.1    #   a pair below this predicts with constant velocity instead
    localizer.radar_odometry.max_gap_s: 1.0         #   scans further apart are not paired
    localizer.radar_odometry.noise_floor_m: 0.05    #   per-pair std added to the match's (m, deg)
    localizer.radar_odometry.noise_floor_deg: 0.1
