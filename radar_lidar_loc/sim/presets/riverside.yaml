# MulRan-Riverside-like: open, long stretches with few structures, vegetation, fences, an
# embankment along a river; the hard case for place recognition.
name: riverside
size_m: 1500.0
roads:
  spacing_m: [220.0, 380.0]
  jitter_m: 25.0
  drop_edge_prob: 0.3
  bend_m: 15.0
  width_m: [8.0, 11.0]
buildings:
  per_km2: 60.0
  size_m: [10.0, 30.0]
  height_m: [4.0, 12.0]
  setback_m: [8.0, 20.0]
  wall_prob: 0.1
vegetation:
  street_tree_spacing_m: 35.0
  street_tree_prob: 0.25
  park_trees_per_km2: 500.0
  bushes_per_km2: 900.0
  canopy_radius_m: [1.5, 4.0]
  canopy_top_m: [4.0, 11.0]
furniture:
  pole_spacing_m: 45.0
  sign_prob: 0.15
fences:
  per_km2: 160.0
  length_m: [30.0, 150.0]
  height_m: [1.0, 1.8]
river:
  enabled: true
  width_m: 80.0
  embankment_height_m: 2.5
  embankment_width_m: 12.0
parking:
  spacing_m: 7.0
  slot_prob: 0.15
  occupied_prob: 0.4
traffic:
  cars_per_km: 3.0
