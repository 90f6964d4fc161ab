# PCM: pose-aware cross-sensor matching (FreeCap Alg. 1 and 2). Units are in the key names;
# see freecap_graph/matching/params.py for what each value does.
timing:
  max_gap_s: 0.06              # nearest-LiDAR-frame fallback tolerance (clocks differ slightly)
  max_interp_span_s: 0.25      # no interpolation across a longer LiDAR gap (dropped sweeps)
  estimate_offset: true        # camera clock offset from the lag of body-pose similarity
  max_offset_s: 0.35
  offset_window_s: 10.0        # estimated from the first 10 s of camera frames
  offset_step_s: 0.0333        # grid step, refined by a parabola
keypoints:
  min_conf_2d: 0.3
  min_conf_3d: 0.05
  try_flip: true               # also try left/right-mirrored 2D keypoints, keep the better
similarity:
  min_cosine: 0.5              # C_init: mean cosine similarity of body poses (paper Eq. 1)
  min_common_frames: 5
assignment:
  allow_fragments: true        # after an id switch one track may take a second partner
  max_fragment_overlap_frames: 3
  repair: true                 # move a fragment to a better partner the first round blocked
  complete: true               # add leftover tracks that reproject under the found poses
gate:
  translation_var_cm2: 100.0   # paper's delta = 100, read as cm^2 of camera-centre jitter
  stride_frames: 5             # the gate poses every 5th camera frame
  window_frames: 9             # running-median window, in gate frames
  enabled: true
pnp:
  method: sqpnp                # sqpnp | epnp (OpenCV), then cv2.solvePnPRefineLM
  refine_lm: true
  min_points: 6
  min_pair_points: 5
  min_spread_ratio: 0.02
  min_depth_m: 0.3
  frame_outlier_m: 0.6         # errors are metres at the person's depth (px x depth / focal)
  max_outlier_drops: 2
  max_pose_err_m: 0.3
optmatch:
  n_iter: 2                    # paper
  lambda0: 0.1                 # paper: reprojection + lambda0 x body-pose error
  stride_frames: 15            # OptMatch on every 15th camera frame (2 Hz at 30 fps)
  max_proposals: 16            # single-pair PnP proposals per frame (most similar poses first)
  max_refined: 3               # distinct proposals iterated and scored in full
  body_model: anny24
  min_vote_fraction: 0.3
  min_votes: 2
  resolve_contested: true      # a pair whose votes do not clearly beat a rival's (sign test:
  contested_z: 1.0             # v - r <= z sqrt(v + r)) is re-decided by agreement with the
  max_rivals: 2                # poses of the clear pairs, on at most contest_frames frames
  contest_frames: 12
rejection:
  max_reproj_m: 0.45           # LiDAR joints are ~0.1 m off; people >= ~0.8 m apart
  smoothing_window_frames: 9
  min_frames: 3
  stride_frames: 1             # first rejection pass and completion on every frame
streaming:
  recheck_every_frames: 150     # periodic re-check (camera frames: 5 s) ...
  recheck_unmatched_frames: 30  # an unpartnered camera track in view is re-checked once, after 1 s
  degrade_m: 0.45
  degrade_frames: 5
  min_recheck_gap_frames: 10   # at most one online re-check per 10 frames
  recheck_window_frames: 100   # an online re-check decides on the last 3.3 s (BENCHMARKS.md: same associations as 10 s)
  decision_delay_frames: 30    # re-checks run in the background, applied 1 s later (0: inline; BENCHMARKS.md)
  recheck_in: thread           # background re-checks: a thread on a snapshot (no fork cost) or a forked process
  backlog_frames_per_call: 6   # frames from before the clock offset was known: caught up 6 per call
  wait_for_decisions: true     # false: never wait for a late re-check (live capture; not reproducible)
  pose_lidar_frames_only: true # online poses only at the camera frames nearest a LiDAR frame
  retain_all_frames: true      # keep every frame for finish() (= batch); false: bounded memory (live)
