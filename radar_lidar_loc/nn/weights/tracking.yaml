command: rll train tracking --out /tmp/recal/trk/tracking.pt --config /tmp/recal/ft.yaml --seeds 1 2 3
  4 --pairs 720 --epochs 3 --lr 5e-4 --init radar_lidar_loc/nn/weights/tracking.pt --map-store urban:1=/tmp/recal/maps/urban1/map
  --map-store riverside:1=/tmp/recal/maps/riverside1/map --map-store campus:1=/tmp/recal/maps/campus1/map
  --map-store urban:2=/tmp/recal/maps/urban2/map --map-store riverside:2=/tmp/recal/maps/riverside2/map
  --map-store campus:2=/tmp/recal/maps/campus2/map --map-store urban:3=/tmp/recal/maps/urban3/map --map-store
  riverside:3=/tmp/recal/maps/riverside3/map --map-store campus:3=/tmp/recal/maps/campus3/map --map-store
  urban:4=/tmp/recal/maps/urban4/map --map-store riverside:4=/tmp/recal/maps/riverside4/map --map-store
  campus:4=/tmp/recal/maps/campus4/map --force
git_head: a1526422707ba779ee0f8677b70fac5142658e14
config:
  presets:
  - urban
  - riverside
  - campus
  train_seeds:
  - 1
  - 2
  - 3
  - 4
  val_seeds:
  - 900
  train_pairs: 720
  val_pairs: 30
  epochs: 3
  cluster_radius_m: 25.0
  batch: 4
  lr: 0.0005
  lr_decay: 0.8
  alpha: 0.5
  max_speed_mps: 12.0
  doppler_beta_s: 0.049
  max_anchor_yaw_deg: 20.0
  offset_fraction: 0.92
  sample_seed: 0
  map_stores:
  - urban:1=/tmp/recal/maps/urban1/map
  - riverside:1=/tmp/recal/maps/riverside1/map
  - campus:1=/tmp/recal/maps/campus1/map
  - urban:2=/tmp/recal/maps/urban2/map
  - riverside:2=/tmp/recal/maps/riverside2/map
  - campus:2=/tmp/recal/maps/campus2/map
  - urban:3=/tmp/recal/maps/urban3/map
  - riverside:3=/tmp/recal/maps/riverside3/map
  - campus:3=/tmp/recal/maps/campus3/map
  - urban:4=/tmp/recal/maps/urban4/map
  - riverside:4=/tmp/recal/maps/riverside4/map
  - campus:4=/tmp/recal/maps/campus4/map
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
    peak_offset: true
init: radar_lidar_loc/nn/weights/tracking.pt
init_record:
  command: rll train tracking --out /tmp/ft2/tracking.pt --config /tmp/x/ft.yaml --seeds 1 2 3 4 --pairs
    720 --epochs 3 --lr 5e-4 --init radar_lidar_loc/nn/weights/tracking.pt --map-store urban:1=/tmp/bt/urban1/map
    --map-store riverside:1=/tmp/bt/riverside1/map --map-store campus:1=/tmp/bt/campus1/map --map-store
    urban:2=/tmp/bt/urban2/map --map-store riverside:2=/tmp/bt/riverside2/map --map-store campus:2=/tmp/bt/campus2/map
    --map-store urban:3=/tmp/bt/urban3/map --map-store riverside:3=/tmp/bt/riverside3/map --map-store
    campus:3=/tmp/bt/campus3/map --map-store urban:4=/tmp/bt/urban4/map --map-store riverside:4=/tmp/bt/riverside4/map
    --map-store campus:4=/tmp/bt/campus4/map --force
  git_head: c14e8c95cbdbd3267364b6e05987099fa4b88540
  config:
    presets:
    - urban
    - riverside
    - campus
    train_seeds:
    - 1
    - 2
    - 3
    - 4
    val_seeds:
    - 900
    train_pairs: 720
    val_pairs: 30
    epochs: 3
    cluster_radius_m: 25.0
    batch: 4
    lr: 0.0005
    lr_decay: 0.8
    alpha: 0.5
    max_speed_mps: 12.0
    doppler_beta_s: 0.049
    max_anchor_yaw_deg: 20.0
    offset_fraction: 0.92
    sample_seed: 0
    map_stores:
    - urban:1=/tmp/bt/urban1/map
    - riverside:1=/tmp/bt/riverside1/map
    - campus:1=/tmp/bt/campus1/map
    - urban:2=/tmp/bt/urban2/map
    - riverside:2=/tmp/bt/riverside2/map
    - campus:2=/tmp/bt/campus2/map
    - urban:3=/tmp/bt/urban3/map
    - riverside:3=/tmp/bt/riverside3/map
    - campus:3=/tmp/bt/campus3/map
    - urban:4=/tmp/bt/urban4/map
    - riverside:4=/tmp/bt/riverside4/map
    - campus:4=/tmp/bt/campus4/map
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
      peak_offset: true
  init: radar_lidar_loc/nn/weights/tracking.pt of 2026-12-13 (record in init_record)
  init_record:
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
  train_seeds:
  - 1
  - 2
  - 3
  - 4
  val_seeds:
  - 900
  eval_seeds_excluded: '>= 1000'
  validation:
  - rmse_translation_m: 0.30770549178123474
    rmse_rotation_deg: 0.20604628324508667
  - rmse_translation_m: 0.3914327919483185
    rmse_rotation_deg: 0.20404353737831116
  - rmse_translation_m: 0.20357710123062134
    rmse_rotation_deg: 0.18520933389663696
  - rmse_translation_m: 0.17474883794784546
    rmse_rotation_deg: 0.18058626353740692
  temperature: 0.05028096213936806
  wall_time_s: 830.1
  torch_threads: 1
  map_stores_made_by: 'for S in 1 2 3 4, W in urban riverside campus: rll simulate --world W --seed S
    --length-m 600 --out /tmp/bt/WS && rll build-map /tmp/bt/WS/map_session --out /tmp/bt/WS/map'
  config_file: '/tmp/x/ft.yaml held one line: doppler_beta_s: 0.049 (see config)'
  note: init_record, map_stores_made_by and config_file were added to this record after training (the
    trainer writes init_record itself since commit a0584c0); weights untouched
train_seeds:
- 1
- 2
- 3
- 4
val_seeds:
- 900
eval_seeds_excluded: '>= 1000'
validation:
- rmse_translation_m: 0.15704689919948578
  rmse_rotation_deg: 0.23277515172958374
- rmse_translation_m: 0.16826516389846802
  rmse_rotation_deg: 0.17729289829730988
- rmse_translation_m: 0.1517801135778427
  rmse_rotation_deg: 0.18046271800994873
- rmse_translation_m: 0.1645973026752472
  rmse_rotation_deg: 0.19698767364025116
temperature: 0.04997611418366432
wall_time_s: 930.7
torch_threads: 1
simulator:
  radar_model: 85c9a67ff074
  drive_model: bicycle-v1
  data_policy: 'trained and validated on the built-in simulator only (training seeds < 1000, validation
    seeds 900-999); the evaluation seeds (>= 1000) and the real Oxford sample are test data: no network
    was trained and no threshold tuned on them'
simulator_note: added to this record after training (the trainer of the commit above did not write it
  yet); the radar model is the one recalibrated on the real Oxford geometry (docs/sim-vs-real.md)
