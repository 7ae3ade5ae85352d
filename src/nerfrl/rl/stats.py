"""Aggregate statistics for learning curves: IQM, stratified bootstrap CIs, AUC, mean and band.

Written with numpy/scipy only (rliable does not import in our environment); the definitions follow
Agarwal et al. 2021 ("Deep RL at the edge of the statistical precipice"): the IQM is the mean of
the middle 50% of all run scores, and CIs come from a percentile bootstrap that resamples runs
independently within each task (stratum).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy import stats as sps


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean of all entries (25% trimmed from each end, as rliable)."""
    flat = np.asarray(scores, dtype=np.float64).ravel()
    if flat.size == 0:
        raise ValueError("iqm of an empty array")
    return float(sps.trim_mean(flat, proportiontocut=0.25, axis=None))


def stratified_bootstrap_ci(
    scores: Sequence[np.ndarray],
    statistic: Callable[[np.ndarray], float] = iqm,
    confidence: float = 0.95,
    resamples: int = 2000,
    seed: int = 0,
) -> tuple[float, float, float]:
    """(point estimate, low, high) of `statistic` over the pooled runs of all tasks.

    scores: one 1-D array of run scores per task (stratum); runs are resampled with replacement
    within each task so every resample keeps the per-task run counts.
    """
    strata = [np.asarray(s, dtype=np.float64).ravel() for s in scores]
    if not strata or any(s.size == 0 for s in strata):
        raise ValueError("every stratum needs at least one run")
    point = statistic(np.concatenate(strata))
    rng = np.random.default_rng(seed)
    boot = np.empty(resamples)
    for b in range(resamples):
        boot[b] = statistic(np.concatenate([s[rng.integers(0, s.size, s.size)] for s in strata]))
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(boot, [alpha, 1.0 - alpha])
    return point, float(min(lo, point)), float(max(hi, point))


def auc(steps: np.ndarray, values: np.ndarray) -> float:
    """Area under the curve divided by the step span: the mean value over training, in [0, 1]
    for success rates, comparable across runs of different lengths."""
    x = np.asarray(steps, dtype=np.float64)
    y = np.asarray(values, dtype=np.float64)
    if x.size == 1:
        return float(y[0])
    return float(np.trapezoid(y, x) / (x[-1] - x[0]))


def mean_band(values: np.ndarray, confidence: float = 0.68) -> tuple[np.ndarray, ...]:
    """Mean over runs with a normal-approximation confidence band of the mean (as the paper's
    68% bands: about one standard error either side).

    values: [runs, points] -> (mean [points], low [points], high [points]); one run has no band.
    """
    v = np.asarray(values, dtype=np.float64)
    mean = v.mean(axis=0)
    if v.shape[0] < 2:
        return mean, mean.copy(), mean.copy()
    sem = v.std(axis=0, ddof=1) / np.sqrt(v.shape[0])
    half = sps.norm.ppf(0.5 + confidence / 2.0) * sem
    return mean, mean - half, mean + half


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion: well-behaved at 0% and 100% success."""
    if n <= 0:
        raise ValueError("wilson_interval needs n > 0")
    z = sps.norm.ppf(0.5 + confidence / 2.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))
