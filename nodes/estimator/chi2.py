"""Chi-square distribution function and quantiles (no scipy in the project's dependencies).

``chi2_cdf(x, k) = P(k/2, x/2)``, the regularised lower incomplete gamma function, by its
power series for x < a + 1 and by Lentz's continued fraction for Q = 1 - P otherwise
(Numerical Recipes, 3rd ed., section 6.2); ``chi2_ppf`` inverts it by bisection.
Used for the Mahalanobis gate of the pose fixes and for the consistency bounds in the tests.
"""
from __future__ import annotations

import math

__all__ = ["chi2_cdf", "chi2_ppf"]

_EPS = 1e-15
_MAX_ITER = 100_000


def _gamma_p_series(a: float, x: float) -> float:
    term = total = 1.0 / a
    ap = a
    for _ in range(_MAX_ITER):
        ap += 1.0
        term *= x / ap
        total += term
        if abs(term) < abs(total) * _EPS:
            break
    return total * math.exp(-x + a * math.log(x) - math.lgamma(a))


def _gamma_q_continued_fraction(a: float, x: float) -> float:
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, _MAX_ITER):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < _EPS:
            break
    return h * math.exp(-x + a * math.log(x) - math.lgamma(a))


def chi2_cdf(x: float, dof: float) -> float:
    """P(X <= x) for X ~ chi-square with ``dof`` degrees of freedom."""
    if dof <= 0:
        raise ValueError(f"chi2_cdf: dof must be > 0, got {dof}")
    if x <= 0.0:
        return 0.0
    a, h = 0.5 * dof, 0.5 * x
    if h < a + 1.0:
        return min(1.0, _gamma_p_series(a, h))
    return max(0.0, 1.0 - _gamma_q_continued_fraction(a, h))


def chi2_ppf(p: float, dof: float) -> float:
    """The p-quantile of the chi-square distribution with ``dof`` degrees of freedom."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"chi2_ppf: p must be in (0, 1), got {p}")
    lo, hi = 0.0, max(1.0, dof)
    while chi2_cdf(hi, dof) < p:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_cdf(mid, dof) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)
