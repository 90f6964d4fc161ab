"""Exporting a finished run (``RESULT_DIR``, see ``freecap_graph.pipeline.outputs``).

- ``result``: reads and validates a result folder into typed containers.
- ``bvh``: SMPL parameters -> a BVH skeleton and motion (pure).
- ``tables``: joints and camera trajectories -> CSV text (pure).
- ``exporter``: writes one format for a whole result (the only module here that writes).
"""

EXPORT_FORMATS = ("bvh", "amass", "tum", "csv")
