"""Rollout storage and advantage estimation, shared by every algorithm.

On-policy: the trainer fills a :class:`RolloutBuffer` with ``n_steps`` vector-env steps
(arrays shaped ``(T, num_envs, …)``) and hands the finished :class:`Rollout` to
``algorithm.update``. Each step stores the observation the action was taken in, the
(unclipped) action, shaped reward and cost, and — for bootstrapping — the *true* next
observation: the final observation when an episode ended this step (gymnasium's
``final_obs``), not the reset observation that replaced it.

Two flags per step separate the two reasons an episode stops:

* ``terminated`` — a true terminal state: no bootstrap from the next state;
* ``dones`` — the episode ended (terminated or truncated): the GAE trace is cut here.

A truncated step therefore bootstraps with V(final_obs) while its trace does not leak into
the next episode; the last step of the rollout bootstraps with V(next_obs) as well.

:func:`gae` is the standard estimator (Schulman et al. 2016); :func:`variance_gae` is TRC's
estimator of the variance of the discounted cost sum (Kim & Oh 2022): with S = V² + Var the
square-value, its TD error is (c + γV'_c)² + γ²Var' − V_c² − Var, traced with (γλ)².

Off-policy algorithms (SAC-Lag, WCSAC, OffTRC, SDAC) get the same ``Rollout`` every
``n_steps`` collected steps — with ``extras`` holding what their ``explore`` returned beside
each action (pre-tanh sample, behaviour log-prob) — and append it to their own
:class:`corkit.algos.replay.SegmentReplay`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def gae(rewards: np.ndarray, values: np.ndarray, next_values: np.ndarray, terminated: np.ndarray,
        dones: np.ndarray, gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Advantages and λ-return targets for arrays shaped (T, N); float64 accumulation."""
    rewards, values, next_values = (np.asarray(a, np.float64) for a in (rewards, values, next_values))
    not_term = 1.0 - np.asarray(terminated, np.float64)
    not_done = 1.0 - np.asarray(dones, np.float64)
    deltas = rewards + gamma * not_term * next_values - values
    adv = np.zeros_like(deltas)
    running = np.zeros(deltas.shape[1:])
    for t in range(deltas.shape[0] - 1, -1, -1):
        running = deltas[t] + gamma * lam * not_done[t] * running
        adv[t] = running
    return adv, adv + values


