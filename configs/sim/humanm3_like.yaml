# Outdoor multi-person scene in the style of Human-M3: up to 10 people on a court-sized
# area, one 128-beam spinning LiDAR (Ouster OS1-128-like), up to 4 moving cameras.
name: humanm3_like
people:
  count: 10
  area_center_m: [12.5, 0.0]
  area_size_m: [20.0, 16.0]
  min_separation_m: 0.8
  lidar_clearance_m: 2.0
  motion_kinds: [walk, walk, run, turn, wave, jump, sit_stand, crouch, idle]
  speed_scale_min: 0.8
  speed_scale_max: 1.2
  beta_sigma: 1.0
  turn_rate_sigma_deg_per_s: 25.0
  turn_rate_corr_time_s: 2.0
  motion_rate_hz: 30.0
  placement_attempts: 512
  sync_groups:
    - {count: 3, kind: wave, spacing_m: 1.2}
clutter:
  count: 4
  radius_min_m: 0.15
  radius_max_m: 0.4
  height_min_m: 0.8
  height_max_m: 2.0
lidar:
  rate_hz: 10.0
  frames: 300
  beams: 128
  vfov_min_deg: -22.5
  vfov_max_deg: 22.5
  azimuth_steps: 2048
  mount_height_m: 1.8
  min_range_m: 0.5
  max_range_m: 60.0
  range_noise_sigma_m: 0.02
  save_points: persons
  ground_keep_frac: 0.02
cameras:
  count: 4
  rate_hz: 30.0
  width_px: 1920
  height_px: 1080
  hfov_deg: 60.0
  patterns: [follow, orbit, pan, static]
  distance_min_m: 3.0
  distance_max_m: 5.0
  height_min_m: 1.4
  height_max_m: 1.8
  follow_lag_s: 0.8
  orbit_speed_deg_per_s: 8.0
  orbit_group_count: 3
  pan_amplitude_deg: 25.0
  pan_period_s: 12.0
  shake_rot_sigma_deg: 0.8
  shake_corr_time_s: 0.4
  shake_trans_sigma_m: 0.02
  static_shake_frac: 0.15
  clearance_m: 1.0
  time_offset_max_s: 0.2
  clock_drift_max_ppm: 50.0
  start_delay_max_s: 0.3
frontends: frontends.yaml
render:
  width_px: 320
  frames: 3
