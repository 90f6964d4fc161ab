# Front-end stand-in error models (freecap_graph/sim/params.py: FrontendParams).
# Sizes follow FREECAP.md: LiveHPS J Err(PS) ~55-60 mm, WHAM ~70 mm (~85 mm novel view),
# RTMPose a few px. Errors are AR(1) biases (corr_time_s) plus pose/visibility terms.
perfect: false                  # true: every stand-in returns the truth (noise-free tests)
lidar_detection:
  min_points: 15                # fewer returns on a person and the LiDAR does not track them
  max_gap_s: 0.5
  id_switch_rate_per_min: 0.5   # per track-minute
  false_tracks_per_min: 2.0     # false tracks on clutter objects, per session-minute
  false_track_duration_min_s: 1.0
  false_track_duration_max_s: 4.0
lidar_keypoints:
  ar_sigma_m: 0.026             # per axis, root-relative
  corr_time_s: 1.0
  white_sigma_m: 0.005
  extremity_gain: 1.5           # wrists, hands, ankles, feet, head
  mean_pose_shrink_frac: 0.1    # pull towards the person's mean pose
  ref_points: 60                # below it, sigma grows with sqrt(ref_points / points)
  max_points_gain: 2.5
  range_gain_per_m: 0.002
  occlusion_gain: 0.5
  gross_rate_per_min: 1.0
  gross_offset_m: 0.3
  gross_duration_min_s: 0.3
  gross_duration_max_s: 1.2
  root_ar_sigma_m: 0.04         # translation error (J Err PST), per axis
  root_corr_time_s: 1.0
lidar_body_pose:
  ar_sigma_deg: 3.2
  corr_time_s: 1.0
  white_sigma_deg: 1.0
  extremity_gain: 1.3
  mean_pose_shrink_frac: 0.1
  unusual_elevation_deg: 20.0
  view_gain_per_deg: 0.0
  truncation_gain: 1.0
  gross_rate_per_min: 1.0
  gross_deg: 45.0
  gross_duration_min_s: 0.3
  gross_duration_max_s: 1.2
camera_detection:
  min_height_px: 40.0
  min_visible_keypoints: 6
  max_depth_m: 40.0
  miss_prob: 0.01               # per frame: start of a missed-detection run
  miss_mean_duration_s: 0.2
  max_gap_s: 0.5
  id_switch_rate_per_min: 0.5
  false_tracks_per_min: 2.0     # per camera-minute
  false_track_duration_min_s: 0.5
  false_track_duration_max_s: 3.0
keypoints_2d:
  ar_sigma_px: 3.0              # for a person ref_height_px tall; scales with sqrt(height)
  corr_time_s: 0.8
  white_sigma_px: 0.8
  ref_height_px: 400.0
  self_occlusion_gain: 1.8
  occluded_gain: 3.0
  occluded_miss_prob: 0.5
  random_miss_prob: 0.01
  outlier_prob: 0.01
  outlier_offset_frac: 0.2      # of the person's image height
  outlier_confident_prob: 0.2
  flip_rate_per_min: 1.0
  flip_duration_min_s: 0.1
  flip_duration_max_s: 0.5
  confidence_noise_sigma: 0.05
camera_body_pose:
  ar_sigma_deg: 4.5
  corr_time_s: 1.0
  white_sigma_deg: 1.0
  extremity_gain: 1.3
  mean_pose_shrink_frac: 0.1
  unusual_elevation_deg: 20.0
  view_gain_per_deg: 0.02
  truncation_gain: 1.0
  gross_rate_per_min: 1.0
  gross_deg: 45.0
  gross_duration_min_s: 0.3
  gross_duration_max_s: 1.2
