"""Confidence calibration: sigma(confidence) fits, isotonic regression, weights."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.models.calibration import (
    ConfidenceCalibration,
    fit_confidence_calibration,
    isotonic_decreasing,
)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.01, 100.0), min_size=1, max_size=30),
       st.integers(0, 2**31 - 1))
def test_isotonic_decreasing_is_monotone_and_keeps_the_weighted_mean(values, seed):
    y = np.asarray(values)
    w = np.random.default_rng(seed).uniform(0.5, 2.0, len(y))
    fit = isotonic_decreasing(y, w)
    assert fit.shape == y.shape
    assert np.all(np.diff(fit) <= 1e-9)
    np.testing.assert_allclose((fit * w).sum(), (y * w).sum(), rtol=1e-9)
    already = np.sort(y)[::-1]
    np.testing.assert_allclose(isotonic_decreasing(already), already)


def _rayleigh_errors(rng, sigma):
    return sigma * np.sqrt(-2.0 * np.log(1.0 - rng.random(sigma.shape)))


def test_fit_recovers_a_known_noise_scale_per_confidence():
    rng = np.random.default_rng(0)
    conf = rng.uniform(0.3, 0.9, 200_000)
    true_sigma = 1.0 + 10.0 * (0.9 - conf)  # 7 px at c = 0.3 -> 1 px at c = 0.9
    cal = fit_confidence_calibration(conf, _rayleigh_errors(rng, true_sigma), bins=10)
    assert cal.num_keypoints == 200_000 and len(cal.confidence) == 10
    expected = 1.0 + 10.0 * (0.9 - cal.confidence)
    np.testing.assert_allclose(cal.sigma_px, expected, rtol=0.03)
    w = cal.weights(np.array([0.3, 0.6, 0.95]))
    assert w[2] == pytest.approx(1.0) and 0 < w[0] < w[1] < 1
    np.testing.assert_allclose(w[1], (cal.sigma_px[-1] / cal.sigma(0.6)) ** 2)


def test_fit_is_non_increasing_when_the_data_are_not():
    rng = np.random.default_rng(1)
    conf = rng.uniform(0, 1, 5000)
    errors = rng.uniform(0, 10, 5000)  # no relation at all: a flat (pooled) fit
    cal = fit_confidence_calibration(conf, errors, bins=8)
    assert np.all(np.diff(cal.sigma_px) <= 1e-9)
    assert np.ptp(cal.weights(conf)) < 0.6


def test_fit_needs_enough_keypoints_and_matching_shapes():
    assert fit_confidence_calibration(np.ones(10), np.ones(10), min_per_bin=50) is None
    assert fit_confidence_calibration(np.full(60, np.nan), np.ones(60)) is None
    with pytest.raises(ValueError, match="one shape"):
        fit_confidence_calibration(np.ones(100), np.ones(99))


def test_round_trip_and_validation():
    cal = ConfidenceCalibration(np.array([0.2, 0.5, 0.8]), np.array([6.0, 3.0, 1.5]), 900)
    back = ConfidenceCalibration.from_dict(cal.to_dict())
    np.testing.assert_allclose(back.sigma_px, cal.sigma_px)
    np.testing.assert_allclose(back.confidence, cal.confidence)
    assert back.num_keypoints == 900
    with pytest.raises(KeyError, match="sigma_px"):
        ConfidenceCalibration.from_dict({"confidence": [0.5]})
    with pytest.raises(ValueError, match="non-increasing"):
        ConfidenceCalibration(np.array([0.2, 0.5]), np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="increasing knots"):
        ConfidenceCalibration(np.array([0.5, 0.2]), np.array([2.0, 1.0]))
    with pytest.raises(ValueError, match="one shape"):
        ConfidenceCalibration(np.array([0.5]), np.array([2.0, 1.0]))
