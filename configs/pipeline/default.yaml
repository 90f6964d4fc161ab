# Pipeline configuration: each section is loaded into its stage's typed parameters.
# A section may be a mapping (overriding that stage's defaults) or a path to a YAML file
# relative to this file. Units are in the key names.
graph: ../graph/default.yaml
pcm: ../matching/pcm.yaml
online:
  lag_s: 1.0
  camera_delay_frames: 2
  camera_backend: pnp        # pnp | copies
  person_backend: kalman     # kalman | isam2
  workers: 2                 # processes for the isam2 person backend
  matcher_processes: 2       # forked processes for the cameras' streaming matchers (0: none)
  lidar_common: true         # Kalman stage: a per-person LiDAR bias (error common to the person)
  lidar_common_corr_time_s: 1.0
  resect_lidar_common: true  # camera stage: each person's common LiDAR offset solved with the pose
smpl: ../smpl/default.yaml
run_smpl: true               # fit SMPL (theta, beta, trans) to each person's refined joints
chunking:                    # offline: longer sessions are solved as overlapping chunks
  chunk_s: 60.0              # and stitched, so memory stays flat; "chunking: false" = one solve
  overlap_s: 10.0
