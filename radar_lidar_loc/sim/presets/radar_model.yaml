# Radar model parameters read by radar_lidar_loc.sim.radar_model (see docs/simulator.md).
# gain_db, noise_db, noise_near_db, span_db, range_exponent are fitted by
# scripts/calibrate_radar.py against the real Oxford sample; the rest are set by hand.
# Fit (then looks set to 1 by hand; test_calibration.py: p50 +0%, p90 -17%, p99 -4%, 40% zero bins, range-profile corr 0.90): real p50 0.0235 p90 0.1137 p99 0.2902 zero 0.35
# Surface returns stand 24.8 dB above the noise.
mount_height_m: 1.9
beam_azimuth_fwhm_deg: 1.8
elevation_fwhm_deg: 1.8
fill_in_min_deg: -25.0
fill_in_level: 1.0
sample_step_bins: 6
range_exponent: 1.504
gain_db: 61.078
noise_db: -1.334
noise_near_db: 7.1
noise_decay_m: 100.0
span_db: 87.906
looks: 1
saturation: 0.42
max_output: 0.5333
range_smooth_samples: 0.7
skirt_db: -38.0
skirt_length_m: 8.0
azimuth_sidelobe_db: -25.0
azimuth_sidelobe_offset: 4
ring_db: 8.0
ring_range_m: 0.9
ring_width_m: 0.5
ghost_double_bounce_db: -22.0
ghost_mirror_db: -12.0
ground_grazing_exp: 1.5
ground_db: -20.0
texture_db: 6.0
diffuse_floor: 0.15
near_fade_m: 8.0
penetration_m: 0.4
doppler_beta: 0.049
