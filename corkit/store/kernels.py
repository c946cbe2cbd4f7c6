"""CoR kernels: what ``--kernel`` names, how each is configured, and the batched-evaluation shell
they share.

Three kernels turn a state s into CoR(s) ∈ (0, 1) (> 0.5: looks like the reward expert A,
< 0.5: like the safe expert B):

* ``paper`` — the paper's formula, exact, through :class:`corkit.cor.CorEvaluator`:
  Δ_X = sqrt(mean over *all* x ∈ S_X of ||s − x||²), CoR = t_A / (t_A + t_B),
  t_X = (1 + Δ_X/α)^(−(α+1)/2). The default; bit-identical to corkit before kernels existed.
* ``knn`` — the same kernel ratio with Δ_X = sqrt(mean over the K *nearest* x ∈ S_X of
  ||s − x||²), found by a faiss index per set (:mod:`corkit.store.knn`). K = |S_X| is the
  paper's formula; small K measures how close s is to the set's states, not to its centroid.
* ``classifier`` — CoR = a calibrated probability that s comes from the reward expert, with
  equal priors for the two sets, from a small MLP or logistic regression
  (:mod:`corkit.store.classifier`).

Every kernel works in the same evaluation space z = (s − c)·w: c is the pooled (A ∪ B) mean and
w = 1/σ per dimension under ``--normalize standard`` (σ the pooled std), else 1 — the raw
distances of the paper (the shift c changes no distance; it only keeps float32 sums small).
The classifier, whose optimiser needs unit-scale inputs, uses one scalar w = 1/RMS(σ) instead of
1 under ``none``: the raw geometry, rescaled as a whole.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from corkit.cor import dispatch_states
from corkit.errors import CorkitError
from corkit.hashing import sha256_file

KERNELS = ("paper", "knn", "classifier")
INDEXES = ("flat", "hnsw", "ivf")
DEFAULT_K = 16
DEFAULT_HIDDEN = (64, 64)
DEFAULT_EPOCHS = 20


def check_kernel_name(name: str) -> str:
    if name not in KERNELS:
        raise CorkitError(f"unknown --kernel {name!r}; known kernels: {', '.join(KERNELS)}")
    return name


@dataclass(frozen=True)
class KernelSpec:
    """What ``corkit fit --kernel …`` asks for. Fields that do not apply to a kernel are ignored
    (and left out of :meth:`params`)."""

    name: str = "paper"
    k: int = DEFAULT_K                 # knn: neighbours per set
    index: str = "flat"                # knn: flat (exact) | hnsw | ivf (approximate)
    nprobe: int | None = None          # knn ivf: lists visited per query (default 16)
    ef_search: int | None = None       # knn hnsw: candidate list size (default max(64, 2K))
    hidden: tuple[int, ...] = DEFAULT_HIDDEN   # classifier: hidden widths; () = logistic regression
    epochs: int = DEFAULT_EPOCHS       # classifier: passes over the training states
    seed: int = 0                      # classifier: initialisation, batches, calibration split

    def __post_init__(self) -> None:
        check_kernel_name(self.name)
        if self.name == "knn":
            if not isinstance(self.k, int) or self.k < 1:
                raise CorkitError(f"--k must be an integer >= 1, got {self.k!r}")
            if self.index not in INDEXES:
                raise CorkitError(f"unknown --index {self.index!r}; known indexes: "
                                  f"{', '.join(INDEXES)}")
            for flag, v in (("--nprobe", self.nprobe), ("--ef-search", self.ef_search)):
                if v is not None and (not isinstance(v, int) or v < 1):
                    raise CorkitError(f"{flag} must be an integer >= 1, got {v!r}")
        if self.name == "classifier":
            object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
            if any(h < 1 for h in self.hidden) or len(self.hidden) > 4:
                raise CorkitError(f"--hidden must be up to 4 widths >= 1 (or 'none' for logistic "
                                  f"regression), got {self.hidden}")
            if not isinstance(self.epochs, int) or self.epochs < 1:
                raise CorkitError(f"--epochs must be an integer >= 1, got {self.epochs!r}")

    def check_sizes(self, n_reward: int, n_safe: int) -> None:
        """Bad input that depends on the store: K above a set's size."""
        if self.name == "knn":
            for set_name, n in (("reward", n_reward), ("safe", n_safe)):
                if self.k > n:
                    raise CorkitError(f"--k {self.k} is above the size of the {set_name} set "
                                      f"({n} states); choose 1 <= K <= {min(n_reward, n_safe)}")

    def params(self) -> dict[str, Any]:
        if self.name == "knn":
            return {"k": self.k, "index": self.index, "nprobe": self.nprobe,
                    "ef_search": self.ef_search}
        if self.name == "classifier":
            return {"hidden": list(self.hidden), "epochs": self.epochs, "seed": self.seed}
        return {}

    @classmethod
    def from_params(cls, name: str, params: dict[str, Any]) -> "KernelSpec":
        p = dict(params or {})
        if "hidden" in p:
            p["hidden"] = tuple(p["hidden"])
        known = {"k", "index", "nprobe", "ef_search", "hidden", "epochs", "seed"}
        return cls(name=name, **{k: v for k, v in p.items() if k in known})

    def describe(self) -> str:
        if self.name == "knn":
            return f"knn (K {self.k}, {self.index} index)"
        if self.name == "classifier":
            arch = "logistic" if not self.hidden else "MLP " + "×".join(map(str, self.hidden))
            return f"classifier ({arch})"
        return "paper"


