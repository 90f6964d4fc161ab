# SMPL solver (freecap_graph.body.solver.SmplSolverParams). Every noise value is a standard
# deviation in the physical unit named by its key suffix.
refine: true                  # run the model fit after the initial guess
pose_prior: builtin           # builtin (body/assets/smpl_pose_prior.npz) | none | path.npz
prior_mean: regressor         # regressor (prior centred on its pose per frame) | learned
regressor:
  checkpoint: auto            # auto = learned/checkpoints/smpl_solver_<model>.safetensors | path
  window_stride: 0            # frames between regressor windows; 0 = half a window
  use_point_centroid: true    # centroid of the LiDAR points when given, else of the joints
fit:
  sigma_joint_m: 0.03         # observed joint, per axis
  joint_huber_k: 2.0          # Huber threshold, in sigmas
  sigma_point_m: 0.02         # LiDAR point to body surface
  point_huber_k: 1.5          # Huber threshold, in sigmas
  max_points_per_frame: 48    # even subsample of a person's points
  num_surface_vertices: 1000  # coarse vertices of the nearest-vertex search (match: full mesh)
  sigma_rot_accel_deg_s2: 1500.0  # angular acceleration of every local rotation; 0: off
  sigma_trans_accel_m_s2: 15.0    # root translation acceleration; 0: off
  prior_sigma_scale: 1.0      # x the learned pose-prior sigmas; 0: no pose prior
  prior_min_sigma_deg: 4.0    # floor of every pose-prior sigma
  beta_prior_sigma: 1.0       # shape prior, in population standard deviations
  max_iters: 12               # Levenberg-Marquardt iterations
  rel_tol: 0.001              # stop when the cost drops by less than this fraction
  cg_max_iters: 40            # conjugate-gradient iterations per step
  cg_rel_tol: 0.001
