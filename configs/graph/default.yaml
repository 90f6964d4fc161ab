# Factor-graph noise model. Every value is a standard deviation (or threshold) in the
# physical unit named by its key suffix.
lidar:
  # A learned front-end's error is mostly common to the person (global translation), so
  # LiDAR keypoints enter twice: an absolute prior per joint and a relative bone vector.
  sigma_m: 0.09             # absolute joint prior sigma at confidence 1, close range, many points
  bone_vector_sigma_m: 0.035  # parent->child vector sigma (BetweenFactorPoint3); 0 disables
  bone_vector_scope: camera_states  # camera_states (only where a camera sees the person) | all
  range_ref_m: 15.0         # sigma grows as (1 + range / range_ref_m)
  points_ref: 300           # sigma grows as sqrt(points_ref / num_points) when fewer points
  max_sigma_m: 0.5
  min_conf: 0.05            # keypoints below this confidence get no prior
  person_offset: false      # true: a per-person offset (AR(1)) for the common error, no bone vectors
  person_offset_corr_time_s: 1.0
reprojection:
  # At confidence 1, divided by confidence. Larger than the detector's per-frame noise
  # (~4 px): its errors persist over ~0.5-1 s, so frames are not independent evidence.
  sigma_px: 12.0
  huber_k: 1.345            # Huber threshold, in sigmas
  min_conf: 0.2
  keypoint_offset_inflation: 1.0   # times the documented COCO->SMPL offset, projected to px
  max_interp_gap_s: 0.05    # camera frames farther than this from a state time are not used
  min_landmark_sigma_m: 0.01  # floor on a keypoint-to-joints relation's sigma (conditioning)
joint_smoothness:
  sigma_accel_mps2: 60.0    # constant-velocity model: sigma of joint acceleration (trunk, head)
  sigma_accel_limb_mps2: 200.0  # knees, ankles, feet, elbows, wrists, hands (BENCHMARKS.md)
camera_smoothness:
  model: constant_velocity  # constant_velocity (WnoaMotionFactorPose3) | random_walk (BetweenFactorPose3)
  sigma_rot_deg_per_s: 60.0 # random walk: sigma per second between consecutive states
  sigma_trans_m_per_s: 2.0
  sigma_accel_rot_deg_per_s2: 120.0  # constant velocity: acceleration noise
  sigma_accel_trans_mps2: 4.0
camera_prior:
  sigma_rot_deg: 30.0       # weak prior at the PCM pose: keeps every pose determinate
  sigma_trans_m: 5.0
bones:
  sigma_m: 0.02             # per-person bone length (median of LiDAR keypoints)
  enabled: true
observability:
  min_points: 6             # a camera pose with fewer valid reprojections is unobservable
  min_spread_m: 0.15        # second singular value of its 3D points' spread
outliers:
  association_max_median_px: 30.0   # post-solve: drop a camera-person association above this
solver:
  linear_solver: pcg        # pcg (block-Jacobi) | multifrontal_cholesky | sequential_cholesky; measured in BENCHMARKS.md
  max_iterations: 30
  relative_error_tol: 1.0e-3   # the last 0.4 % of cost took 3/4 of the iterations (BENCHMARKS.md)
  absolute_error_tol: 1.0e-5
  lambda_upper_bound: 1.0e+6
  lambda_lower_bound: 1.0e-2   # no collapse to 1e-8 and 9 retries back (BENCHMARKS.md)
  pcg_relative_tol: 1.0e-2     # inexact LM steps: 60 s session solve 73 -> 38 s, same MPJPE (BENCHMARKS.md)
