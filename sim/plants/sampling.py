"""Samples whose mean and standard deviation are exactly the paper's (Table I).

A plant has few leaves (6–23), so plain random draws miss a target mean by tens of per cent;
these draw a random shape and then fix its first two moments (population std, ddof = 0).
Some values may be fixed in advance (the tiny leaves); the rest carry the remaining moments.
"""

from __future__ import annotations

import numpy as np


def _rest_moments(n: int, mean: float, std: float, fixed: np.ndarray) -> tuple[float, float]:
    k = len(fixed)
    m = (n * mean - fixed.sum()) / (n - k)
    var = (n * (std**2 + mean**2) - np.sum(fixed**2)) / (n - k) - m**2
    return float(m), float(np.sqrt(max(var, (0.05 * m) ** 2)))


def bounded_normal(n: int, mean: float, std: float, lo: float, hi: float,
                   rng: np.random.Generator, fixed=()) -> np.ndarray:
    """``n`` values, ``fixed`` first, the rest normal-shaped in [lo, hi], moments exact
    (as far as the bounds allow)."""
    fixed = np.asarray(fixed, dtype=np.float64)
    k = len(fixed)
    m, s = _rest_moments(n, mean, std, fixed)
    for _ in range(20):  # a draw whose outlier the bounds cannot hold is redrawn
        x = rng.standard_normal(n - k)
        for _ in range(50):
            v = np.clip(m + s * (x - x.mean()) / max(x.std(), 1e-12), lo, hi)
            if abs(v.mean() - m) < 1e-9 * abs(m) and abs(v.std() - s) < 1e-9 * s:
                return np.concatenate([fixed, v])
            x = v
    return np.concatenate([fixed, v])


def positive_skewed(n: int, mean: float, std: float, rng: np.random.Generator,
                    fixed=()) -> np.ndarray:
    """``n`` positive values (``fixed`` first) with exact mean and std; the free ones are a
    power ``x**g`` of a log-normal draw, ``g`` found by bisection on the coefficient of
    variation, so they stay positive and right-skewed like real leaf areas."""
    fixed = np.asarray(fixed, dtype=np.float64)
    m, s = _rest_moments(n, mean, std, fixed)
    x = np.exp(0.5 * rng.standard_normal(n - len(fixed)))
    x = x / np.exp(np.log(x).mean())
    target = s / m

    def cv(g):
        y = x**g
        return y.std() / y.mean()

    lo, hi = 1e-4, 1.0
    while cv(hi) < target and hi < 64:
        hi *= 2
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cv(mid) < target else (lo, mid)
    y = x ** (0.5 * (lo + hi))
    return np.concatenate([fixed, y * (m / y.mean())])
