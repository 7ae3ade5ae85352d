"""Linear probe: how much of the expert state a frozen representation carries, before any RL.

A ridge regression from standardised latents to targets, fitted on most episodes and scored by
R^2 on the rest. Cheap enough to run at every `freeze`, so a collapsed or state-blind encoder
shows up before an hour of PPO is spent on it. The representation report (models.report) reads
its linear probes through the same `ridge_predict` and `r2`.
"""

from __future__ import annotations

import numpy as np

SPREAD = 1e-12
"""A feature's std, or a target's total sum of squares, at or below this counts as no spread."""


def standardise(fit: np.ndarray, *others: np.ndarray) -> list[np.ndarray]:
    """Scale features by the fit set's mean and std (a latent varying at 1e-6 still counts;
    one without spread is only centred)."""
    mu, sd = fit.mean(0), fit.std(0)
    sd = np.where(sd > SPREAD, sd, 1.0)
    return [(x - mu) / sd for x in (fit, *others)]


def ridge_predict(
    x: np.ndarray, y: np.ndarray, x_test: np.ndarray, alpha: float = 1.0
) -> np.ndarray:
    """Ridge regression (unshrunk intercept) on standardised features.

    x: [N, D]; y: [N, d]; x_test: [M, D] -> predictions [M, d]."""
    a, t = standardise(x, x_test)
    a, t = np.c_[a, np.ones(len(a))], np.c_[t, np.ones(len(t))]
    reg = alpha * np.eye(a.shape[1])
    reg[-1, -1] = 0.0
    w = np.linalg.solve(a.T @ a + reg, a.T @ y)
    return t @ w


def r2(pred: np.ndarray, truth: np.ndarray) -> float:
    """Coefficient of determination (1: exact, 0: as good as the mean), pooled over the columns
    of [N] or [N, d] targets; NaN without two samples or without spread to explain."""
    if len(truth) < 2:
        return float("nan")
    total = float(((truth - truth.mean(0)) ** 2).sum())
    return float("nan") if total <= SPREAD else 1.0 - float(((truth - pred) ** 2).sum()) / total


def ridge_r2(
    x: np.ndarray, y: np.ndarray, episode: np.ndarray, test_every: int = 5, alpha: float = 1.0
) -> float | None:
    """Held-out R^2 of ridge(x -> y), pooled over coordinates; test set: episodes whose
    id % test_every == 0.

    x: [N, D] latents; y: [N, ...] targets (flattened); episode: [N]. None when a split is
    empty or the test targets do not vary.
    """
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64).reshape(len(y), -1)
    test = np.asarray(episode) % test_every == 0
    if test.all() or not test.any():
        return None
    score = r2(ridge_predict(x[~test], y[~test], x[test], alpha), y[test])
    return None if np.isnan(score) else score
