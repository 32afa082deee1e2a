command: rll train place-recognition --out /tmp/pr_train4/place_recognition.pt --seeds
  1-4 --routes-per-world 2 --epochs 12 --cache /tmp/rll_pr_cache --force
git_commit: 7681ec6bb663f14d760722c16fd02ccfb739bf03
created: 2026-12-13T04:20:44+0000
training_seconds: 1016.2
sample_seconds: 78.4
train_worlds:
- preset: urban
  seed: 1
- preset: urban
  seed: 2
- preset: urban
  seed: 3
- preset: urban
  seed: 4
- preset: riverside
  seed: 1
- preset: riverside
  seed: 2
- preset: riverside
  seed: 3
- preset: riverside
  seed: 4
- preset: campus
  seed: 1
- preset: campus
  seed: 2
- preset: campus
  seed: 3
- preset: campus
  seed: 4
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
  val_seed: 900
  routes_per_world: 2
  val_routes_per_world: 1
  epochs: 12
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
  loss: 0.35247
  val_recall_at_1:
    R2L: 47.31
    L2L: 100.0
    R2R: 91.4
  seconds: 57.8
- epoch: 2
  loss: 0.30817
  val_recall_at_1:
    R2L: 50.54
    L2L: 100.0
    R2R: 88.17
  seconds: 70.4
- epoch: 3
  loss: 0.29577
  val_recall_at_1:
    R2L: 48.39
    L2L: 100.0
    R2R: 90.32
  seconds: 71.8
- epoch: 4
  loss: 0.28232
  val_recall_at_1:
    R2L: 48.39
    L2L: 100.0
    R2R: 90.32
  seconds: 112.3
- epoch: 5
  loss: 0.27296
  val_recall_at_1:
    R2L: 47.31
    L2L: 100.0
    R2R: 89.25
  seconds: 76.3
- epoch: 6
  loss: 0.26528
  val_recall_at_1:
    R2L: 61.29
    L2L: 100.0
    R2R: 92.47
  seconds: 82.3
- epoch: 7
  loss: 0.26034
  val_recall_at_1:
    R2L: 58.06
    L2L: 100.0
    R2R: 89.25
  seconds: 72.1
- epoch: 8
  loss: 0.25125
  val_recall_at_1:
    R2L: 54.84
    L2L: 100.0
    R2R: 87.1
  seconds: 85.7
- epoch: 9
  loss: 0.24771
  val_recall_at_1:
    R2L: 61.29
    L2L: 100.0
    R2R: 87.1
  seconds: 109.3
- epoch: 10
  loss: 0.24341
  val_recall_at_1:
    R2L: 59.14
    L2L: 100.0
    R2R: 91.4
  seconds: 65.9
- epoch: 11
  loss: 0.23689
  val_recall_at_1:
    R2L: 62.37
    L2L: 100.0
    R2R: 90.32
  seconds: 64.4
- epoch: 12
  loss: 0.23552
  val_recall_at_1:
    R2L: 67.74
    L2L: 100.0
    R2R: 89.25
  seconds: 67.0
torch_threads: 1
weights_sha256_16: 905594a7aeb43b26
