command: rll train place-recognition --out /tmp/pr_train3/place_recognition.pt --seeds
  1-2 --routes-per-world 2 --epochs 12 --cache /tmp/rll_pr_cache --force
git_commit: aa9b558627dbe86bb6bfd3a8869249feaddb5f1a
created: 2026-12-13T04:01:20+0000
training_seconds: 396.7
sample_seconds: 33.0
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
  loss: 0.37468
  val_recall_at_1:
    R2L: 37.63
    L2L: 100.0
    R2R: 82.8
  seconds: 31.3
- epoch: 2
  loss: 0.33332
  val_recall_at_1:
    R2L: 39.78
    L2L: 100.0
    R2R: 92.47
  seconds: 28.0
- epoch: 3
  loss: 0.31615
  val_recall_at_1:
    R2L: 45.16
    L2L: 100.0
    R2R: 87.1
  seconds: 27.3
- epoch: 4
  loss: 0.30082
  val_recall_at_1:
    R2L: 45.16
    L2L: 100.0
    R2R: 89.25
  seconds: 26.2
- epoch: 5
  loss: 0.29585
  val_recall_at_1:
    R2L: 47.31
    L2L: 100.0
    R2R: 89.25
  seconds: 33.8
- epoch: 6
  loss: 0.29114
  val_recall_at_1:
    R2L: 48.39
    L2L: 100.0
    R2R: 91.4
  seconds: 29.7
- epoch: 7
  loss: 0.27458
  val_recall_at_1:
    R2L: 52.69
    L2L: 100.0
    R2R: 84.95
  seconds: 28.7
- epoch: 8
  loss: 0.27449
  val_recall_at_1:
    R2L: 48.39
    L2L: 100.0
    R2R: 89.25
  seconds: 33.1
- epoch: 9
  loss: 0.26462
  val_recall_at_1:
    R2L: 50.54
    L2L: 100.0
    R2R: 91.4
  seconds: 28.9
- epoch: 10
  loss: 0.26132
  val_recall_at_1:
    R2L: 56.99
    L2L: 100.0
    R2R: 89.25
  seconds: 30.0
- epoch: 11
  loss: 0.25431
  val_recall_at_1:
    R2L: 55.91
    L2L: 100.0
    R2R: 88.17
  seconds: 28.8
- epoch: 12
  loss: 0.24988
  val_recall_at_1:
    R2L: 59.14
    L2L: 100.0
    R2R: 89.25
  seconds: 36.2
torch_threads: 1
weights_sha256_16: 6c890f5f7dfe673f
