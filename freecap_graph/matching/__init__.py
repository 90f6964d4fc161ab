"""PCM: pose-aware cross-sensor matching of LiDAR and camera people (FreeCap Alg. 1, 2).

Public API (import from the modules; this package stays import-light for the CLI):

- ``pcm.run_pcm(lidar_people, camera_stream, params) -> PcmResult`` and
  ``pcm.run_pcm_session(session, params) -> {camera_id: PcmResult}`` (batch);
- ``streaming.StreamingPCM`` (online; its ``finish()`` equals the batch result);
- ``params.PcmParams`` / ``params.load_pcm_params(path)`` (``configs/matching/pcm.yaml``);
- ``bench.run_pcm_benchmark(scene, persons, seeds)`` (``freecap bench pcm``).

Pipeline, in data-flow order: ``clock`` (camera clock offset) -> ``alignment`` (LiDAR joints
at camera times) -> ``similarity`` (Eq. 1, Hungarian) -> ``pnp`` / ``posing`` (per-frame
poses) -> ``optmatch`` (+ ``bodypose``) -> ``pcm`` (decision) -> ``streaming``.
"""
