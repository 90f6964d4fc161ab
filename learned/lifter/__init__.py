"""Learned camera-side lifter (torch, WHAM-like): a 2D keypoint track -> local body pose.

- ``data``: bounding-box normalisation of COCO-17 tracks (shared by training and inference)
  and training tracks from simulated, moving cameras (no LiDAR simulated).
- ``net``: a temporal convolutional network (dilated, non-causal, 27 frames of context)
  from normalised keypoints to 23 local rotations (6D), plus mean-shape forward kinematics
  for the joint loss.
- ``checkpoint``: safetensors weights + metadata; refuses mismatched models and inputs.
- ``infer``: ``BodyPoseLifter.load(path).lift(camera_people)`` -> (M, F, 23, 3) body pose.
- ``train``: the one-command training run (simulation included).
"""
