"""``corkit fit``: CoR statistics of a store, plus diagnostics of how well the sets separate.

One streaming pass per expert set computes the float64 statistics chunk by chunk (merged with
Chan's update, :mod:`.stats`) and, over the very same bytes, the sha256 that the manifest
promises, so statistics are never fitted on a corrupt matrix. A second pass evaluates CoR on
each set's own states: mean and the fraction on its own side of 0.5 over all states, quantiles
over all states up to ``quantile_sample`` (a regular stride beyond). Statistics and diagnostics
go into ``stats.json`` with one atomic replace; nothing is written if anything fails.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from corkit.cor import CorEvaluator, check_alpha
from corkit.errors import CorkitError
from corkit.store import layout
from corkit.store.stats import NORMALIZE, CorStats, SetStats, merge_all
from corkit.store.store import Store, _check_hash, open_store

# A set "separates" when at least this fraction of its own states is on its own side of 0.5
# (0.5 would be a coin flip: CoR then says nothing about which expert a state resembles).
MIN_OWN_SIDE = 0.6
QUANTILES = (0.05, 0.5, 0.95)
OnRows = Callable[[str, int, int], None]  # (phase, rows just processed, rows of that phase)


@dataclass
class FitConfig:
    store: Path
    alpha: float = 3.0
    normalize: str = "none"
    verify: bool = True
    chunk_rows: int = 65536
    quantile_sample: int = 2_000_000


@dataclass
class SetDiagnostics:
    """CoR of one expert set's own states under the fitted statistics."""

    set: str
    n_states: int
    mean: float
    q05: float
    q50: float
    q95: float
    own_side: float   # reward: fraction with CoR > 0.5; safe: fraction with CoR < 0.5
    n_quantile: int   # states the quantiles were computed from


@dataclass
class FitReport:
    store: str
    content_hash: str
    alpha: float
    normalize: str
    msd_reward: float
    msd_safe: float
    mean_distance: float   # ||μ_reward − μ_safe||
    sets: list[SetDiagnostics]
    separated: bool
    warning: str | None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def stats_and_hash(matrix: np.ndarray, path: Path, chunk_rows: int,
                   on_rows: Callable[[int], None] | None = None) -> tuple[SetStats, str]:
    """Stream a memory-mapped .npy: float64 statistics and the file's sha256 in one pass."""
    _, _, _, offset = layout.npy_header(path)
    with open(path, "rb") as f:
        h = hashlib.sha256(f.read(offset))
    parts = []
    for i in range(0, matrix.shape[0], chunk_rows):
        chunk = np.ascontiguousarray(matrix[i:i + chunk_rows])
        h.update(chunk.data)
        parts.append(SetStats.from_array(chunk))
        if on_rows is not None:
            on_rows(chunk.shape[0])
    return merge_all(parts), h.hexdigest()


def diagnose(ev: CorEvaluator, states: np.ndarray, set_name: str, quantile_sample: int,
             block: int = 1 << 20, on_rows: Callable[[int], None] | None = None) -> SetDiagnostics:
    n = states.shape[0]
    stride = max(1, math.ceil(n / quantile_sample))
    total = 0.0
    own = 0
    kept = []
    for lo in range(0, n, block):
        v = ev.numpy(states[lo:lo + block])
        total += float(v.sum(dtype=np.float64))
        own += int((v > 0.5).sum() if set_name == "reward" else (v < 0.5).sum())
        kept.append(v[(-lo) % stride::stride])
        if on_rows is not None:
            on_rows(len(v))
    sample = np.concatenate(kept)
    q = np.quantile(sample.astype(np.float64), QUANTILES)
    return SetDiagnostics(set_name, n, total / n, float(q[0]), float(q[1]), float(q[2]), own / n,
                          int(sample.size))


def fit_store(cfg: FitConfig, on_rows: OnRows | None = None) -> FitReport:
    """Fit CoR statistics on a store and write them (atomically) into its stats.json."""
    alpha = check_alpha(cfg.alpha)
    if cfg.normalize not in NORMALIZE:
        raise CorkitError(f"unknown --normalize {cfg.normalize!r}; choose none or standard")
    if cfg.chunk_rows < 1 or cfg.quantile_sample < 1:
        raise CorkitError("chunk_rows and quantile_sample must be >= 1")
    st: Store = open_store(cfg.store, with_stats=False)
    stats_by_set = {}
    for set_name in layout.SETS:
        name = layout.matrix_file(set_name, "states")
        tick = (lambda n, s=set_name: on_rows(f"stats {s}", n, len(st.states(s)))) if on_rows else None
        s, sha = stats_and_hash(st.states(set_name), st.path / name, cfg.chunk_rows, tick)
        if cfg.verify:
            _check_hash(st.path, name, st.manifest["files"][name]["sha256"], sha)
            act = layout.matrix_file(set_name, "actions")
            _check_hash(st.path, act, st.manifest["files"][act]["sha256"],
                        layout.sha256_file(st.path / act))
        stats_by_set[set_name] = s
    stats = CorStats(alpha, cfg.normalize, stats_by_set["reward"], stats_by_set["safe"],
                     st.content_hash)
    ev = CorEvaluator(stats.params())
    diags = []
    for set_name in layout.SETS:
        tick = (lambda n, s=set_name: on_rows(f"CoR {s}", n, len(st.states(s)))) if on_rows else None
        diags.append(diagnose(ev, st.states(set_name), set_name, cfg.quantile_sample, on_rows=tick))
    separated = all(d.own_side >= MIN_OWN_SIDE for d in diags)
    warning = None
    if not separated:
        sides = ", ".join(f"{d.set} {100 * d.own_side:.1f}%" for d in diags)
        warning = (f"the reward and safe sets do not separate (states on their own side of 0.5: "
                   f"{sides}; want >= {100 * MIN_OWN_SIDE:.0f}%): CoR will barely guide training; "
                   f"check that the two experts behave differently"
                   + ("" if cfg.normalize == "standard" else ", or try --normalize standard"))
    report = FitReport(str(st.path), st.content_hash, alpha, cfg.normalize, stats.msd_reward,
                       stats.msd_safe, float(np.linalg.norm(stats.mu_reward - stats.mu_safe)),
                       diags, separated, warning)
    final = CorStats(alpha, cfg.normalize, stats.reward, stats.safe, st.content_hash,
                     diagnostics=report.to_dict())
    layout.write_json_atomic(st.path / layout.STATS, final.to_dict())
    return report
