"""Looking at a run: a rerun recording and PNG figures (``freecap view``).

- ``geometry``: pure numpy helpers shared by both (joint interpolation, projection, error
  series, skeleton edges).
- ``recording``: the rerun ``.rrd`` (needs ``rerun-sdk``).
- ``figures``: matplotlib figures (Agg), pixel-exact sizes.
- ``view``: gathers a result (and optionally its session) and writes everything.
"""
