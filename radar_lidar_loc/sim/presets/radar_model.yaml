# Radar model parameters read by radar_lidar_loc.sim.radar_model (see docs/simulator.md and
# docs/sim-vs-real.md). These are fitted by scripts/calibrate_radar.py (the simulator's radar
# rendered on the real Oxford sample's lidar at its real radar poses, against its real radar
# scans); the rest are set by hand:
# gain_db, noise_db, noise_near_db, noise_decay_m, span_db, range_exponent, near_fade_m,
# beam_azimuth_fwhm_deg, skirt_db, skirt_length_m, fill_in_level, penetration_m, ghost_mirror_db
# Fit in three rounds from the parameters of commit c57ff5b (docs/sim-vs-real.md): BEV correlation
# 0.302 -> 0.399, loss 32.5 -> 11.2 (the last round: 0.341 -> 0.399, 23.7 -> 11.3).
# Surface returns stand 32.0 dB above the noise.
mount_height_m: 1.9
beam_azimuth_fwhm_deg: 1.984
elevation_fwhm_deg: 1.8
fill_in_min_deg: -25.0
fill_in_level: 0.05
sample_step_bins: 6
range_exponent: 0.976
gain_db: 65.029
noise_db: 0.567
noise_near_db: 1.412
noise_decay_m: 354.02
span_db: 90.534
looks: 1
saturation: 0.42
max_output: 0.5333
range_smooth_samples: 0.7
skirt_db: -48.159
skirt_length_m: 60.0
azimuth_sidelobe_db: -25.0
azimuth_sidelobe_offset: 4
ring_db: 8.0
ring_range_m: 0.9
ring_width_m: 0.5
ghost_double_bounce_db: -22.0
ghost_mirror_db: -27.072
ground_grazing_exp: 1.5
ground_db: -20.0
texture_db: 6.0
diffuse_floor: 0.15
near_fade_m: 19.052
penetration_m: 2.406
doppler_beta: 0.049
