"""One shared test mixin for every factor (SymForce-style): a concrete test supplies only a
factor, a ground-truth Values and a perturbed Values; the mixin checks

- the error is zero at ground truth;
- the analytic Jacobians of the whitened error agree with central differences taken
  through retract (``gtsam.utils.numerical_derivative``) at a seeded, non-identity point;
- asking for no Jacobians gives the same error (``unwhitenedError`` / ``error`` agree with
  the linearisation's right-hand side);
- the error dimension matches the noise model.
"""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.utils.numerical_derivative import numericalDerivative11


def value_of(values: gtsam.Values, key: int):
    """The value at ``key`` as a Pose3 or a numpy vector (Point3 / Vector)."""
    try:
        return values.atPose3(key)
    except RuntimeError:
        return np.asarray(values.atVector(key))


def with_value(values: gtsam.Values, key: int, x) -> gtsam.Values:
    out = gtsam.Values(values)
    out.update(key, x)
    return out


class FactorTestMixin:
    """Subclasses implement ``make(self) -> (factor, gt_values, perturbed_values)``."""

    rtol = 1e-5
    atol = 1e-6

    def make(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def _whitened(self, f, v):
        return np.asarray(f.whitenedError(v))

    def test_zero_error_at_ground_truth(self):
        f, gt, _ = self.make()
        assert f.error(gt) < 1e-12
        np.testing.assert_allclose(f.unwhitenedError(gt), 0.0, atol=1e-9)

    def test_jacobians_match_numerical(self):
        f, _, v = self.make()
        lin = f.linearize(v)
        A, b = lin.jacobian()
        col = 0
        for key in f.keys():
            x = value_of(v, key)
            d = 6 if isinstance(x, gtsam.Pose3) else len(x)
            H = numericalDerivative11(lambda xx, key=key: self._whitened(f, with_value(v, key, xx)), x)
            np.testing.assert_allclose(A[:, col:col + d], H, rtol=self.rtol, atol=self.atol * 10)
            col += d
        assert col == A.shape[1]

    def test_no_jacobian_error_agrees(self):
        f, _, v = self.make()
        A, b = f.linearize(v).jacobian()
        np.testing.assert_allclose(-b, self._whitened(f, v), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(f.error(v), 0.5 * float(b @ b), rtol=1e-9)

    def test_noise_model_dimension(self):
        f, _, v = self.make()
        assert f.noiseModel().dim() == f.dim() == len(f.unwhitenedError(v))
