"""Statistics of episode batches for reports: rates with Wilson score intervals."""

from __future__ import annotations

import math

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
