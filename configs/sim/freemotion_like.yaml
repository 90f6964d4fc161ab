# Indoor scene in the style of FreeMotion: 1-3 people in a room-sized area, one LiDAR,
# several moving views close to the people.
name: freemotion_like
people:
  count: 3
  area_center_m: [4.5, 0.0]
  area_size_m: [6.0, 6.0]
  min_separation_m: 0.8
  lidar_clearance_m: 1.5
  motion_kinds: [walk, turn, wave, jump, sit_stand, crouch, idle]
  speed_scale_min: 0.7
  speed_scale_max: 1.0
  beta_sigma: 1.0
  turn_rate_sigma_deg_per_s: 30.0
  turn_rate_corr_time_s: 1.5
  motion_rate_hz: 30.0
  placement_attempts: 512
clutter:
  count: 1
lidar:
  rate_hz: 10.0
  frames: 200
  beams: 128
  vfov_min_deg: -22.5
  vfov_max_deg: 22.5
  azimuth_steps: 2048
  mount_height_m: 1.5
  min_range_m: 0.5
  max_range_m: 30.0
  range_noise_sigma_m: 0.02
  save_points: persons
  ground_keep_frac: 0.02
cameras:
  count: 4
  rate_hz: 30.0
  width_px: 1920
  height_px: 1080
  hfov_deg: 70.0
  patterns: [follow, orbit, static, pan]
  distance_min_m: 2.5
  distance_max_m: 4.0
  height_min_m: 1.3
  height_max_m: 2.2
  orbit_group_count: 2
  clearance_m: 0.9
frontends: frontends.yaml
render:
  width_px: 320
  frames: 3
