"""How well a CoR kernel separates the two expert sets, measured on held-out episodes.

A kernel guides training only if two things hold on expert-like states:

1. it *ranks* them: a reward-expert state scores above a safe-expert state. Measured by the
   held-out ROC-AUC, the Mann–Whitney statistic with positives = reward set A::

       AUC = P(CoR(a) > CoR(b)) + ½ P(CoR(a) = CoR(b)),   a ~ held-out A, b ~ held-out B
           = (R_A − n_A (n_A + 1) / 2) / (n_A n_B)

   where R_A is the sum of the ranks of A's scores in the pooled sample (ranks 1 … n_A + n_B,
   ties given their average rank). 0.5 is a coin flip, 1 a perfect ranking.

2. it *varies*: CoR spans enough of (0, 1) that λ·CoR moves the shaped reward and cost. Measured
   by the spread q95 − q05 of CoR over the held-out states of both sets, each set weighted ½
   (so a large set does not drown a small one). The per-step shaping range is
   λr·(q95 − q05) on the reward and λc·(q95 − q05) on the cost.

Held-out means: each set's episodes are split, seeded, into a fit part and a held-out part
(:func:`split_rows`); the kernel is fitted on the fit parts and evaluated on held-out states,
so a kernel that memorises its states (kNN with small K) is not flattered by scoring them.

Pure functions on arrays; :mod:`corkit.store.fit` runs them on a store.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from corkit.errors import CorkitError

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
QUANTILE_KEYS = ("q05", "q25", "q50", "q75", "q95")
# A kernel "separates" the experts when its held-out AUC is at least MIN_AUC and CoR spans at
# least MIN_SPREAD between q05 and q95 of the experts' held-out states. The paper's formula on
# scripted controllers gives an AUC near 0.6 and a spread near 0.03 (see issue 15); 0.25 is a
# quarter of the unit interval: λr·0.25 = 0.025 per step at the paper's λr = 0.1.
MIN_AUC = 0.75
MIN_SPREAD = 0.25


def average_ranks(x: Any) -> np.ndarray:
    """Ranks 1 … n of ``x`` (float64), tied values sharing the mean of their ranks."""
    v = np.asarray(x, dtype=np.float64).ravel()
    if np.isnan(v).any():
        raise CorkitError("cannot rank NaN scores")
    n = v.size
    order = np.argsort(v, kind="mergesort")
    sv = v[order]
    # first index of each run of equal values in the sorted array
    starts = np.flatnonzero(np.r_[True, sv[1:] != sv[:-1]])
    ends = np.r_[starts[1:], n]                       # exclusive
    run_rank = (starts + 1 + ends) / 2.0              # mean of ranks starts+1 … ends
    ranks = np.empty(n, dtype=np.float64)
    ranks[order] = np.repeat(run_rank, ends - starts)
    return ranks


def roc_auc(positive: Any, negative: Any) -> float:
    """ROC-AUC of scores (positives should score higher), by ranks (Mann–Whitney U / n_A n_B)."""
    a = np.asarray(positive, dtype=np.float64).ravel()
    b = np.asarray(negative, dtype=np.float64).ravel()
    if a.size == 0 or b.size == 0:
        raise CorkitError("AUC needs at least one score on each side")
    ranks = average_ranks(np.concatenate([a, b]))
    r_a = float(ranks[:a.size].sum())
    return (r_a - a.size * (a.size + 1) / 2.0) / (a.size * b.size)


def weighted_quantiles(samples: list[Any], qs: tuple[float, ...] = QUANTILES) -> np.ndarray:
    """Quantiles of the mixture that gives each sample equal total weight (inverted CDF).

    With equal sizes this is ``np.quantile(np.concatenate(samples), qs, method="inverted_cdf")``:
    the smallest value v with F(v) ≥ q, F the mixture's CDF.
    """
    parts = [np.asarray(s, dtype=np.float64).ravel() for s in samples]
    if not parts or any(p.size == 0 for p in parts):
        raise CorkitError("weighted quantiles need non-empty samples")
    v = np.concatenate(parts)
    w = np.concatenate([np.full(p.size, 1.0 / p.size) for p in parts])
    order = np.argsort(v, kind="mergesort")
    cdf = np.cumsum(w[order]) / len(parts)
    # cumulative sums of 1/n round; a tiny slack keeps F = q exactly at its sample
    idx = np.searchsorted(cdf, np.asarray(qs, dtype=np.float64) - 1e-12, side="left")
    return v[order][np.minimum(idx, v.size - 1)]


def ranges_rows(ranges: np.ndarray) -> np.ndarray:
    """Row indices of ``(n, 2)`` [start, stop) ranges, in order."""
    r = np.asarray(ranges, dtype=np.int64).reshape(-1, 2)
    if r.size == 0:
        return np.zeros(0, dtype=np.int64)
    return np.concatenate([np.arange(a, b) for a, b in r])


@dataclass(frozen=True)
class Split:
    """Episodes (row ranges [start, stop)) of one set kept for fitting and held out."""

    fit: np.ndarray        # (n_fit, 2) ranges, ascending
    held_out: np.ndarray   # (n_held, 2) ranges, ascending
    unit: str              # "episodes" (the rule) or "rows" (a one-episode set: its last rows)

    @property
    def fit_rows(self) -> np.ndarray:
        return ranges_rows(self.fit)

    @property
    def held_out_rows(self) -> np.ndarray:
        return ranges_rows(self.held_out)

    def to_dict(self) -> dict[str, Any]:
        n = lambda r: int((r[:, 1] - r[:, 0]).sum())  # noqa: E731
        return {"unit": self.unit, "fit_episodes": int(len(self.fit)),
                "held_out_episodes": int(len(self.held_out)), "fit_states": n(self.fit),
                "held_out_states": n(self.held_out)}


def split_ranges(ranges: Any, fraction: float, rng: np.random.Generator) -> Split:
    """Hold out ``round(fraction · episodes)`` whole episodes (at least one, at most all but one),
    chosen by ``rng``. A set of one episode holds out its last ``fraction`` of rows instead."""
    if not (0.0 < fraction < 1.0):
        raise CorkitError(f"--holdout must be between 0 and 1 (exclusive), got {fraction}")
    r = np.asarray(ranges, dtype=np.int64).reshape(-1, 2)
    n_eps = len(r)
    if n_eps == 0 or int((r[:, 1] - r[:, 0]).sum()) < 2:
        raise CorkitError("a held-out split needs at least two states in each expert set")
    if n_eps == 1:
        lo, hi = int(r[0, 0]), int(r[0, 1])
        cut = hi - max(1, min(hi - lo - 1, int(round(fraction * (hi - lo)))))
        return Split(np.array([[lo, cut]]), np.array([[cut, hi]]), "rows")
    n_held = min(n_eps - 1, max(1, int(round(fraction * n_eps))))
    held = np.zeros(n_eps, dtype=bool)
    held[rng.choice(n_eps, size=n_held, replace=False)] = True
    return Split(r[~held], r[held], "episodes")


def stride_sample(rows: np.ndarray, cap: int) -> np.ndarray:
    """At most ``cap`` of ``rows`` at a regular stride (deterministic, spread over episodes)."""
    if rows.size <= cap:
        return rows
    return rows[np.linspace(0, rows.size - 1, cap).round().astype(np.int64)]


@dataclass
class Separation:
    """Held-out separation of one kernel (what ``fit`` reports per kernel)."""

    kernel: str
    params: dict[str, Any]
    auc: float
    quantiles: dict[str, dict[str, float]]   # set → q05 … q95, mean, own_side
    spread: float                            # q95 − q05, both sets weighted ½
    shaping_range: dict[str, float]          # reward: λr·spread, cost: λc·spread
    separated: bool
    problems: list[str] = field(default_factory=list)
    fit_seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"kernel": self.kernel, "params": self.params, "auc": self.auc,
                "quantiles": self.quantiles, "spread": self.spread,
                "shaping_range": self.shaping_range, "separated": self.separated,
                "problems": list(self.problems), "fit_seconds": self.fit_seconds}


def set_summary(values: np.ndarray, set_name: str) -> dict[str, float]:
    v = np.asarray(values, dtype=np.float64)
    q = np.quantile(v, QUANTILES)
    own = float((v > 0.5).mean() if set_name == "reward" else (v < 0.5).mean())
    return {**{k: float(x) for k, x in zip(QUANTILE_KEYS, q)}, "mean": float(v.mean()),
            "own_side": own}


def separation(kernel: str, params: dict[str, Any], cor_reward: Any, cor_safe: Any,
               lambda_r: float, lambda_c: float, fit_seconds: float = 0.0) -> Separation:
    """The separation numbers from CoR of held-out reward-set and safe-set states."""
    a = np.asarray(cor_reward, dtype=np.float64)
    b = np.asarray(cor_safe, dtype=np.float64)
    auc = roc_auc(a, b)
    q = weighted_quantiles([a, b], (0.05, 0.95))
    spread = float(q[1] - q[0])
    problems = []
    if not auc >= MIN_AUC:
        problems.append(f"held-out AUC {auc:.3f} < {MIN_AUC}: CoR hardly ranks reward-expert "
                        f"states above safe-expert ones")
    if not spread >= MIN_SPREAD:
        problems.append(f"CoR spans only {spread:.3g} between q05 and q95 of the experts' "
                        f"held-out states (< {MIN_SPREAD}; per step λr·{spread:.3g} = "
                        f"{lambda_r * spread:.2g} on the reward, λc·{spread:.3g} = "
                        f"{lambda_c * spread:.2g} on the cost): too little to guide")
    return Separation(kernel, dict(params), float(auc),
                      {"reward": set_summary(a, "reward"), "safe": set_summary(b, "safe")},
                      spread, {"reward": lambda_r * spread, "cost": lambda_c * spread},
                      not problems, problems, float(fit_seconds))

