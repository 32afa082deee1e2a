command: rll train place-recognition --out /tmp/pr_train/place_recognition.pt --seeds
  1-2 --routes-per-world 2 --epochs 8 --cache /tmp/rll_pr_cache --force
git_commit: f04fa879854e050de72fe476fef15378f35213e7
created: 2026-12-13T03:49:07+0000
training_seconds: 720.5
sample_seconds: 101.7
train_worlds:
- preset: urban
  seed: 1
- preset: urban
  seed: 2
- preset: riverside
  seed: 1
- preset: riverside
  seed: 2
- preset: campus
  seed: 1
- preset: campus
  seed: 2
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
  val_seed: 900
  routes_per_world: 2
  val_routes_per_world: 1
  epochs: 8
  batch_places: 16
  routes_per_batch: 2
  lr: 0.002
  lr_decay: 0.88
  margin: 0.5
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
  loss: 0.41258
  val_recall_at_1:
    R2L: 49.46
    L2L: 100.0
    R2R: 89.25
  seconds: 179.4
- epoch: 2
  loss: 0.37646
  val_recall_at_1:
    R2L: 45.16
    L2L: 100.0
    R2R: 89.25
  seconds: 139.5
- epoch: 3
  loss: 0.35901
  val_recall_at_1:
    R2L: 39.78
    L2L: 100.0
    R2R: 92.47
  seconds: 110.5
- epoch: 4
  loss: 0.34746
  val_recall_at_1:
    R2L: 44.09
    L2L: 100.0
    R2R: 90.32
  seconds: 42.5
- epoch: 5
  loss: 0.33531
  val_recall_at_1:
    R2L: 41.94
    L2L: 100.0
    R2R: 87.1
  seconds: 32.7
- epoch: 6
  loss: 0.32717
  val_recall_at_1:
    R2L: 39.78
    L2L: 100.0
    R2R: 89.25
  seconds: 32.5
- epoch: 7
  loss: 0.31426
  val_recall_at_1:
    R2L: 49.46
    L2L: 100.0
    R2R: 88.17
  seconds: 35.3
- epoch: 8
  loss: 0.32218
  val_recall_at_1:
    R2L: 45.16
    L2L: 100.0
    R2R: 89.25
  seconds: 40.9
torch_threads: 1
weights_sha256_16: 86d94398660387c2