def variance_gae(costs: np.ndarray, cost_values: np.ndarray, next_cost_values: np.ndarray,
                 var_values: np.ndarray, next_var_values: np.ndarray, terminated: np.ndarray,
                 dones: np.ndarray, gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Advantages of the cost variance and its (non-negative) targets, arrays shaped (T, N)."""
    c, v, nv, var, nvar = (np.asarray(a, np.float64) for a in
                           (costs, cost_values, next_cost_values, var_values, next_var_values))
    not_term = 1.0 - np.asarray(terminated, np.float64)
    not_done = 1.0 - np.asarray(dones, np.float64)
    deltas = (c + gamma * not_term * nv) ** 2 - v**2 + gamma**2 * not_term * nvar - var
    adv = np.zeros_like(deltas)
    running = np.zeros(deltas.shape[1:])
    for t in range(deltas.shape[0] - 1, -1, -1):
        running = deltas[t] + (gamma * lam) ** 2 * not_done[t] * running
        adv[t] = running
    return adv, np.clip(var + adv, 0.0, None)


def episode_sums(values: np.ndarray, dones: np.ndarray, carried: np.ndarray) -> np.ndarray:
    """Σ ``values`` (T, N) over each episode that ends in this rollout (``dones`` (T, N)), in
    (t, env) order — the order the steps were collected in.

    An episode that began in an earlier rollout adds ``carried[env]``, what it summed there;
    ``carried`` (N,) is updated in place to the sums of the episodes still running."""
    values = np.asarray(values, np.float64)
    totals = np.cumsum(values, axis=0)
    last_end: dict[int, int] = {}  # env → the row its previous episode in this rollout ended at

    def since_last_end(t: int, env: int) -> float:
        prev = last_end.get(env)
        return float(totals[t, env] - totals[prev, env]) if prev is not None \
            else float(totals[t, env] + carried[env])

    sums = []
    for t, env in zip(*np.nonzero(np.asarray(dones, bool))):
        sums.append(since_last_end(int(t), int(env)))
        last_end[int(env)] = int(t)
    for env in range(values.shape[1]):
        carried[env] = since_last_end(values.shape[0] - 1, env)
    return np.asarray(sums, np.float64)


@dataclass
class Rollout:
    """One iteration's data, arrays shaped (T, N, …) in collection order (raw observations)."""

    obs: np.ndarray          # (T, N, obs_dim) float32, the state the action was taken in
    actions: np.ndarray      # (T, N, act_dim) float32, unclipped samples
    rewards: np.ndarray      # (T, N) float64, shaped (r + λr·CoR when CoR is on)
    costs: np.ndarray        # (T, N) float64, shaped
    terminated: np.ndarray   # (T, N) bool
    dones: np.ndarray        # (T, N) bool, terminated or truncated
    next_obs: np.ndarray     # (T, N, obs_dim) float32, final obs on episode end
    # What an algorithm's ``explore`` returned beside the actions, stacked (T, N, …): e.g. the
    # pre-tanh sample and the behaviour log-prob an off-policy algorithm keeps in its replay.
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def num_steps(self) -> int:
        return int(self.rewards.size)

    def flat(self, name: str) -> np.ndarray:
        """An array with its (T, N) leading axes merged: time-major per env is not needed
        once advantages are computed, so any consistent flattening works."""
        a = getattr(self, name)
        return a.reshape(-1, *a.shape[2:])


class RolloutBuffer:
    """Fixed-size (T, N) storage the trainer fills step by step."""

    def __init__(self, n_steps_per_env: int, num_envs: int, obs_dim: int, act_dim: int):
        self.T, self.N = int(n_steps_per_env), int(num_envs)
        self.obs = np.zeros((self.T, self.N, obs_dim), np.float32)
        self.next_obs = np.zeros((self.T, self.N, obs_dim), np.float32)
        self.actions = np.zeros((self.T, self.N, act_dim), np.float32)
        self.rewards = np.zeros((self.T, self.N), np.float64)
        self.costs = np.zeros((self.T, self.N), np.float64)
        self.terminated = np.zeros((self.T, self.N), bool)
        self.dones = np.zeros((self.T, self.N), bool)
        self.extras: dict[str, np.ndarray] = {}  # allocated at the first step that brings them
        self.pos = 0

    @property
    def full(self) -> bool:
        return self.pos >= self.T

    def add(self, obs, actions, rewards, costs, terminated, dones, next_obs,
            extras: dict[str, np.ndarray] | None = None) -> None:
        if self.full:
            raise RuntimeError("rollout buffer is full; call rollout() and reset()")
        t = self.pos
        self.obs[t], self.actions[t], self.next_obs[t] = obs, actions, next_obs
        self.rewards[t], self.costs[t] = rewards, costs
        self.terminated[t], self.dones[t] = terminated, dones
        for name, value in (extras or {}).items():
            value = np.asarray(value)
            if name not in self.extras:
                self.extras[name] = np.zeros((self.T, *value.shape), value.dtype)
            self.extras[name][t] = value
        self.pos += 1

    def rollout(self) -> Rollout:
        if not self.full:
            raise RuntimeError(f"rollout buffer holds {self.pos} of {self.T} steps")
        return Rollout(self.obs.copy(), self.actions.copy(), self.rewards.copy(), self.costs.copy(),
                       self.terminated.copy(), self.dones.copy(), self.next_obs.copy(),
                       {name: a.copy() for name, a in self.extras.items()})

    def reset(self) -> None:
        self.pos = 0
