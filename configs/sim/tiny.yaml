# Tiny scene for tests: 2 people, 2 cameras, 10 LiDAR sweeps (1 s). Runs in well under 3 s.
name: tiny
people:
  count: 2
  area_center_m: [5.0, 0.0]
  area_size_m: [6.0, 6.0]
  min_separation_m: 0.8
  lidar_clearance_m: 1.5
  motion_kinds: [walk, wave]
  speed_scale_min: 0.9
  speed_scale_max: 1.1
  beta_sigma: 0.8
  turn_rate_sigma_deg_per_s: 20.0
  turn_rate_corr_time_s: 2.0
  motion_rate_hz: 30.0
  placement_attempts: 256
clutter:
  count: 1
lidar:
  rate_hz: 10.0
  frames: 10
  beams: 64
  vfov_min_deg: -22.5
  vfov_max_deg: 22.5
  azimuth_steps: 1024
  mount_height_m: 1.6
  min_range_m: 0.5
  max_range_m: 60.0
  range_noise_sigma_m: 0.01
  save_points: persons
  ground_keep_frac: 0.02
cameras:
  count: 2
  rate_hz: 30.0
  width_px: 1280
  height_px: 720
  hfov_deg: 65.0
  patterns: [follow, static]
  distance_min_m: 3.5
  distance_max_m: 5.0
frontends: frontends.yaml
render:
  width_px: 160
  frames: 2
