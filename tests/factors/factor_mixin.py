"""One shared test mixin for the factor builders (SymForce-style). A concrete test runs one
builder of ``freecap_graph.factors.builders`` on synthetic truth and lists the factors it
should have added; the mixin checks, for every factor in the graph:

- it is one of the expected factors (type, keys, measurement, noise model: the sigmas or
  covariance of the base model and the Huber threshold of a robust one), and no expected
  factor is missing; the count the builder returns is the expected one;
- the error at ground truth is the expected one (zero, unless a weak prior's mean is
  not the truth);
- the analytic Jacobians of the whitened error agree with central differences taken
  through retract (``gtsam.utils.numerical_derivative``) at a seeded, perturbed point;
  with a robust model, with the kernel's weight at that point (GTSAM's reweighting);
- asking for no Jacobians gives the same error (``error`` / ``whitenedError`` agree with
  the linearisation's right-hand side) and the error dimension matches the noise model.

A linear factor (``LinearContainerFactor``, no noise model) is checked the same way on
its error: the gradient at the point, and the quadratic model at random steps.

The ``check_*`` functions are the same checks for one factor, for tests that make their
own (property-based ones).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
import pytest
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


def tangent_dim(x) -> int:
    return 6 if isinstance(x, gtsam.Pose3) else len(x)


def retract(x, d: np.ndarray):
    return x.retract(d) if isinstance(x, gtsam.Pose3) else x + d


def base_noise(f):
    """The Gaussian model under ``f``'s noise model (itself unless robust)."""
    nm = f.noiseModel()
    return nm.noise() if isinstance(nm, gtsam.noiseModel.Robust) else nm


def huber_threshold(nm) -> float | None:
    """k of a robust model's Huber kernel (None for a Gaussian model): its weight is k / e
    above k."""
    if not isinstance(nm, gtsam.noiseModel.Robust):
        return None
    kernel = nm.robust()
    assert isinstance(kernel, gtsam.noiseModel.mEstimator.Huber), type(kernel)
    return kernel.weight(1e3) * 1e3


def check_error_at(f, values: gtsam.Values, expected: float = 0.0) -> None:
    """``f.error(values)`` is ``expected`` (zero: the residual vanishes too)."""
    if expected == 0.0:
        assert f.error(values) < 1e-12, f.error(values)
        if hasattr(f, "unwhitenedError"):
            np.testing.assert_allclose(f.unwhitenedError(values), 0.0, atol=1e-9)
    else:
        np.testing.assert_allclose(f.error(values), expected, rtol=1e-9)


def check_linearization(f, values: gtsam.Values, rtol: float = 1e-5, atol: float = 1e-5,
                        seed: int = 0) -> None:
    """``f.linearize(values)`` against numerical derivatives of ``f`` (see module doc)."""
    if hasattr(f, "whitenedError"):
        _check_noise_model_factor(f, values, rtol, atol)
    else:
        _check_linear_factor(f, values, rtol, atol, seed)


