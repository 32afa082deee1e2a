# Oxford-like city centre: dense buildings along streets, parked cars, street furniture, some trees.
name: urban
size_m: 1500.0
roads:
  spacing_m: [90.0, 150.0]
  jitter_m: 12.0
  drop_edge_prob: 0.12
  bend_m: 6.0
  width_m: [9.0, 12.0]
buildings:
  per_km2: 1800.0
  size_m: [12.0, 40.0]
  height_m: [7.0, 24.0]
  setback_m: [2.5, 4.0]
  wall_prob: 0.3
vegetation:
  street_tree_spacing_m: 28.0
  street_tree_prob: 0.35
  park_trees_per_km2: 250.0
  bushes_per_km2: 150.0
  canopy_radius_m: [2.0, 4.5]
  canopy_top_m: [6.0, 13.0]
furniture:
  pole_spacing_m: 30.0
  sign_prob: 0.3
fences:
  per_km2: 40.0
  length_m: [15.0, 60.0]
  height_m: [1.2, 2.0]
river:
  enabled: false
parking:
  spacing_m: 6.5
  slot_prob: 0.8
  occupied_prob: 0.6
traffic:
  cars_per_km: 6.0
