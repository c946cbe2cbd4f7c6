"""Safe CoR reward/cost shaping during training.

For every collected transition (s_t, s_t+1) the store gives CoR ∈ (0, 1) (raw observations, one
batched call over the whole rollout) and the trainer adds a shaping term F to the reward and
the cost. Two forms (``--cor-shaping``):

* ``additive`` (the paper's, the default):  F_r = λr·CoR(s_t),  F_c = λc·CoR(s_t).
  It rewrites the task: the shaped return rewards *looking like* the reward expert, and
  the shaped cost tightens the threshold by λc·E[CoR] a step. With a kernel whose CoR spans most
  of (0, 1) (the classifier's spread ≈ 0.9), λr·CoR can exceed the task reward a step many times
  over and the agent learns to imitate instead of reaching goals.
* ``potential`` (Ng, Harada & Russell 1999):  F = γ·Φ(s_t+1) − Φ(s_t) with Φ = λr·CoR for the
  reward and Φ = λc·CoR for the cost, Φ(s_t+1) = 0 after a true terminal (at a time-limit end
  s_t+1 is the final observation, as the critics bootstrap from it). It keeps the optimal
  policy of the MDP: over an episode Σ_t γᵗ·F_t = γᵀ·Φ(s_T) − Φ(s_0), a bounded term that no
  behaviour can grow, so the shaping guides (it pays the agent *for moving towards* the reward
  expert's states) but cannot take over the task. Applied to the cost it shifts an episode's
  discounted cost by at most λc, so the constraint set barely moves.

Modes choose what is shaped: ``both`` = RewCostCoR, ``reward`` = RewCoR, ``cost`` = CostCoR.

The trainer applies F to the rollout before the algorithm sees it, so on-policy algorithms
train on shaped rewards and costs, and off-policy algorithms store them in their replay: F is a
fixed function of (s_t, s_t+1, terminated), all of which the replay keeps, so a shaped reward
stays correct however old its transition is.

``--lambda-r auto`` (:func:`calibrate`) sets λr from the kernel and the store instead of the
paper's 0.1: λr·(q95 − q05 of CoR over the store's states) = ``fraction`` × the reward expert's
mean task reward a step, so the shaping's range is a stated share of what the task pays.
Time spent inside ``store.cor`` is accumulated so that ``corkit bench train`` can report it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from corkit.errors import CorkitError

MODES = ("both", "reward", "cost")
SHAPINGS = ("additive", "potential")
# λc/λr when both are calibrated (``--lambda-c auto``): the paper's 0.01 / 0.1
PAPER_LAMBDA_RATIO = 0.1
# `--lambda-r auto`: the shaping's range a step is a quarter of what the reward expert earns a
# step, so imitating the reward expert's states can never pay more than a share of the task
DEFAULT_LAMBDA_FRACTION = 0.25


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


@dataclass
class Calibration:
    """Where an automatic λr came from (written to config.toml's [cor_calibration])."""

    fraction: float           # λr·spread = fraction × reward_per_step
    cor_q05: float            # CoR quantiles over the store's reward ∪ safe states
    cor_q95: float
    reward_per_step: float    # the reward expert's mean task reward a step (store episodes)
    lambda_r: float

    @property
    def spread(self) -> float:
        return self.cor_q95 - self.cor_q05


def calibrate(store: Any, fraction: float) -> Calibration:
    """λr with λr·(q95 − q05 of CoR on the store's states) = fraction × reward a step.

    The reward a step is Σ return / Σ length over the store's reward-expert episodes. One line
    when the store has no such episodes, when they earned nothing, or when CoR is flat."""
    if not (math.isfinite(fraction) and fraction > 0):
        raise CorkitError(f"--lambda-fraction must be a finite number > 0 (got {fraction})")
    episodes = getattr(store, "episodes", None)
    rows = episodes[episodes["set"] == "reward"] if episodes is not None and len(episodes) else None
    if rows is None or not len(rows) or rows["return"].isna().all():
        raise CorkitError(f"--lambda-r auto needs the reward expert's episode returns, and store "
                          f"'{getattr(store, 'path', '?')}' has none; pass a number (the paper's: 0.1)")
    reward_per_step = float(rows["return"].sum() / rows["length"].sum())
    if not (math.isfinite(reward_per_step) and reward_per_step > 0):
        raise CorkitError(f"--lambda-r auto: the reward expert's episodes earn {reward_per_step:.4g} a step; "
                          f"nothing to calibrate against, pass a number (the paper's: 0.1)")
    states = np.concatenate([np.asarray(store.states(name), np.float32) for name in ("reward", "safe")])
    cor = np.asarray(store.cor(states), np.float64)
    q05, q95 = (float(q) for q in np.quantile(cor, [0.05, 0.95]))
    if not q95 - q05 > 1e-9:
        raise CorkitError(f"--lambda-r auto: CoR is flat on the store's states (q05 {q05:.4g} = q95 "
                          f"{q95:.4g}); refit the store with another kernel or pass a number")
    return Calibration(float(fraction), q05, q95, reward_per_step, fraction * reward_per_step / (q95 - q05))


class CorShaper:
    def __init__(self, store: CorStore, mode: str = "both", lambda_r: float = 0.1, lambda_c: float = 0.01,
                 shaping: str = "additive", gamma: float = 0.99):
        if mode not in MODES:
            raise CorkitError(f"unknown --cor-mode '{mode}'; known modes: {', '.join(MODES)}")
        if shaping not in SHAPINGS:
            raise CorkitError(f"unknown --cor-shaping '{shaping}'; known: {', '.join(SHAPINGS)}")
        for name, value in (("--lambda-r", lambda_r), ("--lambda-c", lambda_c)):
            if not math.isfinite(value) or value < 0:
                raise CorkitError(f"{name} must be a finite number ≥ 0, got {value}")
        self.store, self.mode, self.shaping, self.gamma = store, mode, shaping, float(gamma)
        self.lambda_r = float(lambda_r) if mode in ("both", "reward") else 0.0
        self.lambda_c = float(lambda_c) if mode in ("both", "cost") else 0.0
        self.seconds = 0.0

    def terms(self, cor: np.ndarray, next_cor: np.ndarray | None = None,
              terminated: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The shaping terms (F_r, F_c) a step, the one place they are computed.

        ``cor`` = CoR(s_t); for ``potential`` also ``next_cor`` = CoR(s_t+1) and ``terminated``
        (Φ(s_t+1) = 0 after a true terminal). Arrays of any matching shape."""
        if self.shaping == "additive":
            unit = np.asarray(cor, np.float64)
        else:
            if next_cor is None or terminated is None:
                raise ValueError("potential shaping needs CoR of the next states and the terminal flags")
            alive = 1.0 - np.asarray(terminated, np.float64)
            unit = self.gamma * np.asarray(next_cor, np.float64) * alive - np.asarray(cor, np.float64)
        return self.lambda_r * unit, self.lambda_c * unit

    def cor(self, states: np.ndarray) -> np.ndarray:
        start = time.perf_counter()
        values = np.asarray(self.store.cor(np.ascontiguousarray(states, dtype=np.float32)), dtype=np.float64)
        self.seconds += time.perf_counter() - start
        if values.shape != (states.shape[0],):
            raise CorkitError(f"store returned CoR of shape {values.shape} for {states.shape[0]} states")
        return values


def open_shaper(store_path: str | None, obs_dim: int, env_id: str, mode: str, lambda_r: float,
                lambda_c: float, shaping: str = "additive", gamma: float = 0.99,
                auto_fraction: float | None = None, auto_lambda_c: bool = False,
                expected_hash: str | None = None,
                expected_stats_hash: str | None = None,
                allow_other_task: bool = False) -> tuple[CorShaper, Any, Calibration | None]:
    """Open and validate the store for training on ``env_id``; returns (shaper, store,
    calibration). With ``auto_fraction`` λr is calibrated on the store (:func:`calibrate`;
    ``auto_lambda_c``: λc too, at the paper's ratio) and ``calibration`` says from what.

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
    calibration = None
    if auto_fraction is not None:
        calibration = calibrate(store, auto_fraction)
        lambda_r = calibration.lambda_r
        if auto_lambda_c:
            lambda_c = PAPER_LAMBDA_RATIO * lambda_r
    return CorShaper(store, mode, lambda_r, lambda_c, shaping, gamma), store, calibration
