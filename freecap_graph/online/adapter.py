"""The one adapter over GTSAM's fixed-lag smoother API (it changed between versions).

Every call to ``IncrementalFixedLagSmoother`` in freecap-graph goes through
``FixedLagSmoother`` below; no other module touches the smoother classes. It also hides
the 4.3.0 pitfalls measured in ``GTSAM_NOTES.md``:

- asking for a marginalised key raises ``IndexError``/``RuntimeError``: ``point``/``pose``
  return ``None`` instead;
- every new key needs a timestamp or it is never marginalised: ``update`` checks that;
- after an "Indeterminate linear system" error iSAM2 keeps the bad factors: the adapter
  rebuilds the smoother from its current factors plus weak priors, and counts it.
"""

from __future__ import annotations

import logging

import gtsam
import numpy as np

log = logging.getLogger(__name__)


class SmootherError(RuntimeError):
    """The smoother could not be updated even after a rebuild."""


class FixedLagSmoother:
    """iSAM2-based fixed-lag smoother with a lag in seconds.

    Args:
        lag_s: states older than ``newest - lag_s`` are marginalised.
        relinearize_threshold: iSAM2 relinearisation threshold (tangent-space units).
        relinearize_skip: relinearise every n-th update.
    """

    def __init__(self, lag_s: float, relinearize_threshold: float = 0.01,
                 relinearize_skip: int = 1):
        self.lag_s = float(lag_s)
        self._thresh = relinearize_threshold
        self._skip = relinearize_skip
        self._s = self._make()
        self._times: dict[int, float] = {}
        self.rebuilds = 0
        self._estimate: gtsam.Values | None = None

    def _make(self):
        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(self._thresh)
        p.relinearizeSkip = self._skip
        return gtsam.IncrementalFixedLagSmoother(self.lag_s, p)

    def update(self, factors: gtsam.NonlinearFactorGraph, values: gtsam.Values,
               timestamps: dict[int, float]) -> None:
        """Add factors and new variables (each with its timestamp, seconds)."""
        missing = [k for k in values.keys() if k not in timestamps]
        if missing:
            raise ValueError(f"{len(missing)} new keys have no timestamp (e.g. "
                             f"{gtsam.DefaultKeyFormatter(missing[0])}): they would never "
                             "be marginalised")
        try:
            self._s.update(factors, values, timestamps)
        except RuntimeError as e:
            if "Indeterminate" not in str(e):
                raise
            log.warning("smoother: indeterminate system (%s); rebuilding with weak priors",
                        str(e).splitlines()[0][:120])
            self._rebuild(factors, values, timestamps)
        self._times.update(timestamps)
        newest = max(self._times.values()) if self._times else 0.0
        cutoff = newest - self.lag_s
        self._times = {k: t for k, t in self._times.items() if t >= cutoff}
        self._estimate = None

    def _rebuild(self, factors, values, timestamps) -> None:
        """Start a fresh smoother from the current factors, the new ones, and weak priors on
        every variable, so the system is determinate."""
        self.rebuilds += 1
        old = self._s
        graph = gtsam.NonlinearFactorGraph()
        lin = gtsam.Values()
        times: dict[int, float] = {}
        try:
            graph.push_back(old.getFactors())
            lin.insert(old.getLinearizationPoint())
            for k, t in old.timestamps().items():
                times[int(k)] = float(t)
        except RuntimeError:
            pass
        graph.push_back(factors)
        merged = gtsam.Values(lin)
        for k in values.keys():
            if not merged.exists(k):
                _insert_copy(merged, values, k)
        times.update(timestamps)
        for k in merged.keys():
            graph.add(_weak_prior(merged, k))
        # Drop null slots left by marginalisation.
        clean = gtsam.NonlinearFactorGraph()
        for i in range(graph.size()):
            f = graph.at(i)
            if f is not None:
                clean.add(f)
        self._s = self._make()
        try:
            self._s.update(clean, merged, times)
        except RuntimeError as e:
            raise SmootherError(f"smoother rebuild failed: {str(e).splitlines()[0]}") from None

    def _values(self) -> gtsam.Values:
        if self._estimate is None:
            self._estimate = self._s.calculateEstimate()
        return self._estimate

    def contains(self, key: int) -> bool:
        return key in self._times

    def point(self, key: int) -> np.ndarray | None:
        if key not in self._times:
            return None
        try:
            return np.asarray(self._values().atPoint3(key))
        except (RuntimeError, IndexError):
            return None

    def pose(self, key: int) -> np.ndarray | None:
        if key not in self._times:
            return None
        try:
            return self._values().atPose3(key).matrix()
        except (RuntimeError, IndexError):
            return None

    def vector(self, key: int) -> np.ndarray | None:
        if key not in self._times:
            return None
        try:
            return np.asarray(self._values().atVector(key))
        except (RuntimeError, IndexError):
            return None

    def covariance(self, key: int) -> np.ndarray | None:
        if key not in self._times:
            return None
        try:
            return np.asarray(self._s.marginalCovariance(key))
        except (RuntimeError, IndexError):
            return None

    def num_keys(self) -> int:
        return len(self._times)


def _insert_copy(dst: gtsam.Values, src: gtsam.Values, key: int) -> None:
    for getter in ("atPose3", "atPoint3", "atVector"):
        try:
            dst.insert(key, getattr(src, getter)(key))
            return
        except RuntimeError:
            continue
    raise SmootherError(f"unsupported value type at {gtsam.DefaultKeyFormatter(key)}")


def _weak_prior(values: gtsam.Values, key: int):
    try:
        x = values.atPose3(key)
        return gtsam.PriorFactorPose3(key, x, gtsam.noiseModel.Diagonal.Sigmas(
            np.array([0.5, 0.5, 0.5, 5.0, 5.0, 5.0])))
    except RuntimeError:
        pass
    try:
        x = values.atPoint3(key)
        return gtsam.PriorFactorPoint3(key, x, gtsam.noiseModel.Isotropic.Sigma(3, 1.0))
    except RuntimeError:
        x = values.atVector(key)
        return gtsam.PriorFactorVector(key, x, gtsam.noiseModel.Isotropic.Sigma(len(x), 10.0))