def _check_noise_model_factor(f, v: gtsam.Values, rtol: float, atol: float) -> None:
    nm, base = f.noiseModel(), base_noise(f)

    def whitened(vals):  # the Gaussian whitening, without the robust weight
        return np.asarray(base.whiten(np.asarray(f.unwhitenedError(vals))))

    e = whitened(v)
    scale = 1.0
    if isinstance(nm, gtsam.noiseModel.Robust):
        scale = float(np.sqrt(nm.robust().weight(float(np.linalg.norm(e)))))
        np.testing.assert_allclose(f.error(v), nm.robust().loss(float(np.linalg.norm(e))),
                                   rtol=1e-9)
    else:
        np.testing.assert_allclose(f.error(v), 0.5 * float(e @ e), rtol=1e-9, atol=1e-15)
    A, b = f.linearize(v).jacobian()
    np.testing.assert_allclose(-b, scale * e, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(-b, np.asarray(f.whitenedError(v)), rtol=1e-9, atol=1e-12)
    assert nm.dim() == f.dim() == len(f.unwhitenedError(v)) == A.shape[0]
    col = 0
    for key in f.keys():
        x = value_of(v, key)
        d = tangent_dim(x)
        H = numericalDerivative11(lambda xx, key=key: whitened(with_value(v, key, xx)), x)
        # atol relative to the block's largest entry: whitened Jacobians reach 1e3
        np.testing.assert_allclose(A[:, col:col + d], scale * H, rtol=rtol,
                                   atol=atol * max(1.0, float(np.abs(H).max())),
                                   err_msg=gtsam.DefaultKeyFormatter(key))
        col += d
    assert col == A.shape[1]


def _check_linear_factor(f, v: gtsam.Values, rtol: float, atol: float, seed: int) -> None:
    A, b = f.linearize(v).jacobian()
    np.testing.assert_allclose(f.error(v), 0.5 * float(b @ b), rtol=1e-9, atol=1e-15)
    xs = [value_of(v, key) for key in f.keys()]
    dims = [tangent_dim(x) for x in xs]
    assert sum(dims) == A.shape[1]
    col = 0
    for key, x, d in zip(f.keys(), xs, dims):  # gradient of the error: -A^T b
        g = numericalDerivative11(lambda xx, key=key: np.array([f.error(with_value(v, key, xx))]),
                                  x)
        np.testing.assert_allclose(g.ravel(), -(A[:, col:col + d].T @ b), rtol=rtol, atol=atol,
                                   err_msg=gtsam.DefaultKeyFormatter(key))
        col += d
    rng = np.random.default_rng(seed)
    for _ in range(3):  # the quadratic model is exact (the factor is linear)
        step = rng.normal(scale=0.1, size=A.shape[1])
        moved = gtsam.Values(v)
        splits = np.split(step, np.cumsum(dims)[:-1])
        for key, x, s in zip(f.keys(), xs, splits):
            moved.update(key, retract(x, s))
        r = A @ step - b
        np.testing.assert_allclose(f.error(moved), 0.5 * float(r @ r), rtol=1e-9, atol=1e-12)


@dataclass(frozen=True)
class Expected:
    """One factor a builder should add.

    Attributes:
        kind: the GTSAM factor class.
        keys: its keys, in order.
        measured: its measurement (a vector, float or Pose3; None: not checked).
        sigmas: (dim,) sigmas of its base noise model, or
        covariance: (dim, dim) covariance of it (None, None: not checked here).
        huber_k: the Huber threshold of a robust model; None: a Gaussian model.
        error_at_truth: its error at the truth (0 but for weak priors).
    """

    kind: type
    keys: tuple[int, ...]
    measured: object = None
    sigmas: np.ndarray | None = None
    covariance: np.ndarray | None = None
    huber_k: float | None = None
    error_at_truth: float = 0.0


@dataclass(frozen=True)
class Built:
    """A graph made by one builder: its factors, the truth, a perturbed point, and what
    the builder returned (its count of factors)."""

    graph: gtsam.NonlinearFactorGraph
    truth: gtsam.Values
    perturbed: gtsam.Values
    count: int


def _same_measurement(got, want) -> bool:
    if isinstance(want, gtsam.Pose3):
        return want.equals(got, 1e-12)
    return np.allclose(np.asarray(got, float), np.asarray(want, float), rtol=1e-12, atol=1e-12)


class BuilderTestMixin:
    """Subclasses implement ``build(self) -> Built`` (run the builder once, on a small
    synthetic scene) and ``expected(self) -> list[Expected]``; ``expected_count`` is the
    count the builder should return (default: the number of expected factors).

    ``sigma_rtol``: the noise cache puts sigmas on a 2 % log grid, so a sigma may be off
    by half a step (1 %); the builders that use no cache set it to ~0."""

    sigma_rtol = 0.0101
    rtol = 1e-5
    atol = 1e-5

    def build(self) -> Built:  # pragma: no cover - abstract
        raise NotImplementedError

    def expected(self) -> list[Expected]:  # pragma: no cover - abstract
        raise NotImplementedError

    def expected_count(self) -> int:
        return len(self.expected())

    def _built(self) -> Built:
        b = getattr(self, "_cached_built", None)
        if b is None:
            b = self._cached_built = self.build()
        return b

    def _pairs(self):
        """(factor, Expected) for every factor of the graph, matched by type and keys."""
        built, want = self._built(), self.expected()
        by_id = {(e.kind, e.keys): e for e in want}
        assert len(by_id) == len(want), "expected factors must differ in type or keys"
        got = [built.graph.at(i) for i in range(built.graph.size())]
        ids = [(type(f), tuple(f.keys())) for f in got]
        extra = [i for i in ids if i not in by_id]
        missing = set(by_id) - set(ids)
        assert not extra and not missing, (f"{len(extra)} unexpected factors, e.g. {extra[:2]}; "
                                           f"{len(missing)} missing, e.g. {list(missing)[:2]}")
        assert len(ids) == len(set(ids)), "a factor was added twice"
        return [(f, by_id[i]) for f, i in zip(got, ids)]

    def test_adds_the_expected_factors_and_counts_them(self):
        pairs = self._pairs()
        assert pairs, "the scene must make the builder add factors"
        assert self._built().count == self.expected_count()

    def test_measurements(self):
        for f, e in self._pairs():
            if e.measured is not None:
                got = f.prior() if hasattr(f, "prior") else f.measured()
                assert _same_measurement(got, e.measured), (e.keys, got, e.measured)

    def test_noise_models(self):
        for f, e in self._pairs():
            if e.sigmas is None and e.covariance is None:
                continue
            assert huber_threshold(f.noiseModel()) == (
                None if e.huber_k is None else pytest.approx(e.huber_k, rel=1e-9)), e.keys
            base = base_noise(f)
            if e.sigmas is not None:
                np.testing.assert_allclose(base.sigmas(), e.sigmas, rtol=self.sigma_rtol,
                                           err_msg=str(e.keys))
            if e.covariance is not None:
                np.testing.assert_allclose(base.covariance(), e.covariance,
                                           rtol=2 * self.sigma_rtol, atol=1e-15,
                                           err_msg=str(e.keys))

    def test_error_at_truth(self):
        for f, e in self._pairs():
            check_error_at(f, self._built().truth, e.error_at_truth)

    def test_jacobians_match_numerical(self):
        for i, (f, _) in enumerate(self._pairs()):
            check_linearization(f, self._built().perturbed, self.rtol, self.atol, seed=i)

