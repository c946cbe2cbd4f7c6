"""``corkit fit``: CoR statistics and a CoR kernel for a store, and how well the kernel separates
the two expert sets on held-out episodes.

1. Statistics. One streaming pass per expert set computes the float64 statistics chunk by chunk
   (merged with Chan's update, :mod:`.stats`) and, over the very same bytes, the sha256 that the
   manifest promises, so nothing is fitted on a corrupt matrix.
2. Kernel. ``paper`` needs nothing more; ``knn`` builds a faiss index per set (and, for an
   approximate index, measures its recall@K against an exact one on the other set's states);
   ``classifier`` trains and calibrates a small network (:mod:`.kernels`).
3. Separation (:mod:`.separation`). Each set's episodes are split, seeded, into fit / held-out
   parts; the kernel (every kernel with ``compare``) is fitted again on the fit parts only (kNN
   with an exact index) and evaluated on up to ``holdout_sample`` held-out states per set: quantiles q05 … q95, the
   held-out ROC-AUC, the spread q95 − q05 and the per-step shaping range λr·spread, λc·spread.
   The "do not separate" warning comes from the AUC and the spread (:data:`MIN_AUC`,
   :data:`MIN_SPREAD`).
4. Files. Kernel files get content-addressed names (written to a temporary file, then renamed);
   ``stats.json`` — statistics, the kernel's record (parameters, files with sha256, measurements)
   and the diagnostics — is replaced atomically after them, and only then are files of an
   earlier kernel removed. Nothing of an earlier fit changes if anything fails before that.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from corkit.cor import CorEvaluator, check_alpha
from corkit.errors import CorkitError
from corkit.store import layout
from corkit.store.kernels import (DEFAULT_EPOCHS, DEFAULT_HIDDEN, DEFAULT_K, KERNELS, KernelSpec,
                                  space_of)
from corkit.store.separation import (MIN_AUC, MIN_SPREAD, Separation, ranges_rows, separation,
                                     split_ranges, stride_sample)
from corkit.store.stats import NORMALIZE, CorStats, SetStats, merge_all
from corkit.store.store import Store, _check_hash, open_store

REPORT_SCHEMA = "corkit-fit/2"
# wall-clock measurements inside stats.json (kernel info, each separation entry): everything else
# in it is a function of the store's content and the fit options (the classifier is seeded)
TIMING_KEYS = ("fit_seconds", "states_per_s")
SPEED_SAMPLE = 2000            # states timed through the fitted kernel (reported as states_per_s)
SLOW_STATES_PER_S = 10_000     # below: a PPO-Lag iteration of 5000 steps spends > ~5 % in CoR
KERNEL_FILE_GLOBS = ("knn-*.faiss", "classifier-*.pt")
OnRows = Callable[[str, int, int], None]  # (phase, rows just processed, rows of that phase)
SetDiagnostics = Separation  # the name corkit.store exported before kernels (one per kernel now)


@dataclass
class FitConfig:
    store: Path
    alpha: float = 3.0
    normalize: str = "none"
    kernel: str = "paper"           # or "auto": every kernel measured, the best separation kept
    k: int = DEFAULT_K
    index: str = "flat"
    nprobe: int | None = None
    ef_search: int | None = None
    hidden: tuple[int, ...] = DEFAULT_HIDDEN
    epochs: int = DEFAULT_EPOCHS
    seed: int = 0                   # held-out split and classifier
    holdout: float = 0.2            # share of each set's episodes held out for separation
    holdout_sample: int = 10_000    # held-out states per set evaluated (a regular stride beyond)
    compare: bool = False           # measure the separation of every kernel, not only the fitted one
    lambda_r: float = 0.1           # for the per-step shaping range (paper values)
    lambda_c: float = 0.01
    recall_queries: int = 1000      # approximate kNN index: queries per set for recall@K
    verify: bool = True
    chunk_rows: int = 65536

    def spec(self, name: str | None = None) -> KernelSpec:
        return KernelSpec(name=name or self.kernel, k=self.k, index=self.index, nprobe=self.nprobe,
                          ef_search=self.ef_search, hidden=tuple(self.hidden), epochs=self.epochs,
                          seed=self.seed)


@dataclass
class FitReport:
    store: str
    content_hash: str
    alpha: float
    normalize: str
    msd_reward: float
    msd_safe: float
    mean_distance: float            # ||μ_reward − μ_safe||
    kernel: dict[str, Any]          # the fitted kernel: name, params, files, info
    holdout: dict[str, Any]         # fraction, seed, sample, per-set split sizes
    lambda_r: float
    lambda_c: float
    expert_per_step: dict[str, dict[str, float | None]]   # set → mean task reward / cost per step
    separation: list[Separation]    # the fitted kernel first, then the others with compare
    separated: bool
    warning: str | None
    schema: str = REPORT_SCHEMA
    thresholds: dict[str, float] = field(default_factory=lambda: {"min_auc": MIN_AUC,
                                                                   "min_spread": MIN_SPREAD})
    auto: dict[str, Any] | None = None  # --kernel auto: the kernel it kept and why

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["separation"] = [s.to_dict() for s in self.separation]
        if d["auto"] is None:  # an explicit --kernel: the report (and stats.json) as before auto
            del d["auto"]
        return d


@dataclass
class FittedKernel:
    spec: KernelSpec
    evaluator: Any                  # kernel(states) → CoR
    info: dict[str, Any]            # what fit measured (recall, fit time, size, …)
    payload: Any = None             # knn: {set: faiss index}; classifier: weights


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


def ranges_stats(matrix: Any, ranges: np.ndarray) -> SetStats:
    """Statistics of the rows in ``ranges`` (one chunk per range, merged)."""
    return merge_all([SetStats.from_array(matrix[a:b]) for a, b in ranges if b > a])


def episode_ranges(st: Store, set_name: str) -> tuple[np.ndarray, bool]:
    """Row ranges [start, stop) of the set's episodes, and whether they had to be rebuilt.

    The ranges of a sound store partition the set's rows in order. An index whose offsets do not
    (stores built from datasets before the ``store build`` offset fix give every episode of a
    read batch the batch's first row) is rebuilt from the episode lengths, in index order — the
    order the frames were written in."""
    eps = st.episodes[st.episodes["set"] == set_name]
    r = eps[["start", "stop"]].to_numpy(dtype=np.int64).reshape(-1, 2)
    n = len(st.states(set_name))
    if len(r) and r[0, 0] == 0 and r[-1, 1] == n and (r[1:, 0] == r[:-1, 1]).all() \
            and (r[:, 1] > r[:, 0]).all():
        return r, False
    lengths = eps["length"].to_numpy(dtype=np.int64)
    if int(lengths.sum()) != n or (lengths < 1).any():
        raise CorkitError(f"store {st.path}: the {set_name} episode index does not cover the set's "
                          f"{n} states; rebuild the store with `corkit store build`")
    stops = np.cumsum(lengths)
    return np.stack([stops - lengths, stops], axis=1), True


def fit_kernel(spec: KernelSpec, stats: CorStats, data: dict[str, Any], ranges: dict[str, np.ndarray],
               recall_queries: int = 0) -> FittedKernel:
    """Fit ``spec`` on ``data[set]`` (every row; ``ranges`` are its episodes, in ``data``'s rows)
    with ``stats`` fitted on the same rows."""
    t0 = time.perf_counter()
    if spec.name == "paper":
        return FittedKernel(spec, CorEvaluator(stats.params()), {})
    if spec.name == "knn":
        from corkit.store import knn

        space = space_of(stats, "knn")
        search = knn.default_search(spec.index, spec.k, spec.nprobe, spec.ef_search)
        indexes = {}
        for set_name in ("reward", "safe"):
            indexes[set_name] = knn.build_index(data[set_name], space, spec.index)
            knn.apply_search_params(indexes[set_name], search)
        info: dict[str, Any] = {"search": search, "fit_seconds": time.perf_counter() - t0,
                                "recall": None, "exact": spec.index == "flat"}
        if spec.index != "flat" and recall_queries > 0:
            rec = {}
            for set_name, other in (("reward", "safe"), ("safe", "reward")):
                rows = stride_sample(np.arange(data[other].shape[0]), recall_queries)
                rec[set_name] = knn.measure_recall(indexes[set_name], data[set_name], space,
                                                   np.asarray(data[other][rows]), spec.k)
            info["recall"] = min(rec.values())
            info["recall_by_set"] = rec
            info["recall_queries"] = recall_queries
        ev = knn.KnnKernel(indexes, data, space, spec.k, stats.alpha)
        return FittedKernel(spec, ev, info, indexes)
    from corkit.store import classifier

    space = space_of(stats, "classifier")
    rng = np.random.default_rng([spec.seed, 1])
    z: dict[str, dict[str, np.ndarray]] = {"train": {}, "cal": {}}
    for set_name in ("reward", "safe"):
        part = split_ranges(ranges[set_name], classifier.CALIBRATION_FRACTION, rng)
        z["train"][set_name] = space.apply(np.asarray(data[set_name][part.fit_rows]))
        z["cal"][set_name] = space.apply(np.asarray(data[set_name][part.held_out_rows]))
    weights, info = classifier.fit_classifier(z["train"]["reward"], z["train"]["safe"],
                                              z["cal"]["reward"], z["cal"]["safe"],
                                              spec.hidden, spec.epochs, spec.seed)
    return FittedKernel(spec, classifier.ClassifierKernel(weights, space), info, weights)


def _subset(matrix: Any, ranges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows of ``ranges`` as one array, and the ranges renumbered in it."""
    rows = ranges_rows(ranges)
    lengths = ranges[:, 1] - ranges[:, 0]
    stops = np.cumsum(lengths)
    return np.asarray(matrix[rows]), np.stack([stops - lengths, stops], axis=1)


def held_out_separation(cfg: FitConfig, st: Store, alpha: float, on_rows: OnRows | None = None,
                        names: list[str] | None = None) -> tuple[list[Separation], dict[str, Any]]:
    """Fit each diagnosed kernel (``names``, default: the config's, and every other with
    ``compare``) on the fit episodes, evaluate it on held-out states."""
    rng = np.random.default_rng(cfg.seed)
    ranges = {s: episode_ranges(st, s) for s in layout.SETS}
    splits = {s: split_ranges(ranges[s][0], cfg.holdout, rng) for s in layout.SETS}
    fit_data, fit_ranges, held = {}, {}, {}
    for s in layout.SETS:
        fit_data[s], fit_ranges[s] = _subset(st.states(s), splits[s].fit)
        rows = stride_sample(splits[s].held_out_rows, cfg.holdout_sample)
        held[s] = np.asarray(st.states(s)[rows])
    fit_stats = CorStats(alpha, cfg.normalize, ranges_stats(fit_data["reward"], fit_ranges["reward"]),
                         ranges_stats(fit_data["safe"], fit_ranges["safe"]), st.content_hash)
    names = names or [cfg.kernel] + ([k for k in KERNELS if k != cfg.kernel] if cfg.compare else [])
    out = []
    for name in names:
        spec = cfg.spec(name)
        if name == "knn":
            # exact search: the check is about the kernel (an approximate index's own error is
            # its recall, measured on the real index), and a flat index costs nothing to build;
            # K can exceed the smaller fit part (e.g. K = set size)
            spec = KernelSpec(**{**asdict(spec), "index": "flat",
                                 "k": min(spec.k, *(len(fit_data[s]) for s in layout.SETS))})
        fitted = fit_kernel(spec, fit_stats, fit_data, fit_ranges)
        cor = {}
        for s in layout.SETS:
            cor[s] = fitted.evaluator(held[s])
            if on_rows is not None:
                on_rows(f"held-out CoR ({name})", len(held[s]), 2 * len(held[s]))
        out.append(separation(name, spec.params(), cor["reward"], cor["safe"], cfg.lambda_r,
                              cfg.lambda_c, fitted.info.get("fit_seconds", 0.0)))
    info = {"fraction": cfg.holdout, "seed": cfg.seed, "sample": cfg.holdout_sample,
            "split": {s: {**splits[s].to_dict(), "evaluated_states": int(len(held[s]))}
                      for s in layout.SETS},
            "episode_index_rebuilt": any(ranges[s][1] for s in layout.SETS)}
    return out, info


def _warning(cfg: FitConfig, seps: list[Separation], st: Store) -> str | None:
    if not seps:
        return ("held-out separation was not measured (each expert set needs at least two "
                "states); CoR may not guide training")
    first = seps[0]
    if first.separated:
        return None
    msg = (f"the reward and safe sets do not separate under the {first.kernel} kernel: "
           + "; ".join(first.problems))
    better = [s for s in seps[1:] if s.separated]
    if better:
        best = max(better, key=lambda s: (s.auc, s.spread))
        return msg + (f". The {best.kernel} kernel does (held-out AUC {best.auc:.3f}, spread "
                      f"{best.spread:.3g}): corkit fit --store {st.path} --kernel {best.kernel}")
    hints = [] if cfg.compare else [f"compare the kernels with `corkit fit --store {st.path} --compare`"]
    if cfg.normalize != "standard":
        hints.append("try --normalize standard")
    hints.append("check that the two experts behave differently")
    return msg + "; " + ", or ".join(hints)


def _per_step(st: Store) -> dict[str, dict[str, float | None]]:
    out = {}
    for s in layout.SETS:
        eps = st.episodes[st.episodes["set"] == s]
        n = float(eps["length"].sum())
        out[s] = {"reward": float(eps["return"].sum()) / n if n else None,
                  "cost": float(eps["cost"].sum()) / n if n else None}
    return out


def _write_kernel(fitted: FittedKernel, directory: Path) -> dict[str, Any]:
    if fitted.spec.name == "knn":
        from corkit.store import knn

        return {s: knn.write_index(fitted.payload[s], directory, s) for s in layout.SETS}
    if fitted.spec.name == "classifier":
        from corkit.store import classifier

        return {"weights": classifier.write_weights(fitted.payload, directory)}
    return {}


def _remove_stale(directory: Path, keep: set[str]) -> None:
    for pattern in KERNEL_FILE_GLOBS:
        for f in directory.glob(pattern):
            if f.name not in keep:
                f.unlink(missing_ok=True)


# --kernel auto: AUCs this close count as ranking equally well (a held-out AUC is an estimate
# from one split of correlated episodes; a gap this small is not worth a narrower CoR), and the
# spread decides
AUTO_AUC_TIE = 0.02


def _auto_candidates() -> tuple[list[str], list[str]]:
    """The kernels ``--kernel auto`` measures, and notes on those it cannot (knn without faiss)."""
    try:
        import faiss  # noqa: F401  (the optional `index` extra)
    except ImportError:
        return [k for k in KERNELS if k != "knn"], ["knn not measured (needs faiss-cpu: pip install faiss-cpu)"]
    return list(KERNELS), []


def choose_kernel(seps: list[Separation], notes: list[str] = ()) -> dict[str, Any]:
    """``--kernel auto``'s choice among measured kernels: those that separate, if any; of them
    the ones ranking about as well as the best (held-out AUC within :data:`AUTO_AUC_TIE`); of
    those the widest spread, which moves the shaped reward and cost the most. Returns the
    kernel and the sentence that says why."""
    pool = [s for s in seps if s.separated] or list(seps)
    top = max(s.auc for s in pool)
    best = max((s for s in pool if s.auc >= top - AUTO_AUC_TIE), key=lambda s: (s.spread, s.auc))

    def numbers(s: Separation) -> str:
        lacks = [w for w, bad in (("AUC", s.auc < MIN_AUC), ("spread", s.spread < MIN_SPREAD)) if bad]
        return (f"AUC {s.auc:.3f}, spread {s.spread:.3g}"
                + (f", too little {' and '.join(lacks)}" if lacks else ""))

    separating = [s for s in seps if s.separated]
    if len(separating) == 1:
        why = f"kept {best.kernel}, the one kernel of {len(seps)} that separates the experts ({numbers(best)})"
    elif separating:
        why = (f"kept {best.kernel}: of the {len(separating)} kernels that separate the experts it ranks "
               f"about as well as the best (held-out AUC within {AUTO_AUC_TIE}) and spreads CoR the "
               f"widest ({numbers(best)})")
    else:
        why = (f"kept {best.kernel}, the best of {len(seps)} kernels, though none separates the experts "
               f"({numbers(best)})")
    others = [f"{s.kernel}: {numbers(s)}" for s in seps if s is not best] + list(notes)
    if others:
        why += "; " + "; ".join(others)
    return {"chosen": best.kernel, "reason": why + "; the paper's formula is --kernel paper",
            "measured": [s.kernel for s in seps]}


def check_config(cfg: FitConfig) -> KernelSpec:
    if cfg.kernel not in KERNELS:
        raise CorkitError(f"unknown --kernel {cfg.kernel!r}; known kernels: {', '.join(KERNELS)}, or auto "
                          f"(each measured, the best held-out separation kept)")
    check_alpha(cfg.alpha)
    if cfg.normalize not in NORMALIZE:
        raise CorkitError(f"unknown --normalize {cfg.normalize!r}; choose none or standard")
    if cfg.chunk_rows < 1 or cfg.holdout_sample < 1 or cfg.recall_queries < 0:
        raise CorkitError("chunk_rows and holdout_sample must be >= 1, recall_queries >= 0")
    if not (0.0 < cfg.holdout < 1.0):
        raise CorkitError(f"--holdout must be between 0 and 1 (exclusive), got {cfg.holdout}")
    for flag, v in (("--lambda-r", cfg.lambda_r), ("--lambda-c", cfg.lambda_c)):
        if not (np.isfinite(v) and v >= 0):
            raise CorkitError(f"{flag} must be a finite number >= 0, got {v}")
    return cfg.spec()


def fit_store(cfg: FitConfig, on_rows: OnRows | None = None) -> FitReport:
    """Fit CoR statistics and the kernel on a store and write them into it (see the module doc);
    ``--kernel auto`` measures every kernel's held-out separation first and fits the best."""
    auto = cfg.kernel == "auto"
    spec = check_config(replace(cfg, kernel="paper") if auto else cfg)
    st: Store = open_store(cfg.store, with_stats=False)
    if not auto:
        spec.check_sizes(len(st.reward_states), len(st.safe_states))
    stats = _set_statistics(cfg, st, on_rows)
    # held-out separation first: --kernel auto chooses by it (the kernel fitted below on every
    # state does not enter it, so the order changes no number)
    seps, holdout, chosen = _held_out(cfg, st, on_rows, auto)
    if auto:
        cfg = replace(cfg, kernel=chosen["chosen"], compare=True)  # every kernel was measured
        spec = cfg.spec()
        spec.check_sizes(len(st.reward_states), len(st.safe_states))
    fitted = _fit_on_every_state(spec, stats, st, cfg, on_rows)
    files = _write_kernel(fitted, st.path)
    record = _kernel_record(spec, fitted, files)
    report = FitReport(str(st.path), st.content_hash, stats.alpha, cfg.normalize, stats.msd_reward,
                       stats.msd_safe, float(np.linalg.norm(stats.mu_reward - stats.mu_safe)),
                       record, holdout, cfg.lambda_r, cfg.lambda_c, _per_step(st), seps,
                       bool(seps) and seps[0].separated, _all_warnings(cfg, seps, st, spec, record, holdout),
                       auto=chosen)
    _commit(st.path, replace(stats, diagnostics=report.to_dict(), kernel=record), files)
    return report


def _set_statistics(cfg: FitConfig, st: Store, on_rows: OnRows | None) -> CorStats:
    """μ and msd of each expert set (one streaming pass over its states, which ``--verify`` also
    re-hashes against the manifest, with the set's actions)."""
    by_set = {}
    for set_name in layout.SETS:
        name = layout.matrix_file(set_name, "states")
        tick = (lambda n, s=set_name: on_rows(f"stats {s}", n, len(st.states(s)))) if on_rows else None
        s, sha = stats_and_hash(st.states(set_name), st.path / name, cfg.chunk_rows, tick)
        if cfg.verify:
            _check_hash(st.path, name, st.manifest["files"][name]["sha256"], sha)
            act = layout.matrix_file(set_name, "actions")
            _check_hash(st.path, act, st.manifest["files"][act]["sha256"], layout.sha256_file(st.path / act))
        by_set[set_name] = s
    return CorStats(float(cfg.alpha), cfg.normalize, by_set["reward"], by_set["safe"], st.content_hash)


def _held_out(cfg: FitConfig, st: Store, on_rows: OnRows | None, auto: bool
              ) -> tuple[list[Separation], dict[str, Any], dict[str, Any] | None]:
    """(separations, the held-out split, --kernel auto's choice or None); no separation for a
    set of fewer than two states."""
    if min(len(st.reward_states), len(st.safe_states)) < 2:
        holdout = {"fraction": cfg.holdout, "seed": cfg.seed, "sample": cfg.holdout_sample, "split": None,
                   "episode_index_rebuilt": False}
        chosen = {"chosen": "paper", "reason": "kept paper: too few states to measure any kernel's "
                  "held-out separation", "measured": []} if auto else None
        return [], holdout, chosen
    names, notes = _auto_candidates() if auto else (None, [])
    seps, holdout = held_out_separation(cfg, st, float(cfg.alpha), on_rows, names)
    if not auto:
        return seps, holdout, None
    chosen = choose_kernel(seps, notes)
    return sorted(seps, key=lambda s: s.kernel != chosen["chosen"]), holdout, chosen  # the fitted one first


def _fit_on_every_state(spec: KernelSpec, stats: CorStats, st: Store, cfg: FitConfig,
                        on_rows: OnRows | None) -> FittedKernel:
    """The kernel fitted on every state of both sets, and (kNN, classifier) the states/s training
    will see on a batch of expert states."""
    if on_rows is not None:
        on_rows(f"kernel {spec.name}", 0, 1)
    fitted = fit_kernel(spec, stats, {s: st.states(s) for s in layout.SETS},
                        {s: episode_ranges(st, s)[0] for s in layout.SETS}, cfg.recall_queries)
    if spec.name != "paper":
        sample = np.concatenate([np.asarray(st.states(s)[stride_sample(
            np.arange(len(st.states(s))), SPEED_SAMPLE // 2)]) for s in layout.SETS])
        t0 = time.perf_counter()
        fitted.evaluator(sample)
        fitted.info["states_per_s"] = len(sample) / max(time.perf_counter() - t0, 1e-9)
    return fitted


def _kernel_record(spec: KernelSpec, fitted: FittedKernel, files: dict[str, Any]) -> dict[str, Any]:
    info = dict(fitted.info)
    if files:
        info["bytes"] = int(sum(f["bytes"] for f in files.values()))
    return {"name": spec.name, "params": spec.params(), "files": files, "info": info}


def _all_warnings(cfg: FitConfig, seps: list[Separation], st: Store, spec: KernelSpec, record: dict[str, Any],
                  holdout: dict[str, Any]) -> str | None:
    """The fit's warning line: weak separation, a slow exact kNN, a repaired episode index."""
    warning = _warning(cfg, seps, st)
    notes = []
    if spec.name == "knn" and spec.index == "flat" and record["info"]["states_per_s"] < SLOW_STATES_PER_S:
        notes.append(f"exact kNN search runs at {record['info']['states_per_s']:,.0f} states/s on this store; an "
                     f"approximate index keeps training fast: --index ivf or hnsw (recall measured; "
                     f"see `corkit bench cor --kernel knn`)")
    if holdout["episode_index_rebuilt"]:
        notes.append(f"store {st.path}: its episode index has inconsistent row offsets (a `store build` "
                     f"bug); the held-out split used offsets rebuilt from the episode lengths — rebuild "
                     f"the store once `store build` is fixed")
    for note in notes:
        warning = note if warning is None else f"{warning}. Also: {note}"
    return warning


def _commit(path: Path, final: CorStats, files: dict[str, Any]) -> None:
    """stats.json written atomically (the fit takes effect), then the kernel files it no longer
    names removed; a failed write removes the new files instead and keeps the old fit."""
    try:
        layout.write_json_atomic(path / layout.STATS, final.to_dict())
    except BaseException:
        _remove_stale(path, _referenced(path))   # the new files, never recorded
        raise
    _remove_stale(path, {f["name"] for f in files.values()})


def _referenced(directory: Path) -> set[str]:
    """Kernel files the current stats.json names (kept when a fit fails half-way)."""
    try:
        import json

        d = json.loads((directory / layout.STATS).read_text())
        return {f["name"] for f in d.get("kernel", {}).get("files", {}).values()}
    except (OSError, ValueError, AttributeError, TypeError, KeyError):
        return set()
