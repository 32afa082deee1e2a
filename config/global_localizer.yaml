# Parameters of the `global_localizer` node
# (ros2 run radar_lidar_loc global_localizer --ros-args --params-file config/global_localizer.yaml -p map_dir:=MAP)
global_localizer:
  ros__parameters:
    map_dir: ""                  # map store directory (required)
    weights: ""                   # place-recognition weights; "" = shipped radar_lidar_loc/nn/weights/place_recognition.pt
    radar.layout: oxford          # oxford | azimuth_rows | mulran
    radar.azimuths: 400
    radar.range_bins: 3768
    radar.range_resolution_m: 0.0432
    radar.encoder_size: 5600
    radar.rotation_hz: 4.0
    base_to_radar_x: 0.0          # radar pose in base_link (m, m, rad)
    base_to_radar_y: 0.0
    base_to_radar_yaw: 0.0
    retry_until_confident: true   # after an unconfident answer, retry on each following scan
    verify: true                  # check the top candidates with the tracking matcher; publish only a verified place
    tracking.weights: ""                      # tracking-net weights for the check; "" = shipped nn/weights/tracking.pt
    tracking.verification.candidates: 15      # distinct places checked (~0.04 s each); <= localizer.top_k
    tracking.verification.window_px: 320      # map window per checked place (px; 0 = the matcher's anchor_px)
    tracking.verification.precomputed_px: 384 # windows embedded once per map for the places (px; 0 = off)
                                              # tracking.*: the tracker's localizer.* settings (same verification)
    localizer.top_k: 40                       # candidates from the descriptor search (the verified places come from these)
    localizer.max_descriptor_distance: 0.6    # best match farther than this: not confident
    localizer.max_ratio: 0.95                 # best / best-elsewhere distance ratio must be below this
    localizer.separation_m: 10.0              # "elsewhere" = at least this far from the best match
    localizer.sigma_xy_m: 1.5                 # std of a confident answer (+ spread of close candidates)
    localizer.sigma_yaw_deg: 3.0
    localizer.softmax_temperature: 0.02
    localizer.unconfident_sigma_xy_m: 100.0
    localizer.unconfident_sigma_yaw_deg: 180.0
    localizer.search: auto                    # keyframe descriptor search: auto | exact | approximate (FAISS, pip install faiss-cpu)
    localizer.approximate_min_keyframes: 10000  # auto: the approximate search from this many keyframes (20 km at 2 m) on
    localizer.approximate_rerank: 200         # approximate candidates re-ranked by their exact distance
    use_sequence: true                        # with /odom: answer from the latest scans linked by odometry once there are enough
    sequence.scans: 12                        # scans in a sequence ...
    sequence.step: 3                          # ... every 3rd (12 x 3 at 4 Hz: the last 8.25 s)
    sequence.candidates: 50                   # top candidates of the newest scan scored by the sequence
    sequence.match_radius_m: 3.0              # an earlier scan counts at the keyframe nearest its predicted place, if this close
    sequence.max_ratio: 0.9                   # best / best-elsewhere mean distance bound for a confident sequence answer
