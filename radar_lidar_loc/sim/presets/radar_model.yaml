# Radar model parameters read by radar_lidar_loc.sim.radar_model (see docs/simulator.md).
# gain_db, noise_db, noise_near_db, span_db are fitted by
# scripts/calibrate_radar.py against the real Oxford sample; the rest are set by hand.
# Fit: real {'p50': 0.0235, 'p90': 0.1137, 'p99': 0.2902, 'azimuth_cv': 0.4783}, simulated {'p50': 0.0235, 'p90': 0.1373, 'p99': 0.4353, 'azimuth_cv': 0.2039}
mount_height_m: 1.9
beam_azimuth_fwhm_deg: 1.8
elevation_fwhm_deg: 1.8
fill_in_min_deg: -25.0
fill_in_level: 1.0
slab_edges_deg:
- -25.0
- -14.0
- -8.0
- -4.5
- -2.5
- -1.2
- -0.4
- 0.4
- 1.2
- 2.5
- 5.0
sample_step_bins: 6
range_exponent: 2.0
gain_db: 101.387
noise_db: 0.057
noise_near_db: -6.237
noise_decay_m: 40.0
floor_db: 0.0
span_db: 120.0
saturation: 0.75
range_psf_sigma_bins: 2.5
range_sidelobe_db: -28.0
azimuth_sidelobe_db: -27.0
azimuth_sidelobe_offset: 4
ring_db: 22.0
ring_range_m: 0.9
ring_width_m: 0.6
ghost_double_bounce_db: -22.0
ghost_mirror_db: -12.0
ground_grazing_exp: 1.5
doppler_beta: 0.049
