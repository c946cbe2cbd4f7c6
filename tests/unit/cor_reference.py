"""The paper's CoR taken literally (tests only): for every state, the mean over *all* states of
each set of ||s − x||², its square root Δ, and the kernel ratio t_A / (t_A + t_B). float64."""

from __future__ import annotations

import numpy as np


def brute_deltas(states, reward, safe, scale=None):
    """Δ_A, Δ_B per state: sqrt(mean_x ||(s − x)·scale||²) over every x of each set."""
    s = np.asarray(states, dtype=np.float64)
    w = 1.0 if scale is None else np.asarray(scale, dtype=np.float64)
    out = []
    for S in (np.asarray(reward, dtype=np.float64), np.asarray(safe, dtype=np.float64)):
        d = np.array([np.mean(np.sum(((x - S) * w) ** 2, axis=1)) for x in s])
        out.append(np.sqrt(d))
    return out[0], out[1]


def brute_cor(states, reward, safe, alpha=3.0, scale=None):
    """CoR(s) = t_A / (t_A + t_B), t_X = (1 + Δ_X/α)^(−(α+1)/2), reward set A, safe set B."""
    da, db = brute_deltas(states, reward, safe, scale)
    ta = (1.0 + da / alpha) ** (-(alpha + 1.0) / 2.0)
    tb = (1.0 + db / alpha) ** (-(alpha + 1.0) / 2.0)
    return ta / (ta + tb)


def params_of(reward, safe, alpha=3.0):
    """Closed-form statistics computed directly (mean, mean squared deviation) in float64."""
    from corkit.cor import CorParams

    A = np.asarray(reward, dtype=np.float64)
    B = np.asarray(safe, dtype=np.float64)
    mu_a, mu_b = A.mean(0), B.mean(0)
    return CorParams(mu_a, float(((A - mu_a) ** 2).sum(1).mean()), mu_b,
                     float(((B - mu_b) ** 2).sum(1).mean()), alpha)
