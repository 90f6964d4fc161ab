# LiDAR person front-end: ground removal, person clusters, Kalman tracks. Units are in the
# key names; see freecap_graph/frontend/lidar/params.py for what each value does.
ground:
  inlier_dist_m: 0.1            # points within 10 cm of the plane are ground
  max_tilt_deg: 10.0            # plane normal within 10 deg of +z
  iterations: 60                # RANSAC hypotheses per sweep (+ the previous plane)
  max_score_points: 4000        # hypotheses scored on a random subset
  min_inliers: 30
  fallback_height_m: 0.0        # ground z until a plane is fitted
  seed: 0
cluster:
  max_height_m: 2.5             # ignore points higher above the ground
  link_dist_m: 0.2              # horizontal link distance of a connected cluster
  min_points: 10
  min_top_height_m: 0.8         # a deep squat is ~1.1 m
  max_top_height_m: 2.4
  max_person_extent_m: 1.3      # longer clusters are split by size
  max_cluster_extent_m: 6.0     # longer ones are background
  merge_capture_dist_m: 0.3     # a prediction this close to a cluster point is inside it
  min_merged_extent_m: 0.75     # never split a cluster shorter than this by tracks
  kmeans_iterations: 10
  profile_slab_m: 0.25          # slabs of the width-over-height profile
  fragment_dist_m: 0.4          # small pieces (a raised arm) this close join the person
  fragment_max_points: 25
  fragment_max_extent_m: 0.4
  fragment_max_frac: 0.5        # ... when they have at most half its points
tracker:
  accel_sigma_m_per_s2: 4.0
  meas_sigma_m: 0.08
  init_vel_sigma_m_per_s: 1.5
  gate_dist_m: 1.0
  gate_chi2: 13.8               # 99.9 % quantile, 2 dof
  max_coast_frames: 5           # 0.5 s at 10 Hz
  min_track_separation_m: 0.4   # two tracks closer than this inside one cluster: one ends
  confirm_hits: 3
  static_window_frames: 10      # 1 s at 10 Hz
  static_max_motion_m: 0.05     # median centroid motion over the window
  column_max_width_range_m: 0.1 # 25th pct of the width change over height (poles ~0)
  occlusion_margin_deg: 0.5     # only sweeps in full view count: no nearer cluster within
  occlusion_min_range_gap_m: 0.3 # 0.5 deg in the range image (hidden people look like poles)
  sensor_origin_w: [0.0, 0.0, 0.0] # LiDAR frame = world; the simulator's is [0, 0, mount h]
