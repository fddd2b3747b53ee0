"""Statistics of episode batches for reports: rates with Wilson score intervals, means with bootstrap intervals."""

from __future__ import annotations

import math

import numpy as np

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """95 % Wilson score interval (lo, hi) of the rate successes / n; (NaN, NaN) when n = 0.

    .. math:: \\frac{p + z^2/2n \\pm z\\sqrt{p(1-p)/n + z^2/4n^2}}{1 + z^2/n}
    """
    if n == 0:
        return (float("nan"), float("nan"))
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, n], got {successes} of {n}")
    p = successes / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def with_intervals(summary: dict) -> dict:
    """A `mppi.runner.summarize` dict with `<rate>_ci95` Wilson intervals added for its three rates."""
    n = summary["episodes"]
    out = dict(summary)
    for rate in ("success", "failure", "timeout"):
        out[f"{rate}_ci95"] = wilson_interval(int(round(summary[f"{rate}_rate"] * n)), n)
    return out


def bootstrap_mean_interval(values, resamples: int = 10_000, seed: int = 0, level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval (lo, hi) of the mean of `values` (n,): `resamples` resamples of size n
    with replacement (numpy generator `seed`); (NaN, NaN) when there are no values."""
    v = np.asarray(values, float).ravel()
    if v.size == 0:
        return (float("nan"), float("nan"))
    if not np.all(np.isfinite(v)):
        raise ValueError("values must be finite")
    if not (isinstance(resamples, int) and resamples > 0 and 0 < level < 1):
        raise ValueError(f"resamples must be an int > 0 and level in (0, 1), got {resamples!r}, {level!r}")
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, (resamples, v.size))].mean(1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return (float(lo), float(hi))
