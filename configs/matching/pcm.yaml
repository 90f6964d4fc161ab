# PCM: pose-aware cross-sensor matching (FreeCap Alg. 1 and 2). Units are in the key names;
# see freecap_graph/matching/params.py for what each value does.
timing:
  max_gap_s: 0.06              # nearest-LiDAR-frame fallback tolerance (clocks differ slightly)
keypoints:
  min_conf_2d: 0.3
  min_conf_3d: 0.05
  try_flip: true               # also try left/right-mirrored 2D keypoints, keep the better
similarity:
  min_cosine: 0.5              # C_init: mean cosine similarity of body poses (paper Eq. 1)
  min_common_frames: 5
gate:
  translation_var_cm2: 100.0   # paper's delta = 100, read as cm^2 of camera-centre jitter
  window_frames: 15
  enabled: true
pnp:
  method: sqpnp                # sqpnp | epnp (OpenCV), then cv2.solvePnPRefineLM
  refine_lm: true
  min_points: 6
  min_pair_points: 5
  min_spread_ratio: 0.02
  min_depth_m: 0.3
  frame_outlier_px: 40.0
  max_pose_rms_px: 25.0
optmatch:
  n_iter: 2                    # paper
  lambda0: 0.1                 # paper: reprojection + lambda0 x body-pose error (both px)
  stride_frames: 6             # OptMatch on every 6th camera frame (5 Hz at 30 fps)
  body_model: anny24
  min_vote_fraction: 0.3
  min_votes: 2
rejection:
  max_reproj_px: 30.0
  smoothing_window_frames: 9
  min_frames: 3
streaming:
  recheck_every_frames: 30
  degrade_px: 30.0
  degrade_frames: 5
