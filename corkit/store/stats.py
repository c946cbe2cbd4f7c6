"""CoR sufficient statistics: streaming, mergeable, float64.

Per expert set we keep ``count``, the per-dimension ``mean`` and ``m2`` (the per-dimension sum of
squared deviations from the mean). They are computed per chunk with a two-pass float64 formula
and combined with the pairwise update of Chan, Golub & LeVeque::

    n = n_a + n_b,   δ = mean_b − mean_a,
    mean = mean_a + δ · n_b / n,   m2 = m2_a + m2_b + δ² · n_a · n_b / n

which is exact in real arithmetic, so shards merge to the whole to float64 rounding. From them::

    μ_X   = mean
    msd_X = mean_x ||x − μ_X||² = sum(m2) / n

Per-dimension m2 (not just its sum) is kept so that ``--normalize standard`` can rescale the
deviations by the pooled standard deviation without reading the data again.

:class:`CorStats` is what ``corkit fit`` writes into a store (``stats.json``; JSON floats use
Python's round-trip repr, so float64 values survive exactly). Besides the statistics it names
the fitted *kernel* (``paper``, ``knn`` or ``classifier``, see :mod:`corkit.store.kernels`): its
parameters, the files it keeps in the store (name, bytes, sha256 each) and what fit measured
about it. Format 2 added the kernel; a format-1 file reads as the paper kernel.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np

from corkit.cor import CorParams, check_alpha
from corkit.errors import CorkitError
from corkit.store.kernels import KERNELS

NORMALIZE = ("none", "standard")
STATS_FORMAT = "corkit-stats/2"
STATS_FORMATS_READ = ("corkit-stats/1", STATS_FORMAT)
PAPER_KERNEL: dict[str, Any] = {"name": "paper", "params": {}, "files": {}, "info": {}}
# Under --normalize standard a dimension whose pooled std is below this is left unscaled
# (dividing by ~0 would let a constant feature dominate every distance).
MIN_STD = 1e-8


@dataclass(frozen=True)
class SetStats:
    """Count, per-dim mean and per-dim sum of squared deviations of a set of states."""

    count: int
    mean: np.ndarray
    m2: np.ndarray

    @classmethod
    def empty(cls, dim: int) -> "SetStats":
        return cls(0, np.zeros(dim), np.zeros(dim))

    @classmethod
    def from_array(cls, x: Any) -> "SetStats":
        """Two-pass float64 statistics of one chunk (rows are states)."""
        a = np.asarray(x)
        if a.ndim != 2:
            raise CorkitError(f"statistics need a 2-D array of states, got shape {a.shape}")
        if a.shape[0] == 0:
            return cls.empty(a.shape[1])
        a = a.astype(np.float64, copy=False)
        mean = a.mean(axis=0)
        dev = a - mean
        return cls(int(a.shape[0]), mean, np.einsum("ij,ij->j", dev, dev))

    @property
    def dim(self) -> int:
        return int(self.mean.shape[0])

    @property
    def msd(self) -> float:
        """Mean squared deviation mean_x ||x − μ||² (0 for an empty set)."""
        return float(self.m2.sum() / self.count) if self.count else 0.0

    @property
    def var(self) -> np.ndarray:
        """Per-dimension population variance."""
        return self.m2 / self.count if self.count else np.zeros_like(self.m2)

    def merge(self, other: "SetStats") -> "SetStats":
        if other.dim != self.dim:
            raise CorkitError(f"cannot merge statistics of dim {self.dim} and {other.dim}")
        if other.count == 0:
            return self
        if self.count == 0:
            return other
        n = self.count + other.count
        delta = other.mean - self.mean
        mean = self.mean + delta * (other.count / n)
        m2 = self.m2 + other.m2 + delta * delta * (self.count * other.count / n)
        return SetStats(n, mean, m2)

    def to_dict(self) -> dict[str, Any]:
        return {"count": self.count, "mean": self.mean.tolist(), "m2": self.m2.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SetStats":
        return cls(int(d["count"]), np.asarray(d["mean"], dtype=np.float64),
                   np.asarray(d["m2"], dtype=np.float64))


def merge_all(parts: Iterable[SetStats]) -> SetStats:
    """Merge shard statistics pairwise (a balanced tree keeps rounding at O(log n) merges)."""
    items = list(parts)
    if not items:
        raise CorkitError("no statistics to merge")
    while len(items) > 1:
        items = [items[i].merge(items[i + 1]) if i + 1 < len(items) else items[i]
                 for i in range(0, len(items), 2)]
    return items[0]


def stream_stats(matrix: Any, chunk_rows: int = 65536, on_rows=None) -> SetStats:
    """Statistics of a (possibly memory-mapped) matrix, read in chunks; memory stays O(chunk)."""
    n, dim = matrix.shape
    parts = []
    for i in range(0, n, chunk_rows):
        chunk = matrix[i:i + chunk_rows]
        parts.append(SetStats.from_array(chunk))
        if on_rows is not None:
            on_rows(chunk.shape[0])
    return merge_all(parts) if parts else SetStats.empty(dim)


@dataclass(frozen=True)
class CorStats:
    """The fitted CoR statistics of a store (what ``stats.json`` holds).

    ``mu_*`` and ``msd_*`` are in raw-state space (the paper's quantities). With
    ``normalize == "standard"`` states are standardised by the pooled (reward ∪ safe) mean and
    std before distances are taken; since distances do not depend on the shift, this amounts to
    scaling s − μ by 1/std per dimension, and ``params()`` returns the msd in that space.
    """

    alpha: float
    normalize: str
    reward: SetStats
    safe: SetStats
    store_content_hash: str
    diagnostics: dict[str, Any] = field(default_factory=dict)
    kernel: dict[str, Any] = field(default_factory=lambda: copy.deepcopy(PAPER_KERNEL))

    def __post_init__(self) -> None:
        check_alpha(self.alpha)
        k = self.kernel
        if not (isinstance(k, dict) and isinstance(k.get("name"), str)
                and all(isinstance(k.get(f), dict) for f in ("params", "files", "info"))):
            raise CorkitError(f"CoR kernel record must hold name, params, files and info, got {k!r}")
        for role, entry in k["files"].items():
            if not (isinstance(entry, dict) and isinstance(entry.get("name"), str)
                    and "/" not in entry["name"] and isinstance(entry.get("bytes"), int)
                    and isinstance(entry.get("sha256"), str)):
                raise CorkitError(f"CoR kernel file record {role!r} is malformed: {entry!r}")
        if self.normalize not in NORMALIZE:
            raise CorkitError(f"unknown normalize {self.normalize!r}; choose none or standard")
        if self.reward.count == 0 or self.safe.count == 0:
            raise CorkitError("CoR statistics need at least one state in each expert set")
        if self.reward.dim != self.safe.dim:
            raise CorkitError(f"reward and safe statistics differ in dim "
                              f"({self.reward.dim} vs {self.safe.dim})")

    @property
    def dim(self) -> int:
        return self.reward.dim

    @property
    def kernel_name(self) -> str:
        return str(self.kernel["name"])

    @property
    def mu_reward(self) -> np.ndarray:
        return self.reward.mean

    @property
    def mu_safe(self) -> np.ndarray:
        return self.safe.mean

    @property
    def msd_reward(self) -> float:
        return self.reward.msd

    @property
    def msd_safe(self) -> float:
        return self.safe.msd

    @property
    def pooled(self) -> SetStats:
        return self.reward.merge(self.safe)

    @property
    def norm_mean(self) -> np.ndarray | None:
        return self.pooled.mean if self.normalize == "standard" else None

    @property
    def norm_std(self) -> np.ndarray | None:
        """Pooled per-dim std used to standardise (dims with std < MIN_STD are left at 1)."""
        if self.normalize != "standard":
            return None
        std = np.sqrt(self.pooled.var)
        return np.where(std >= MIN_STD, std, 1.0)

    def params(self) -> CorParams:
        if self.normalize == "none":
            return CorParams(self.mu_reward, self.msd_reward, self.mu_safe, self.msd_safe,
                             self.alpha)
        w = 1.0 / self.norm_std
        w2 = w * w
        return CorParams(self.mu_reward, float((self.reward.m2 * w2).sum() / self.reward.count),
                         self.mu_safe, float((self.safe.m2 * w2).sum() / self.safe.count),
                         self.alpha, w)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": STATS_FORMAT,
            "store_content_hash": self.store_content_hash,
            "alpha": self.alpha,
            "normalize": self.normalize,
            "sets": {"reward": self.reward.to_dict(), "safe": self.safe.to_dict()},
            "summary": {"mu_reward_norm": float(np.linalg.norm(self.mu_reward)),
                        "mu_safe_norm": float(np.linalg.norm(self.mu_safe)),
                        "msd_reward": self.msd_reward, "msd_safe": self.msd_safe},
            "diagnostics": self.diagnostics,
            "kernel": self.kernel,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "stats.json") -> "CorStats":
        fix = "rerun `corkit fit`"
        if d.get("format") not in STATS_FORMATS_READ:
            raise CorkitError(f"{where}: unknown stats format {d.get('format')!r}; {fix}")
        try:
            sets = {k: SetStats.from_dict(d["sets"][k]) for k in ("reward", "safe")}
            alpha, normalize = float(d["alpha"]), str(d["normalize"])
            content = str(d["store_content_hash"])
            diagnostics = dict(d.get("diagnostics") or {})
            kernel = d.get("kernel", PAPER_KERNEL) if d["format"] != STATS_FORMATS_READ[0] else PAPER_KERNEL
        except (KeyError, TypeError, ValueError) as exc:
            raise CorkitError(f"{where} is corrupt ({type(exc).__name__}: {exc}); {fix}") from None
        if not isinstance(kernel, dict) or kernel.get("name") not in KERNELS:
            name = kernel.get("name") if isinstance(kernel, dict) else kernel
            raise CorkitError(f"{where} names an unknown CoR kernel {name!r} (this corkit knows "
                              f"{', '.join(KERNELS)}); {fix}")
        for name, s in sets.items():
            if s.mean.ndim != 1 or s.mean.shape != s.m2.shape or not (
                    np.isfinite(s.mean).all() and np.isfinite(s.m2).all() and (s.m2 >= 0).all()):
                raise CorkitError(f"{where} is corrupt (bad {name} mean/m2 vectors); {fix}")
        try:
            return cls(alpha, normalize, sets["reward"], sets["safe"], content, diagnostics,
                       copy.deepcopy(kernel))
        except CorkitError as exc:
            raise CorkitError(f"{where} is corrupt ({exc}); {fix}") from None
