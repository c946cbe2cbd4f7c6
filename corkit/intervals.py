"""Small statistics without scipy: Student-t quantiles and 95 % intervals fit for each quantity.

Three interval kinds, so that no interval leaves the range its quantity lives in:

* ``real`` (reward, score: any sign) — the two-sided 95 % Student-t interval of the mean,
  mean ± t₀.₉₇₅,ₙ₋₁ · s / √n with the sample std s (ddof = 1);
* ``rate`` (success: 0/1 per episode) — the Wilson score interval of k successes in n,
  (p̂ + z²/2n ± z·√(p̂(1 − p̂)/n + z²/4n²)) / (1 + z²/n), z = Φ⁻¹(0.975); inside [0, 1] by
  construction and not degenerate at p̂ = 0 or 1;
* ``nonneg`` (cost, CV, crash, out-of-road: sums and counts ≥ 0, skewed) — the percentile
  bootstrap interval of the mean: 10 000 resamples with replacement (seeded, so a summary is
  reproducible), the 2.5 % and 97.5 % quantiles of the resampled means (inverted CDF); it lies
  inside [min, max] of the data, so never below 0.

The t CDF uses the regularised incomplete beta function (continued fraction, modified Lentz);
the quantile inverts it by bisection. Both are exact to ~1e-12 and cached per degrees of
freedom. A leaf module: numpy only.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Iterable

import numpy as np

Z95 = 1.959963984540054  # Φ⁻¹(0.975)
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
CI_METHODS = {
    "real": "student-t 95% two-sided: mean ± t(0.975, n-1) * std / sqrt(n), std with ddof=1",
    "rate": "wilson score 95% interval of the success proportion (z = 1.96)",
    "nonneg": "percentile bootstrap 95% interval of the mean (10000 resamples, seed 0, "
              "inverted-cdf quantiles 2.5% and 97.5%)",
}
CI_METHOD = CI_METHODS["real"]  # the Student-t interval (kept for callers of the old name)


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz)."""
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 300):
        m2 = 2 * m
        for aa in (m * (b - m) * x / ((qam + m2) * (a + m2)),
                   -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))):
            d = 1.0 + aa * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + aa / c
            c = c if abs(c) > tiny else tiny
            h *= d * c
        if abs(d * c - 1.0) < 1e-15:
            break
    return h


def _betainc(a: float, b: float, x: float) -> float:
    """Regularised incomplete beta I_x(a, b)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    log_front = (math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b)
                 + a * math.log(x) + b * math.log1p(-x))
    if x < (a + 1.0) / (a + b + 2.0):
        return math.exp(log_front) * _betacf(a, b, x) / a
    return 1.0 - math.exp(log_front) * _betacf(b, a, 1.0 - x) / b


def t_cdf(t: float, df: float) -> float:
    """CDF of Student's t distribution with ``df`` degrees of freedom."""
    tail = 0.5 * _betainc(df / 2.0, 0.5, df / (df + t * t))
    return 1.0 - tail if t >= 0 else tail


@lru_cache(maxsize=256)
def t_quantile(p: float, df: float) -> float:
    """Inverse CDF of Student's t (bisection on :func:`t_cdf`; no scipy needed)."""
    if not 0.0 < p < 1.0 or df <= 0:
        raise ValueError(f"t_quantile needs 0 < p < 1 and df > 0 (got p={p}, df={df})")
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < p:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)


def t_interval(x: np.ndarray) -> tuple[float, float]:
    """Two-sided 95 % Student-t interval of the mean of ``x`` (at least two values)."""
    x = np.asarray(x, dtype=np.float64)
    mean, half = float(x.mean()), t_quantile(0.975, x.size - 1) * float(x.std(ddof=1)) / math.sqrt(x.size)
    return mean - half, mean + half


def wilson_interval(successes: float, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a proportion ``successes / n`` (inside [0, 1])."""
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"wilson_interval needs 0 ≤ successes ≤ n and n ≥ 1 (got {successes}, {n})")
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z2 / (4 * n * n)) / denom
    # exact ends at p̂ = 0 and 1 (the formula gives 0 and 1 up to rounding)
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def bootstrap_mean_interval(x: Iterable[float], level: float = 0.95, resamples: int = BOOTSTRAP_RESAMPLES,
                            seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean: the (1 − level)/2 and (1 + level)/2
    inverted-CDF quantiles of the means of ``resamples`` resamples drawn with replacement."""
    x = np.asarray(list(x), dtype=np.float64)
    if x.size == 0:
        raise ValueError("bootstrap_mean_interval needs at least one value")
    if np.all(x == x[0]):
        return float(x[0]), float(x[0])
    rng = np.random.default_rng(seed)
    means = np.empty(resamples, dtype=np.float64)
    chunk = max(1, min(resamples, (1 << 22) // x.size))  # index blocks of ≤ 4 M entries
    for lo in range(0, resamples, chunk):
        hi = min(resamples, lo + chunk)
        means[lo:hi] = x[rng.integers(0, x.size, size=(hi - lo, x.size))].mean(axis=1)
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(means, [tail, 1.0 - tail], method="inverted_cdf")
    return float(low), float(high)


def summarize(values: Iterable[float | None], kind: str = "real") -> dict[str, object]:
    """``{mean, std, ci95, ci_method}`` of the non-None values; ``ci95`` is ``[low, high]``
    (the interval of ``kind``, see the module docstring), None with fewer than two values."""
    if kind not in CI_METHODS:
        raise ValueError(f"unknown interval kind {kind!r}; known: {', '.join(CI_METHODS)}")
    x = np.asarray([v for v in values if v is not None], dtype=np.float64)
    if x.size == 0:
        return {"mean": None, "std": None, "ci95": None, "ci_method": kind}
    mean = float(x.mean())
    if x.size < 2:
        return {"mean": mean, "std": None, "ci95": None, "ci_method": kind}
    if kind == "rate":
        low, high = wilson_interval(float(x.sum()), int(x.size))
    elif kind == "nonneg":
        low, high = bootstrap_mean_interval(x)
    else:
        low, high = t_interval(x)
    return {"mean": mean, "std": float(x.std(ddof=1)), "ci95": [low, high], "ci_method": kind}
