"""Learned LiDAR pose front-end (torch, LiveHPS-like): a person's points -> 3D joints + pose.

- ``net``: per-frame PointNet (256 points, view frame) + temporal transformer (16 sweeps).
- ``data``: point extraction per track label, normalisation, simulated training sessions.
- ``checkpoint``: safetensors weights + metadata; refuses mismatched models and inputs.
- ``infer``: ``LidarPoseEstimator.load(path).predict(scans, labels)`` -> ``LidarPeople``.
- ``train``: the one-command training run (simulation included).

``freecap_graph.frontend.lidar.learned`` reaches this package only through a lazy bridge.
"""
