"""Safe CoR reward/cost shaping during training.

For every collected state s_t (the observation the action was taken in, raw; one batched call
over the whole rollout) the store gives CoR(s_t) ∈ (0, 1) and the trainer shapes

    r' = r + λr·CoR(s_t)    (modes ``both`` and ``reward``)
    c' = c + λc·CoR(s_t)    (modes ``both`` and ``cost``)

``both`` is the paper's RewCostCoR, ``reward`` RewCoR, ``cost`` CostCoR. Time spent inside
``store.cor`` is accumulated so that ``corkit bench train`` can report its share.
"""

from __future__ import annotations

import math
import time
from typing import Any, Protocol

import numpy as np

from corkit.errors import CorkitError

MODES = ("both", "reward", "cost")


class CorStore(Protocol):
    dim: int
    content_hash: str

    def cor(self, states: np.ndarray) -> np.ndarray: ...


def open_store(path: str) -> CorStore:
    """The store at ``path`` (``corkit.store.open``), every file re-hashed against its manifest
    (``verify=True``): a plain open checks only a sampled fingerprint of large matrices, and a
    kernel that reads them (kNN refinement) would otherwise shape a whole run with a flipped
    byte. One pass over the store at the start of a run. A hook tests can replace."""
    import corkit.store as store_mod  # numpy-only store code, but not needed without --cor

    return store_mod.open(path, verify=True)


class CorShaper:
    def __init__(self, store: CorStore, mode: str = "both", lambda_r: float = 0.1, lambda_c: float = 0.01):
        if mode not in MODES:
            raise CorkitError(f"unknown --cor-mode '{mode}'; known modes: {', '.join(MODES)}")
        for name, value in (("--lambda-r", lambda_r), ("--lambda-c", lambda_c)):
            if not math.isfinite(value) or value < 0:
                raise CorkitError(f"{name} must be a finite number ≥ 0, got {value}")
        self.store, self.mode = store, mode
        self.lambda_r = float(lambda_r) if mode in ("both", "reward") else 0.0
        self.lambda_c = float(lambda_c) if mode in ("both", "cost") else 0.0
        self.seconds = 0.0

    def shape(self, rewards, costs, cor):
        """The paper's Safe CoR shaping, the one place it is computed: ``(r + λr·CoR,
        c + λc·CoR)``. Works on arrays (per step) and on sums (an episode's Σr, Σc, ΣCoR)."""
        return rewards + self.lambda_r * cor, costs + self.lambda_c * cor

    def cor(self, states: np.ndarray) -> np.ndarray:
        start = time.perf_counter()
        values = np.asarray(self.store.cor(np.ascontiguousarray(states, dtype=np.float32)), dtype=np.float64)
        self.seconds += time.perf_counter() - start
        if values.shape != (states.shape[0],):
            raise CorkitError(f"store returned CoR of shape {values.shape} for {states.shape[0]} states")
        return values


def open_shaper(store_path: str | None, obs_dim: int, env_id: str, mode: str, lambda_r: float,
                lambda_c: float, expected_hash: str | None = None,
                expected_stats_hash: str | None = None,
                allow_other_task: bool = False) -> tuple[CorShaper, Any]:
    """Open and validate the store for training on ``env_id``; returns (shaper, store).

    Checked before a run writes anything: the store is fitted, its states have the task's
    dimension, and it was built from demonstrations of ``env_id`` (a store of another task
    with the same observation size only with ``allow_other_task``, ``--allow-other-task-store``).
    """
    if not store_path:
        raise CorkitError("--cor needs a store: pass --store stores/NAME (build one with `corkit store build`)")
    store = open_store(store_path)
    if int(store.dim) != int(obs_dim):
        raise CorkitError(f"store '{store_path}' holds {store.dim}-dim states but task '{env_id}' has "
                          f"{obs_dim}-dim observations; build the store from demonstrations of '{env_id}'")
    store_env = getattr(store, "env_id", None)
    if store_env and store_env != env_id and not allow_other_task:
        raise CorkitError(f"store '{store_path}' was built from demonstrations of '{store_env}', not "
                          f"'{env_id}'; build a store from '{env_id}' demonstrations, or pass "
                          f"--allow-other-task-store to shape with it anyway")
    if not getattr(store, "fitted", True):
        raise CorkitError(f"store '{store_path}' has no CoR statistics yet; run `corkit fit --store {store_path}`")
    if expected_hash is not None and store.content_hash != expected_hash:
        raise CorkitError(f"store '{store_path}' changed since the run started (content hash "
                          f"{store.content_hash[:12]}… ≠ {expected_hash[:12]}…); resume with the original "
                          f"store or start a new run")
    fitted = getattr(store, "stats_hash", None)
    if expected_stats_hash is not None and fitted is not None and fitted != expected_stats_hash:
        raise CorkitError(f"store '{store_path}' was refitted since the run started (its CoR statistics "
                          f"changed: {fitted[:12]}… ≠ {expected_stats_hash[:12]}…); resume with the original "
                          f"fit or start a new run")
    return CorShaper(store, mode, lambda_r, lambda_c), store
