"""Success rates with 95% confidence intervals (Wilson score interval: sane at 0% and 100% and small N)."""

from __future__ import annotations

import math


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Two-sided interval for a binomial proportion, as fractions in [0, 1]; (0, 1) when n == 0."""
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def success_summary(successes: list[bool]) -> dict:
    """{"n", "successes", "pc_success", "ci95": [lo, hi]} with percentages."""
    n, k = len(successes), int(sum(bool(s) for s in successes))
    lo, hi = wilson_interval(k, n)
    return {"n": n, "successes": k, "pc_success": 100.0 * k / n if n else float("nan"),
            "ci95": [100.0 * lo, 100.0 * hi]}
