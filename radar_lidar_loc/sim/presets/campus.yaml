# KAIST-like campus: mid-size buildings set back from wide roads, many trees, loops.
name: campus
size_m: 1500.0
roads:
  spacing_m: [140.0, 230.0]
  jitter_m: 20.0
  drop_edge_prob: 0.2
  bend_m: 18.0
  width_m: [12.0, 16.0]
buildings:
  per_km2: 200.0
  size_m: [20.0, 60.0]
  height_m: [8.0, 22.0]
  setback_m: [8.0, 18.0]
  wall_prob: 0.05
vegetation:
  street_tree_spacing_m: 12.0
  street_tree_prob: 0.8
  park_trees_per_km2: 900.0
  bushes_per_km2: 300.0
  canopy_radius_m: [2.0, 5.0]
  canopy_top_m: [7.0, 15.0]
furniture:
  pole_spacing_m: 35.0
  sign_prob: 0.2
fences:
  per_km2: 30.0
  length_m: [20.0, 80.0]
  height_m: [1.0, 1.6]
river:
  enabled: false
parking:
  spacing_m: 6.5
  slot_prob: 0.4
  occupied_prob: 0.5
traffic:
  cars_per_km: 5.0
