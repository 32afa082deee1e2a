command: rll train place-recognition --out /tmp/recal/pr/place_recognition.pt --seeds 1-6 --extra-worlds
  urban:7-10 --routes-per-world 2 --epochs 6 --lr 5e-4 --init radar_lidar_loc/nn/weights/place_recognition.pt
  --cache /tmp/recal/pr_cache --force
git_commit: a1526422707ba779ee0f8677b70fac5142658e14
created: 2026-12-18T04:14:40+0000
training_seconds: 1857.1
sample_seconds: 473.0
train_worlds:
- preset: urban
  seed: 1
- preset: urban
  seed: 2
- preset: urban
  seed: 3
- preset: urban
  seed: 4
- preset: urban
  seed: 5
- preset: urban
  seed: 6
- preset: riverside
  seed: 1
- preset: riverside
  seed: 2
- preset: riverside
  seed: 3
- preset: riverside
  seed: 4
- preset: riverside
  seed: 5
- preset: riverside
  seed: 6
- preset: campus
  seed: 1
- preset: campus
  seed: 2
- preset: campus
  seed: 3
- preset: campus
  seed: 4
- preset: campus
  seed: 5
- preset: campus
  seed: 6
- preset: urban
  seed: 7
- preset: urban
  seed: 8
- preset: urban
  seed: 9
- preset: urban
  seed: 10
validation_worlds:
- preset: urban
  seed: 900
- preset: riverside
  seed: 900
- preset: campus
  seed: 900
evaluation_seeds: 1000 and above (never used in training)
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
  - 5
  - 6
  val_seed: 900
  routes_per_world: 2
  val_routes_per_world: 1
  epochs: 6
  batch_places: 16
  routes_per_batch: 2
  lr: 0.0005
  lr_decay: 0.88
  margin: 0.5
  hard_negative_fraction: 1.0
  base_channels: 16
  seed: 0
  workers: 2
  samples:
    rings: 40
    sectors: 120
    max_range_m: 80.0
    route_radius_m: 155.0
    scan_spacing_m: 5.0
    submap_radius_m: 80.0
    place_spacing_m: 5.0
    places_span_m: 75.0
    positive_radius_m: 1.5
    positive_yaw_deg: 10.0
    reverse_fraction: 0.2
    negative_min_m: 5.0
    voxel_m: 0.5
    height_band_m:
    - 0.3
    - 3.0
    min_points: 3
    inner_rings_zeroed: 2
    radar_range_bins: 1900
init:
  path: radar_lidar_loc/nn/weights/place_recognition.pt
  weights_sha256_16: 6b49877184f25bbc
