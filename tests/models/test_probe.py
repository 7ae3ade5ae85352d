"""Linear probe: recovers a linear state, rejects noise, ignores the latents' scale."""

import numpy as np
import pytest

from nerfrl.models.probe import ridge_r2


def test_probe_scores_linear_state_high_and_noise_low() -> None:
    rng = np.random.default_rng(0)
    y = rng.normal(size=(400, 3))
    episode = np.arange(400) // 4
    x = np.c_[y @ rng.normal(size=(3, 8)), rng.normal(size=(400, 4))]
    assert ridge_r2(x + 0.01 * rng.normal(size=x.shape), y, episode) > 0.99
    assert ridge_r2(1e-6 * x + 0.5, y, episode) > 0.99  # only the spread matters, not its scale
    assert ridge_r2(rng.normal(size=(400, 12)), y, episode) < 0.1


def test_probe_needs_both_splits_and_varying_targets() -> None:
    x = np.random.default_rng(1).normal(size=(10, 2))
    assert ridge_r2(x, np.zeros((10, 3)), np.arange(10)) is None
    assert ridge_r2(x, x, np.full(10, 5)) is None  # every episode in the test split


def test_freeze_and_report_probes_share_one_zero_spread_rule() -> None:
    """A latent dimension that does not vary (to rounding) is ignored, in both probes alike."""
    from nerfrl.models.report import PROBES

    rng = np.random.default_rng(2)
    y = rng.normal(size=(200, 2))
    episode = np.arange(200) // 4
    x = np.c_[y @ rng.normal(size=(2, 4)) + 0.1 * rng.normal(size=(200, 4))]
    flat = np.c_[x, 1.0 + 1e-14 * rng.normal(size=200)]  # spread 1e-14: rounding, not signal
    assert ridge_r2(flat, y, episode) == pytest.approx(ridge_r2(x, y, episode), abs=1e-9)
    test = episode % 5 == 0
    linear = PROBES["linear"]
    np.testing.assert_allclose(
        linear(flat[~test], y[~test], flat[test]), linear(x[~test], y[~test], x[test])
    )
