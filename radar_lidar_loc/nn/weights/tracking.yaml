command: rll train tracking --out /tmp/trk/run/tracking.pt --force
git_head: 664735aedd5743a82dbc0a5d110adc32a4126cfe
config:
  presets:
  - urban
  - riverside
  - campus
  train_seeds:
  - 1
  - 2
  val_seeds:
  - 900
  train_pairs: 320
  val_pairs: 30
  epochs: 4
  cluster_radius_m: 25.0
  batch: 4
  lr: 0.002
  lr_decay: 0.8
  alpha: 0.5
  max_speed_mps: 12.0
  max_anchor_yaw_deg: 20.0
  offset_fraction: 0.92
  sample_seed: 0
  spec:
    out_channels: 4
    base_channels: 8
    levels: 3
  matcher:
    resolution_m: 0.5
    radar_px: 256
    fft_px: 256
    disc_radius_px: 112
    search_px: 12
    rotation_step_deg: 1.5
    rotation_steps: 4
    anchor_px: 384
    reanchor_distance_m: 16.0
    reanchor_yaw_deg: 20.0
train_seeds:
- 1
- 2
val_seeds:
- 900
eval_seeds_excluded: '>= 1000'
validation:
- rmse_translation_m: 4.614657878875732
  rmse_rotation_deg: 2.7960727214813232
- rmse_translation_m: 0.15803232789039612
  rmse_rotation_deg: 0.21413938701152802
- rmse_translation_m: 0.20921428501605988
  rmse_rotation_deg: 0.24815259873867035
- rmse_translation_m: 0.22381959855556488
  rmse_rotation_deg: 0.15898264944553375
- rmse_translation_m: 0.1891573965549469
  rmse_rotation_deg: 0.2649277150630951
temperature: 0.050281453877687454
wall_time_s: 1414.7
torch_threads: 1
