"""PCM: pose-aware cross-sensor matching of LiDAR and camera people (FreeCap Alg. 1, 2).

Public API (import from the modules; this package stays import-light for the CLI):

- ``pcm.run_pcm(lidar_people, camera_stream, params) -> PcmResult`` and
  ``pcm.run_pcm_session(session, params) -> {camera_id: PcmResult}`` (batch);
- ``streaming.StreamingPCM`` (online; its ``finish()`` equals the batch result);
- ``params.PcmParams`` / ``params.load_pcm_params(path)`` (``configs/matching/pcm.yaml``);
- ``freecap_graph.bench.pcm.run_pcm_benchmark(scene, persons, seeds)`` (``freecap bench pcm``).

Pipeline, in data-flow order: ``clock`` (camera clock offset) -> ``alignment`` (LiDAR joints
at camera times) -> ``similarity`` (Eq. 1, Hungarian) -> ``pnp`` / ``posing`` (per-frame
poses) -> ``optmatch`` (+ ``bodypose``) -> ``pcm`` (decision) -> ``streaming``.

``pcm.PcmCore`` coordinates PCM's state and policy, one module each: ``frame_store``
(aligned frames, track presence), ``pair_stats`` (per-pair sums), ``pose_cache`` (memoised
per-frame poses, ``PoseRecord``), ``decision`` (the policy as functions -> ``Decision``)
and ``contests`` (tracks two LiDAR people claim).
"""