init_record:
  command: rll train place-recognition --out /tmp/pr6/place_recognition.pt --seeds 1-6 --extra-worlds
    urban:7-10 --routes-per-world 2 --epochs 14 --cache /tmp/pr_cache --force
  git_commit: 5794886c82fccf7d4a4ac24a84c1af09306bc758
  note: git_commit was read when training ended (fixed since); training started at 429abef, and the training,
    simulator and network code is the same in both commits.
  created: 2026-12-15T05:19:09+0000
  training_seconds: 2200.2
  sample_seconds: 469.8
  train_worlds:
  - preset: urban
    seed: 1
  - preset: urban
    seed: 2
  - preset: urban
    seed: 3
  - preset: urban
    seed: 4
  - preset: urban
    seed: 5
  - preset: urban
    seed: 6
  - preset: riverside
    seed: 1
  - preset: riverside
    seed: 2
  - preset: riverside
    seed: 3
  - preset: riverside
    seed: 4
  - preset: riverside
    seed: 5
  - preset: riverside
    seed: 6
  - preset: campus
    seed: 1
  - preset: campus
    seed: 2
  - preset: campus
    seed: 3
  - preset: campus
    seed: 4
  - preset: campus
    seed: 5
  - preset: campus
    seed: 6
  - preset: urban
    seed: 7
  - preset: urban
    seed: 8
  - preset: urban
    seed: 9
  - preset: urban
    seed: 10
  validation_worlds:
  - preset: urban
    seed: 900
  - preset: riverside
    seed: 900
  - preset: campus
    seed: 900
  evaluation_seeds: 1000 and above (never used in training)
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
    - 5
    - 6
    val_seed: 900
    routes_per_world: 2
    val_routes_per_world: 1
    epochs: 14
    batch_places: 16
    routes_per_batch: 2
    lr: 0.002
    lr_decay: 0.88
    margin: 0.5
    hard_negative_fraction: 1.0
    seed: 0
    workers: 2
    samples:
      rings: 40
      sectors: 120
      max_range_m: 80.0
      route_radius_m: 155.0
      scan_spacing_m: 5.0
      submap_radius_m: 80.0
      place_spacing_m: 5.0
      places_span_m: 75.0
      positive_radius_m: 1.5
      positive_yaw_deg: 10.0
      reverse_fraction: 0.2
      negative_min_m: 5.0
      voxel_m: 0.5
      height_band_m:
      - 0.3
      - 3.0
      min_points: 3
      inner_rings_zeroed: 2
      radar_range_bins: 1900
  epochs:
  - epoch: 1
    loss: 0.34686
    val_recall_at_1:
      R2L: 49.46
      L2L: 100.0
      R2R: 87.1
    seconds: 115.9
  - epoch: 2
    loss: 0.30965
    val_recall_at_1:
      R2L: 52.69
      L2L: 100.0
      R2R: 88.17
    seconds: 117.0
  - epoch: 3
    loss: 0.29584
    val_recall_at_1:
      R2L: 60.22
      L2L: 98.92
      R2R: 86.02
    seconds: 116.2
  - epoch: 4
    loss: 0.28177
    val_recall_at_1:
      R2L: 65.59
      L2L: 100.0
      R2R: 89.25
    seconds: 193.9
  - epoch: 5
    loss: 0.2736
    val_recall_at_1:
      R2L: 62.37
      L2L: 100.0
      R2R: 87.1
    seconds: 118.0
  - epoch: 6
    loss: 0.26529
    val_recall_at_1:
      R2L: 62.37
      L2L: 98.92
      R2R: 88.17
    seconds: 118.5
  - epoch: 7
    loss: 0.25625
    val_recall_at_1:
      R2L: 69.89
      L2L: 100.0
      R2R: 91.4
    seconds: 115.7
  - epoch: 8
    loss: 0.25079
    val_recall_at_1:
      R2L: 67.74
      L2L: 100.0
      R2R: 90.32
    seconds: 118.2
  - epoch: 9
    loss: 0.24481
    val_recall_at_1:
      R2L: 69.89
      L2L: 100.0
      R2R: 92.47
    seconds: 123.1
  - epoch: 10
    loss: 0.24332
    val_recall_at_1:
      R2L: 67.74
      L2L: 100.0
      R2R: 91.4
    seconds: 123.5
  - epoch: 11
    loss: 0.23456
    val_recall_at_1:
      R2L: 70.97
      L2L: 100.0
      R2R: 91.4
    seconds: 114.6
  - epoch: 12
    loss: 0.23032
    val_recall_at_1:
      R2L: 70.97
      L2L: 100.0
      R2R: 92.47
    seconds: 117.5
  - epoch: 13
    loss: 0.22693
    val_recall_at_1:
      R2L: 67.74
      L2L: 100.0
      R2R: 91.4
    seconds: 118.1
  - epoch: 14
    loss: 0.22619
    val_recall_at_1:
      R2L: 68.82
      L2L: 100.0
      R2R: 90.32
    seconds: 117.5
  torch_threads: 1
  weights_sha256_16: 6b49877184f25bbc
epochs:
- epoch: 1
  loss: 0.22253
  val_recall_at_1:
    R2L: 74.19
    L2L: 100.0
    R2R: 89.25
  seconds: 164.5
- epoch: 2
  loss: 0.21543
  val_recall_at_1:
    R2L: 75.27
    L2L: 100.0
    R2R: 89.25
  seconds: 258.4
- epoch: 3
  loss: 0.20951
  val_recall_at_1:
    R2L: 76.34
    L2L: 100.0
    R2R: 91.4
  seconds: 341.3
- epoch: 4
  loss: 0.20431
  val_recall_at_1:
    R2L: 77.42
    L2L: 100.0
    R2R: 90.32
  seconds: 164.9
- epoch: 5
  loss: 0.20368
  val_recall_at_1:
    R2L: 75.27
    L2L: 100.0
    R2R: 90.32
  seconds: 229.5
- epoch: 6
  loss: 0.19744
  val_recall_at_1:
    R2L: 75.27
    L2L: 100.0
    R2R: 89.25
  seconds: 224.2
torch_threads: 1
weights_sha256_16: e3cbddce3009af10
simulator:
  radar_model: 85c9a67ff074
  drive_model: bicycle-v1
  data_policy: 'trained and validated on the built-in simulator only (training seeds < 1000, validation
    seeds 900-999); the evaluation seeds (>= 1000) and the real Oxford sample are test data: no network
    was trained and no threshold tuned on them'
simulator_note: added to this record after training (the trainer of the commit above did not write it
  yet); the radar model is the one recalibrated on the real Oxford geometry (docs/sim-vs-real.md)
