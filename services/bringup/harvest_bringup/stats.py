"""Statistics for the harvesting experiment (paper Table III): Wilson intervals on every harvest success
rate H, an exact paired comparison of two models on the same seeded scenes (McNemar), and R-squared between
subset mAP@50 and H across occlusion levels. Pure Python/numpy, no SciPy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = ["mcnemar_exact", "r_squared", "wilson_interval"]


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (well-behaved at 0 and n, unlike the normal one)."""
    if n <= 0:
        return (0.0, 1.0)
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, {n}], got {successes}")
    z = _z(confidence)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _z(confidence: float) -> float:
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    # inverse of the standard normal CDF by bisection on erf (no SciPy needed)
    target = 0.5 + confidence / 2
    lo, hi = 0.0, 10.0
    for _ in range(100):
        mid = (lo + hi) / 2
        if 0.5 * (1 + math.erf(mid / math.sqrt(2))) < target:
            lo = mid
        else:
            hi = mid
    return (lo + hi) / 2


def mcnemar_exact(a: Sequence[bool], b: Sequence[bool]) -> dict:
    """Exact (binomial) McNemar test of paired outcomes ``a[i]`` vs ``b[i]`` on the same trial i.

    Only discordant pairs count: b01 (a failed, b succeeded) and b10. Two-sided p-value of b10 under
    Binomial(b01 + b10, 0.5).
    """
    if len(a) != len(b):
        raise ValueError(f"paired outcomes need equal lengths, got {len(a)} and {len(b)}")
    b10 = sum(1 for x, y in zip(a, b, strict=True) if x and not y)
    b01 = sum(1 for x, y in zip(a, b, strict=True) if y and not x)
    n = b10 + b01
    if n == 0:
        p = 1.0
    else:
        k = min(b10, b01)
        tail = sum(math.comb(n, i) for i in range(k + 1)) / 2**n
        p = min(1.0, 2 * tail)
    return {"pairs": len(a), "a_only": b10, "b_only": b01, "p_value": p}


def r_squared(x: Sequence[float], y: Sequence[float]) -> float | None:
    """Coefficient of determination of the least-squares line y ~ x (the paper's mAP@50 vs H fit)."""
    if len(x) != len(y):
        raise ValueError("x and y need equal lengths")
    pts = [(float(u), float(v)) for u, v in zip(x, y, strict=True) if u is not None and v is not None]
    if len(pts) < 3:
        return None
    mx = sum(u for u, _ in pts) / len(pts)
    my = sum(v for _, v in pts) / len(pts)
    sxx = sum((u - mx) ** 2 for u, _ in pts)
    syy = sum((v - my) ** 2 for _, v in pts)
    sxy = sum((u - mx) * (v - my) for u, v in pts)
    if sxx == 0 or syy == 0:
        return None
    return sxy * sxy / (sxx * syy)