def parse_hidden(text: str) -> tuple[int, ...]:
    """``--hidden 64,64`` → (64, 64); ``none`` / ``0`` / empty → () (logistic regression)."""
    t = text.strip().lower()
    if t in ("", "none", "0", "logistic"):
        return ()
    try:
        return tuple(int(x) for x in t.split(","))
    except ValueError:
        raise CorkitError(f"--hidden must be comma-separated widths like 64,64 (or none), "
                          f"got {text!r}") from None


@dataclass(frozen=True)
class Space:
    """The evaluation space z = (s − center)·scale (float64 parameters, float32 output)."""

    center: np.ndarray
    scale: np.ndarray
    _c32: np.ndarray = field(init=False, repr=False, compare=False)
    _w32: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", np.asarray(self.center, dtype=np.float64))
        object.__setattr__(self, "scale", np.asarray(self.scale, dtype=np.float64))
        object.__setattr__(self, "_c32", self.center.astype(np.float32))
        object.__setattr__(self, "_w32", self.scale.astype(np.float32))

    def apply(self, x: np.ndarray) -> np.ndarray:
        """float32 z of a chunk of states (one temporary of the chunk's size)."""
        z = np.subtract(x, self._c32, dtype=np.float32)
        z *= self._w32
        return z

    def apply64(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, dtype=np.float64) - self.center) * self.scale


def space_of(stats: Any, kernel: str) -> Space:
    """The evaluation space of ``kernel`` for fitted :class:`CorStats` (see the module doc)."""
    pooled = stats.pooled
    if stats.normalize == "standard":
        scale = 1.0 / stats.norm_std
    elif kernel == "classifier":
        rms = math.sqrt(float(pooled.var.mean()))
        scale = np.full(stats.dim, 1.0 / rms if rms > 1e-12 else 1.0)
    else:
        scale = np.ones(stats.dim)
    return Space(pooled.mean, scale)


class BatchKernel:
    """The shell every non-paper kernel shares: ``k(states)`` for numpy or torch ``(N, dim)``
    input → the same kind, float32, shape (N,); evaluated chunk by chunk (memory stays
    O(chunk)); a non-finite state raises :class:`CorkitError` naming its row.

    Subclasses implement ``_numpy_chunk(x) -> float32`` on a finite float32 chunk and may
    override ``_torch`` (the default goes through numpy on the CPU)."""

    name = "?"
    chunk_rows = 4096

    def __init__(self, dim: int) -> None:
        self.dim = int(dim)

    def __call__(self, states: Any) -> Any:
        return dispatch_states(self, states)

    def _check_shape(self, x: Any) -> None:
        shape = tuple(x.shape)
        if len(shape) != 2 or shape[1] != self.dim:
            hint = " (add a batch axis: states.reshape(1, -1))" if shape == (self.dim,) else ""
            raise CorkitError(f"CoR expects states of shape (N, {self.dim}), got {shape}{hint}")

    def numpy(self, states: np.ndarray) -> np.ndarray:
        self._check_shape(states)
        if not (np.issubdtype(states.dtype, np.floating) or np.issubdtype(states.dtype, np.integer)):
            raise CorkitError(f"CoR states must be a numeric array, got dtype {states.dtype}")
        n = states.shape[0]
        out = np.empty(n, dtype=np.float32)
        r = self.chunk_rows
        for i in range(0, n, r):
            c = np.ascontiguousarray(states[i:i + r], dtype=np.float32)
            finite = np.isfinite(c).all(axis=1)
            if not finite.all():
                row = i + int(np.flatnonzero(~finite)[0])
                raise CorkitError(f"CoR states contain NaN/inf (row {row}); clean the states "
                                  f"before computing CoR")
            out[i:i + len(c)] = self._numpy_chunk(c)
        return out

    def torch(self, states: Any) -> Any:
        import torch

        self._check_shape(states)
        if states.dtype.is_complex or states.dtype == torch.bool:
            raise CorkitError(f"CoR states must be a real tensor, got dtype {states.dtype}")
        x = states.detach().to("cpu", torch.float32).numpy()
        return torch.from_numpy(self.numpy(x)).to(states.device)

    def _numpy_chunk(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


def checked_file(directory: Any, record: dict[str, Any], what: str, kernel: str,
                 plural: bool = False) -> Path:
    """The kernel file ``record`` names in ``directory``, after checking that it exists and that
    its size and sha256 match the record in stats.json (else one line saying how to refit)."""
    path = Path(directory) / str(record.get("name", ""))
    fix = refit_hint(directory, kernel)
    if not path.is_file():
        raise CorkitError(f"store {directory}: {what} {path.name} {'are' if plural else 'is'} missing; {fix}")
    if path.stat().st_size != record.get("bytes") or sha256_file(path) != record.get("sha256"):
        raise CorkitError(f"store {directory}: {what} {path.name} {'do not match their' if plural else 'does not match its'} "
                          f"record in stats.json (corrupt or replaced); {fix}")
    return path


def refit_hint(directory: Any, kernel: str) -> str:
    return f"rerun `corkit fit --store {directory} --kernel {kernel}`"
