"""Learned SMPL regressor (torch): world joints -> SMPL rotations, shape, root offset.

- ``net``: the temporal-attention network and its exact heading canonicalisation.
- ``checkpoint``: safetensors weights + metadata; refuses mismatched body models.
- ``infer``: ``SmplRegressor.load(path, model).predict(joints, points)`` -> ``SmplParams``.
- ``data`` / ``train``: procedural training data and the one-command training run.

``freecap_graph.body.solver`` reaches this package only through its lazy bridge.
"""
