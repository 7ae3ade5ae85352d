"""Linear probe: how much of the expert state a frozen representation carries, before any RL.

A ridge regression from standardised latents to the dataset's keypoints, fitted on most episodes
and scored (R^2, pooled over coordinates) on the rest. Cheap enough to run at every `freeze`, so a
collapsed or state-blind encoder shows up before an hour of PPO is spent on it.
"""

from __future__ import annotations

import numpy as np


def ridge_r2(
    x: np.ndarray, y: np.ndarray, episode: np.ndarray, test_every: int = 5, alpha: float = 1.0
) -> float | None:
    """Held-out R^2 of ridge(x -> y); test set: episodes whose id % test_every == 0.

    x: [N, D] latents; y: [N, ...] targets (flattened); episode: [N]. Features are standardised
    on the training split, so a latent that varies only at 1e-6 still counts. None when a split
    is empty or the test targets do not vary.
    """
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64).reshape(len(y), -1)
    test = np.asarray(episode) % test_every == 0
    if test.all() or not test.any():
        return None
    mu, sd = x[~test].mean(0), x[~test].std(0)
    xs = np.c_[(x - mu) / np.where(sd > 0, sd, 1.0), np.ones(len(x))]
    a = xs[~test]
    reg = alpha * np.eye(a.shape[1])
    reg[-1, -1] = 0.0  # the intercept is not shrunk
    w = np.linalg.solve(a.T @ a + reg, a.T @ y[~test])
    residual = ((y[test] - xs[test] @ w) ** 2).sum()
    total = ((y[test] - y[test].mean(0)) ** 2).sum()
    return None if total <= 0 else float(1.0 - residual / total)
