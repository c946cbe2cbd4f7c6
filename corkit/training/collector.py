"""Experience collection on gymnasium vector envs, with CoR shaping and episode bookkeeping.

* ``SyncVectorEnv``'s ``AutoresetMode.SAME_STEP`` (through :class:`SameStepVectorEnv`, which
  batches only the info keys read here, ≈ 20 % cheaper per step): when an episode ends, the env
  is reset in the same ``step`` call; the returned observation is the new episode's first one,
  and the step's own final observation and info come in ``infos["final_obs"]`` /
  ``["final_info"]``.
  So there is no dummy reset step in the rollout, the step's cost/violation are read from the
  final info, and a truncated step bootstraps from the final observation.
* CoR shaping (when on) is applied to the finished rollout in one batched call
  (:mod:`corkit.training.shaping`: additive or potential-based).
* Acting is cheap per step: the algorithm's ``rollout_policy()`` (:mod:`corkit.algos.contract`)
  is taken once per rollout — the on-policy family hands a frozen acting function (same numbers
  as ``act``, without its per-call overhead) — and torch runs on one thread while the batch is small (≤
  :data:`ACT_THREADS_MAX_BATCH` envs): a forward pass of a few rows cannot use a second
  thread, and waking one costs far more than the pass on a busy CPU (a 512×512 forward at
  batch 1 measured 13.7 ms with two threads, 0.33 ms with one). The thread count is restored
  for the CoR call and the update; the numbers do not depend on it (the same matmuls run).
* :class:`EpisodeSeeder` reseeds every episode from (seed, env index, episode number). The
  episode counters are part of a checkpoint, so after ``--resume`` every later episode starts
  from exactly the state it would have had without the interruption. (Episodes still running
  at the checkpoint are restarted from their own seed: a resumed run is identical to an
  uninterrupted one whenever checkpoints fall on episode boundaries, e.g. 1000-step episodes
  with n_steps a multiple of 1000 × num_envs.)
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from functools import partial

import gymnasium as gym
import numpy as np
import torch

from corkit import envs
from corkit.envs import episode_seed
from corkit.algos.buffers import RolloutBuffer, episode_sums
from corkit.training.shaping import CorShaper
from corkit.training.vector import INFO_KEYS, SameStepVectorEnv


class EpisodeSeeder(gym.Wrapper):
    """Reset with a seed derived from the episode number (restorable by setting ``episode``)."""

    def __init__(self, env: gym.Env, seed: int, env_index: int):
        super().__init__(env)
        self.base_seed, self.env_index, self.episode = int(seed), int(env_index), 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None:
            seed = episode_seed(self.base_seed, self.env_index, self.episode)
        self.episode += 1
        return self.env.reset(seed=seed, options=options)


# Up to this many envs per step, acting runs on one torch thread (see the module docstring).
ACT_THREADS_MAX_BATCH = 8


@contextlib.contextmanager
def acting_threads(batch: int):
    """One torch thread while acting on ``batch`` ≤ ACT_THREADS_MAX_BATCH rows; restored after."""
    before = torch.get_num_threads()
    if batch > ACT_THREADS_MAX_BATCH or before == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _make_env(env_id: str, seed: int, index: int, overrides: dict) -> gym.Env:
    return EpisodeSeeder(envs.make(env_id, **overrides), seed, index)


@dataclass
class EpisodeStats:
    """A finished training episode's sums (raw and CoR-shaped) and length."""

    reward: float
    cost: float
    violations: int
    reward_shaped: float
    cost_shaped: float
    length: int


@dataclass
class RunningEpisodes:
    """Raw sums of the episode running in each env (one entry per env), across rollouts."""

    reward: np.ndarray
    cost: np.ndarray
    violations: np.ndarray
    length: np.ndarray

    @classmethod
    def zeros(cls, n: int) -> "RunningEpisodes":
        return cls(*(np.zeros(n) for _ in range(4)))

    def add(self, rewards: np.ndarray, costs: np.ndarray, violations: np.ndarray) -> None:
        self.reward += rewards
        self.cost += costs
        self.violations += violations
        self.length += 1.0

    def close(self, t: int, env: int) -> "FinishedEpisode":
        """The episode of ``env`` ended at rollout row ``t``: its sums, and a fresh start."""
        done = FinishedEpisode(t, env, float(self.reward[env]), float(self.cost[env]),
                               int(self.violations[env]), int(self.length[env]))
        for sums in (self.reward, self.cost, self.violations, self.length):
            sums[env] = 0.0
        return done


