"""The log-likelihood imitation term E_D[log π(a|s)] over expert (state, action) pairs.

Safe CoR's SDAC-TRPO / SDAC-TRC baselines (and BC-SAC) add ``weight · mean log π(a|s)`` over
demonstration pairs to the policy objective. For a tanh-squashed Gaussian policy, a = tanh(u)
with u ~ N(mean, std), so

    log π(a|s) = log N(u; mean, std) − Σ_i log(1 − tanh²(u_i)),      u = atanh(a).

Expert actions often sit exactly on the box edge (a clipped Gaussian expert), where atanh is
infinite; they are first clipped to ±(1 − ε). The default ε = 1e-3 keeps u within ±3.8, so a
saturated expert action asks for a large but finite pre-tanh mean instead of dominating the
term with a value near −∞ (ε = 1e-6 would put it at ±7.3 and multiply its squared error by 3.7).

:func:`log_likelihood` is pure: it takes the policy's pre-tanh (mean, log_std) at the expert
states, so any algorithm with a tanh-Gaussian policy can use it. :class:`Demonstrations`
holds the validated pairs and draws minibatches from a caller-owned generator.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from corkit.errors import CorkitError

DEFAULT_EPS = 1e-3
_LOG2 = math.log(2.0)


def squash_log_det(u: torch.Tensor) -> torch.Tensor:
    """Σ_i log(1 − tanh²(u_i)) over the last axis, computed stably as 2·(log 2 − u − softplus(−2u))."""
    return (2.0 * (_LOG2 - u - torch.nn.functional.softplus(-2.0 * u))).sum(-1)


def unsquash(actions: torch.Tensor, eps: float = DEFAULT_EPS) -> torch.Tensor:
    """u = atanh(clip(a, −(1 − ε), 1 − ε))."""
    return torch.atanh(actions.clamp(-1.0 + eps, 1.0 - eps))


def log_likelihood(mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor,
                   eps: float = DEFAULT_EPS) -> torch.Tensor:
    """Mean over pairs of the tanh-corrected log π(a|s); ``mean``/``log_std`` are the policy's
    pre-tanh Gaussian at the expert states, ``actions`` the expert's actions in [−1, 1]."""
    u = unsquash(actions, eps)
    gaussian = (-0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    return (gaussian - squash_log_det(u)).mean()


class Demonstrations:
    """Expert pairs for the imitation term, checked against the policy's dimensions.

    ``actions`` must already be in the policy's normalised box [−1, 1] (the trainer maps a
    dataset's env actions back with the task's bounds).
    """

    def __init__(self, states: np.ndarray, actions: np.ndarray, weight: float, obs_dim: int, act_dim: int,
                 device: torch.device | str = "cpu"):
        states, actions = np.asarray(states), np.asarray(actions)
        if states.ndim != 2 or states.shape[1] != obs_dim:
            raise CorkitError(f"demonstration states are shaped {states.shape}, the policy needs (N, {obs_dim}); "
                              f"use a dataset of the same env")
        if actions.ndim != 2 or actions.shape[1] != act_dim:
            raise CorkitError(f"demonstration actions are shaped {actions.shape}, the policy needs (N, {act_dim}); "
                              f"use a dataset of the same env")
        if len(states) != len(actions) or len(states) == 0:
            raise CorkitError(f"demonstrations need as many states as actions, at least one "
                              f"(got {len(states)} and {len(actions)})")
        if not (np.all(np.isfinite(states)) and np.all(np.isfinite(actions))):
            raise CorkitError("demonstrations hold NaN/inf states or actions; re-export the dataset")
        if not (math.isfinite(weight) and weight >= 0):
            raise CorkitError(f"--bc-weight must be a finite number ≥ 0 (got {weight})")
        self.states = torch.as_tensor(states, dtype=torch.float32).to(device)
        self.actions = torch.as_tensor(actions, dtype=torch.float32).clamp(-1.0, 1.0).to(device)
        self.weight = float(weight)

    def __len__(self) -> int:
        return len(self.states)

    def minibatch(self, batch_size: int, generator: torch.Generator | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor]:
        """``batch_size`` pairs drawn uniformly with replacement (all of them, in order, when
        ``batch_size`` ≥ their number)."""
        if batch_size >= len(self):
            return self.states, self.actions
        idx = torch.randint(0, len(self), (int(batch_size),), generator=generator).to(self.states.device)
        return self.states[idx], self.actions[idx]
