"""Temperature scaling and the calibration error: an over-confident head is found over-confident,
and the fitted temperature brings its error down without changing a single argmax."""

from __future__ import annotations

import numpy as np

from scenepolicy.training.calibration import expected_calibration_error, fit_temperature, fold_temperature, softmax


def _overconfident(n=3000, c=4, seed=0):
    rng = np.random.default_rng(seed)
    y = rng.integers(0, c, n)
    logits = rng.normal(0, 1, (n, c))
    logits[np.arange(n), y] += 1.5  # about 70 % right; the true posterior's logits are 1.5 x these
    return logits * 6.0, y  # then sharpened: scores near 1 for answers right 70 % of the time


def test_temperature_scaling_lowers_the_calibration_error_and_keeps_the_argmax():
    logits, y = _overconfident()
    before = expected_calibration_error(softmax(logits), y)
    t = fit_temperature(logits[:1500], y[:1500])
    after = expected_calibration_error(softmax(logits[1500:] / t), y[1500:])
    assert t > 2.0 and before > 0.15 and after < 0.05
    assert (softmax(logits / t).argmax(1) == logits.argmax(1)).all()


def test_a_calibrated_head_is_left_near_temperature_one():
    logits, y = _overconfident(seed=1)
    logits = logits / 4.0  # 1.5 x the noisy scores: the Bayes posterior, calibrated by construction
    assert 0.8 < fit_temperature(logits, y) < 1.25


def test_folding_the_temperature_into_the_layer_gives_the_same_probabilities():
    rng = np.random.default_rng(2)
    w, b, x = rng.normal(size=(3, 8)), rng.normal(size=3), rng.normal(size=(5, 8))
    w2, b2 = fold_temperature(w, b, 2.5)
    np.testing.assert_allclose(softmax(x @ w2.T + b2), softmax((x @ w.T + b) / 2.5), rtol=1e-12)
