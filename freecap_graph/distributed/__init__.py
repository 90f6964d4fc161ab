"""Running the pipeline on many sessions, or on one long session, across processes.

A wrapper around the pure stage functions; no algorithm imports this package.

- ``cluster``: the Dask client for a batch (a ``LocalCluster`` or a given scheduler) and a
  ``map`` over it for ``offline.chunked`` (the pure chunk/stitch code, which imports no Dask).
- ``batch``: one Dask task per stage and session (read -> run -> evaluate -> write),
  skipping complete results, recording failures, surviving lost workers.
- ``bench``: batch throughput and chunked-vs-single timings (``freecap bench batch``).
"""