@dataclass
class FinishedEpisode:
    t: int            # the rollout row of its last step
    env: int
    reward: float
    cost: float
    violations: int
    length: int


@dataclass
class CollectStats:
    episodes: list[EpisodeStats] = field(default_factory=list)
    steps: int = 0
    raw_cost: float = 0.0
    violations: int = 0
    cor_sum: float = 0.0
    seconds: float = 0.0
    env_s: float = 0.0   # of which: inside the vector env's step
    act_s: float = 0.0   # and choosing the actions (the policy's forward pass, sampling)


def to_env_action(actions: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    a = np.clip(actions, -1.0, 1.0)
    if np.all(low == -1.0) and np.all(high == 1.0):
        return a
    return (low + (a + 1.0) * 0.5 * (high - low)).astype(np.float32)


def _info_value(infos: dict, key: str, done: np.ndarray, n: int) -> np.ndarray:
    """Per-env ``infos[key]``, taken from ``final_info`` for envs whose episode just ended."""
    values = np.asarray(infos.get(key, np.zeros(n)), dtype=np.float64).copy()
    final = infos.get("final_info")
    if final is not None and done.any() and key in final:
        mask = done & np.asarray(final.get("_" + key, done), dtype=bool)
        values[mask] = np.asarray(final[key], dtype=np.float64)[mask]
    return values


class Collector:
    def __init__(self, env_id: str, num_envs: int, seed: int, env_overrides: dict | None = None,
                 shaper: CorShaper | None = None, episode_counters: list[int] | None = None):
        self.env_id, self.num_envs, self.shaper = env_id, int(num_envs), shaper
        fns = [partial(_make_env, env_id, seed, i, dict(env_overrides or {})) for i in range(self.num_envs)]
        # gymnasium's SyncVectorEnv semantics (same-step autoreset), batching only the infos read here
        self.vec = SameStepVectorEnv(fns, INFO_KEYS)
        space = self.vec.single_observation_space
        self.obs_dim = int(np.prod(space.shape))
        self.act_dim = int(np.prod(self.vec.single_action_space.shape))
        self.action_low = np.asarray(self.vec.single_action_space.low, np.float32)
        self.action_high = np.asarray(self.vec.single_action_space.high, np.float32)
        if episode_counters is not None:
            for env, count in zip(self.vec.envs, episode_counters):
                env.episode = int(count)
        self.obs, _ = self.vec.reset()
        self.running = RunningEpisodes.zeros(self.num_envs)
        # the running episodes' sums of the shaping terms (F_r, F_c) from earlier rollouts
        self._shaping_carried = np.zeros((2, self.num_envs))
        self._last_cor = np.zeros(0)

    def to_env(self, actions: np.ndarray) -> np.ndarray:
        """Policy actions (box [−1, 1]) → env actions: clipped, then mapped onto [low, high]."""
        return to_env_action(actions, self.action_low, self.action_high)

    @property
    def episode_counters(self) -> list[int]:
        """Episodes started per env; restoring them re-creates the same episode seeds.

        Counted so that the episodes in progress now are started again after a resume."""
        return [int(env.episode) - 1 for env in self.vec.envs]

    def collect(self, algo, buffer: RolloutBuffer) -> CollectStats:
        """Fill ``buffer`` with ``T`` vector steps; CoR shaping is applied once at the end.

        CoR depends only on states, so it is evaluated in one batched call over all T·N
        collected states after the rollout (per-step calls on one or a few states would cost
        more in call overhead than in arithmetic). Episode sums of the shaping terms come from
        a cumulative sum over each env's column (:func:`corkit.algos.buffers.episode_sums`).
        """
        stats = CollectStats()
        start = time.perf_counter()
        buffer.reset()
        finished: list[FinishedEpisode] = []
        with acting_threads(self.num_envs):
            self._steps(algo, buffer, stats, finished)
        shaped_r, shaped_c = self._shape(buffer, finished)
        for ep, f_r, f_c in zip(finished, shaped_r, shaped_c):
            stats.episodes.append(EpisodeStats(ep.reward, ep.cost, ep.violations, ep.reward + f_r,
                                               ep.cost + f_c, ep.length))
        if self.shaper is not None:
            stats.cor_sum = float(self._last_cor.sum())
        stats.seconds = time.perf_counter() - start
        return stats

    def _steps(self, algo, buffer: RolloutBuffer, stats: CollectStats,
               finished: list[FinishedEpisode]) -> None:
        """Step the vector env until ``buffer`` is full (raw rewards and costs)."""
        n, act_dim = self.num_envs, self.act_dim
        policy = algo.rollout_policy()  # the contract (corkit.algos.contract): one per rollout
        unit_box = bool(np.all(self.action_low == -1.0) and np.all(self.action_high == 1.0))
        running = self.running
        clock, env_s, act_s = time.perf_counter, 0.0, 0.0
        while not buffer.full:
            obs = self.obs
            t0 = clock()
            actions, extras = policy(obs)  # extras: e.g. the behaviour log-prob an off-policy replay keeps
            actions = np.asarray(actions, dtype=np.float32).reshape(n, act_dim)
            env_actions = np.clip(actions, -1.0, 1.0) if unit_box else self.to_env(actions)
            t1 = clock()
            next_obs, rewards, terminated, truncated, infos = self.vec.step(env_actions)
            t2 = clock()
            act_s += t1 - t0
            env_s += t2 - t1
            done = np.logical_or(terminated, truncated)
            any_done = bool(done.any())
            costs = _info_value(infos, "cost", done, n)
            violations = _info_value(infos, "violation", done, n)
            if "terminal_violations" in infos or "terminal_violations" in infos.get("final_info", {}):
                violations = violations + _info_value(infos, "terminal_violations", done, n)
            rewards = np.asarray(rewards, np.float64)
            true_next = next_obs
            if any_done:
                true_next = next_obs.copy()
                for i in np.flatnonzero(done):
                    true_next[i] = infos["final_obs"][i]
            t = buffer.pos
            buffer.add(obs, actions, rewards, costs, terminated, done, true_next, extras)
            running.add(rewards, costs, violations)
            stats.steps += n
            stats.raw_cost += float(costs.sum())
            stats.violations += int(violations.sum())
            if any_done:
                for i in np.flatnonzero(done):
                    finished.append(running.close(t, int(i)))
            self.obs = next_obs
        stats.env_s += env_s
        stats.act_s += act_s

    def _shape(self, buffer: RolloutBuffer, finished: list[FinishedEpisode]) -> tuple[list[float], list[float]]:
        """Add the shaping terms (F_r, F_c) to the buffer's rewards and costs; their sums over
        each finished episode (zeros without CoR)."""
        if self.shaper is None:
            return [0.0] * len(finished), [0.0] * len(finished)
        T, N = buffer.T, buffer.N
        cor = self.shaper.cor(buffer.obs.reshape(T * N, -1)).reshape(T, N)
        self._last_cor = cor
        next_cor = None
        if self.shaper.shaping == "potential":
            next_cor = self._next_cor(buffer, cor)
        f_r, f_c = self.shaper.terms(cor, next_cor, buffer.terminated)
        buffer.rewards, buffer.costs = buffer.rewards + f_r, buffer.costs + f_c
        # in (t, env) order, as ``finished`` was collected
        return (list(episode_sums(f_r, buffer.dones, self._shaping_carried[0])),
                list(episode_sums(f_c, buffer.dones, self._shaping_carried[1])))

    def _next_cor(self, buffer: RolloutBuffer, cor: np.ndarray) -> np.ndarray:
        """CoR(s_t+1) of every step. Within an episode s_t+1 is the next row's observation,
        whose CoR is already known; only the last row and the rows where an episode ended
        (whose s_t+1 is the final observation) need the store."""
        next_cor = np.empty_like(cor)
        next_cor[:-1] = cor[1:]
        fresh = np.asarray(buffer.dones, bool).copy()
        fresh[-1] = True
        rows = np.flatnonzero(fresh.reshape(-1))
        flat = next_cor.reshape(-1)
        flat[rows] = self.shaper.cor(buffer.next_obs.reshape(buffer.T * buffer.N, -1)[rows])
        return next_cor

    def close(self) -> None:
        self.vec.close()
