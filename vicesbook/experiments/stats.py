"""Intervals over seeds that mean what they say at 2-5 seeds.

With n = 3 seeds the percentile bootstrap's "95 % CI" of the mean is exactly the range of the
seeds (every resample equals the smallest seed with probability 1/27 > 2.5 %): it is a range,
whose coverage of the true mean is far below 95 %. The Student-t interval,

    mean +- t(1 - alpha / 2, n - 1) s / sqrt(n),

covers the mean with probability 1 - alpha for roughly normal per-seed values at any n >= 2,
and is honest about how little 2-5 seeds say: t(0.975, 1) = 12.7, t(0.975, 4) = 2.78. The
difference of two spaces' means uses Welch's interval (unequal variances, Welch-Satterthwaite
degrees of freedom). These are tranche 2's intervals (``data/campaign/plan.toml``,
``[tranche2.statistics]``); tranche 1's registered verdicts keep their bootstrap
(:func:`bootstrap_ci`, :func:`bootstrap_diff_ci`: percentile bootstrap over seeds).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats as _st


def _clean(values) -> np.ndarray:
    return np.asarray([v for v in values if v is not None and not math.isnan(v)], dtype=float)


def t_interval(values, confidence: float = 0.95) -> tuple[float, float, float, int]:
    """``(mean, low, high, n)`` of the Student-t interval of the mean (NaN dropped); NaNs for
    n = 0, and no interval (NaN bounds) for n = 1; all seeds equal: the value itself."""
    x = _clean(values)
    n = x.size
    if n == 0:
        return math.nan, math.nan, math.nan, 0
    mean = float(x.mean())
    if n == 1:
        return mean, math.nan, math.nan, 1
    half = float(_st.t.ppf(0.5 + confidence / 2.0, n - 1) * x.std(ddof=1) / math.sqrt(n))
    return mean, mean - half, mean + half, n


def welch_interval(a, b, confidence: float = 0.95) -> tuple[float, float, float]:
    """``mean(a) - mean(b)`` and its Welch interval (NaN dropped). NaN bounds when a side has
    fewer than two values; both sides without spread: the difference itself."""
    x, y = _clean(a), _clean(b)
    if x.size == 0 or y.size == 0:
        return math.nan, math.nan, math.nan
    diff = float(x.mean() - y.mean())
    if x.size < 2 or y.size < 2:
        return diff, math.nan, math.nan
    vx, vy = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
    se2 = vx + vy
    if se2 == 0:
        return diff, diff, diff
    df = se2 * se2 / (vx * vx / (x.size - 1) + vy * vy / (y.size - 1))
    half = float(_st.t.ppf(0.5 + confidence / 2.0, df) * math.sqrt(se2))
    return diff, diff - half, diff + half


def per_seed_text(values: dict, digits: int = 3) -> str:
    """``"s0 0.95, s1 1, ..."``: the per-seed values beside an aggregate."""
    return ", ".join(f"s{k} {v:.{digits}g}" for k, v in sorted(values.items()))


def bootstrap_ci(values, confidence: float = 0.95, samples: int = 10_000,
                 seed: int = 0) -> tuple[float, float, float, int]:
    """Mean and percentile-bootstrap CI of the mean over ``values`` (NaN dropped):
    ``(mean, low, high, n)``; NaNs for n = 0, the value itself for n = 1."""
    x = np.asarray([v for v in values if v is not None and not np.isnan(v)], dtype=float)
    n = x.size
    if n == 0:
        return math.nan, math.nan, math.nan, 0
    if n == 1 or np.all(x == x[0]):
        return float(x.mean()), float(x[0] if n == 1 else x.mean()), float(
            x[0] if n == 1 else x.mean()), n
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, n, size=(samples, n))].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    return (float(x.mean()), float(np.quantile(means, alpha)),
            float(np.quantile(means, 1.0 - alpha)), n)


def bootstrap_diff_ci(base, other, confidence: float = 0.95, samples: int = 10_000,
                      seed: int = 0) -> tuple[float, float, float]:
    """``mean(other) - mean(base)`` and its percentile-bootstrap CI, the two groups resampled
    independently (``other``'s draws first, with :func:`bootstrap_ci`'s generator, so against
    a constant ``base`` the interval is ``other``'s own, shifted). NaN dropped; NaNs when a
    group is empty or holds an infinite value (a run that never reached a level)."""
    a, b = (np.asarray([v for v in g if v is not None and not np.isnan(v)], dtype=float)
            for g in (base, other))
    if a.size == 0 or b.size == 0 or not (np.isfinite(a).all() and np.isfinite(b).all()):
        return math.nan, math.nan, math.nan
    diff = float(b.mean() - a.mean())
    rng = np.random.default_rng(seed)
    means_b = b[rng.integers(0, b.size, size=(samples, b.size))].mean(axis=1)
    means_a = a[rng.integers(0, a.size, size=(samples, a.size))].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    d = means_b - means_a
    return diff, float(np.quantile(d, alpha)), float(np.quantile(d, 1.0 - alpha))


__all__ = ["bootstrap_ci", "bootstrap_diff_ci", "t_interval", "welch_interval",
           "per_seed_text"]
