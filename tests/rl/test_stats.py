import numpy as np
import pytest

from nerfrl.rl.stats import auc, iqm, mean_band, stratified_bootstrap_ci, wilson_interval


def test_iqm_of_known_arrays() -> None:
    assert iqm(np.arange(8)) == pytest.approx(3.5)  # middle four: 2, 3, 4, 5
    assert iqm(np.array([0.0, 1.0, 1.0, 100.0])) == pytest.approx(1.0)  # outliers trimmed
    assert iqm(np.arange(12).reshape(3, 4)) == pytest.approx(5.5)  # pooled over all entries


def test_bootstrap_ci_contains_point_and_is_stratified() -> None:
    rng = np.random.default_rng(0)
    scores = [rng.uniform(0, 1, 10), rng.uniform(0.5, 1, 6)]
    point, lo, hi = stratified_bootstrap_ci(scores, iqm, 0.95, 500, seed=1)
    assert point == pytest.approx(iqm(np.concatenate(scores)))
    assert lo <= point <= hi and hi - lo > 0.01
    assert stratified_bootstrap_ci(scores, iqm, 0.95, 500, seed=1) == (point, lo, hi)
    const = stratified_bootstrap_ci([np.full(5, 0.4)], np.mean, 0.95, 100)
    assert const == pytest.approx((0.4, 0.4, 0.4))


def test_auc_mean_band_and_wilson() -> None:
    assert auc(np.array([0, 10, 20]), np.array([0.0, 1.0, 1.0])) == pytest.approx(0.75)
    v = np.array([[0.0, 0.2], [0.2, 0.4], [0.4, 0.9]])
    mean, lo, hi = mean_band(v, 0.68)
    sem = v.std(axis=0, ddof=1) / np.sqrt(3)
    np.testing.assert_allclose(mean, [0.2, 0.5])
    np.testing.assert_allclose(hi - mean, 0.99446 * sem, rtol=1e-4)
    np.testing.assert_allclose(mean - lo, 0.99446 * sem, rtol=1e-4)
    lo, hi = wilson_interval(15, 30)
    assert lo == pytest.approx(0.3315, abs=1e-3) and hi == pytest.approx(0.6685, abs=1e-3)
    assert wilson_interval(0, 30)[0] == pytest.approx(0.0, abs=1e-12)
    assert wilson_interval(30, 30)[1] == pytest.approx(1.0)
    assert wilson_interval(30, 30)[0] == pytest.approx(0.8865, abs=1e-3)
