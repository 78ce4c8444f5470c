"""Statistics over runs: mean with a percentile-bootstrap 95% CI, interquartile mean."""

from __future__ import annotations

import numpy as np


def bootstrap_ci(
    values, confidence: float = 0.95, resamples: int = 2000, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap CI of the mean (seeded, so plots are reproducible)."""
    return bootstrap_ci_of(values, np.mean, confidence, resamples, seed)


def interquartile_mean(values) -> float:
    """Mean of the middle 50% of values (robust to outlier seeds)."""
    x = np.sort(np.asarray(values, dtype=np.float64))
    n = x.size
    if n == 0:
        return float("nan")
    lo, hi = int(np.floor(0.25 * n)), int(np.ceil(0.75 * n))
    return float(x[lo:hi].mean()) if hi > lo else float(x.mean())


def bootstrap_ci_of(
    values, statistic=np.mean, confidence: float = 0.95, resamples: int = 2000, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap CI of any statistic that takes `axis=` (np.median, np.mean, ...)."""
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        return float("nan"), float("nan")
    if x.size == 1:
        return float(x[0]), float(x[0])
    rng = np.random.default_rng(seed)
    stats = statistic(x[rng.integers(0, x.size, size=(resamples, x.size))], axis=1)
    alpha = (1.0 - confidence) / 2.0
    return float(np.quantile(stats, alpha)), float(np.quantile(stats, 1.0 - alpha))


def summarize(values, confidence: float = 0.95, resamples: int = 2000, seed: int = 0) -> dict[str, float]:
    """n, mean with its bootstrap CI, median, IQM, std of one method's per-run scores."""
    x = np.asarray(values, dtype=np.float64)
    lo, hi = bootstrap_ci(x, confidence, resamples, seed)
    return {"n": int(x.size), "mean": float(x.mean()) if x.size else float("nan"),
            "ci_low": lo, "ci_high": hi,
            "median": float(np.median(x)) if x.size else float("nan"),
            "iqm": interquartile_mean(x), "std": float(x.std()) if x.size else float("nan")}


def performance_profile(values, taus) -> np.ndarray:
    """Fraction of runs whose score exceeds each threshold tau (Agarwal et al., 2021)."""
    x = np.asarray(values, dtype=np.float64)
    t = np.asarray(taus, dtype=np.float64)
    if x.size == 0:
        return np.full(t.shape, np.nan)
    return (x[None, :] > t[:, None]).mean(axis=1)
