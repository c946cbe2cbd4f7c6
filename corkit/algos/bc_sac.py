"""BC-SAC: SAC-Lag whose actor also imitates demonstrations (the paper's "SAC + E_D[log π(a|s)]").

The actor minimises

    L_π = ( E_s[ α·log π(ã|s) − min_i Q_i(s, ã) + λ·Q_c(s, ã) ] − w·E_(s,a)~D[log π(a|s)] ) / (1 + λ)

with the log-likelihood of expert pairs under the tanh-Gaussian policy, tanh-corrected and
with the expert actions clipped to ±(1 − ε) (:func:`corkit.algos.imitation.log_likelihood`,
the term SDAC-TRPO / SDAC-TRC share). The imitation term sits on the reward side of the
bracket, so the 1/(1 + λ) rescaling keeps its ratio to the reward term fixed: a binding
constraint weakens imitation and reward alike instead of leaving the policy to imitate alone.
Each actor step draws ``bc_batch_size`` pairs from the demonstrations with the algorithm's
generator (all of them when there are fewer). Everything else is :class:`~corkit.algos.sac_lag.SACLag`.

The trainer hands over the pairs with ``set_demonstrations(states, actions, weight)``
(``--bc-dataset NAME@V --bc-weight w``; actions in the policy's box [−1, 1]); ``update``
refuses to run without them. They are not part of ``state_dict`` (they are the dataset's):
on resume the trainer sets them again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from corkit.algos.buffers import Rollout
from corkit.algos.imitation import Demonstrations, log_likelihood
from corkit.algos.offpolicy import require
from corkit.algos.sac_lag import SACLag, SACLagConfig
from corkit.errors import CorkitError


@dataclass
class BCSACConfig(SACLagConfig):
    bc_batch_size: int = 256  # demonstration pairs per actor step

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self.bc_batch_size >= 1, f"bc_batch_size must be at least 1 (got {self.bc_batch_size})")


class BCSAC(SACLag):
    accepts_demonstrations = True
    name = "bc-sac"
    Config = BCSACConfig

    def __init__(self, obs_dim: int, act_dim: int, config: BCSACConfig, device: torch.device | str = "cpu"):
        super().__init__(obs_dim, act_dim, config, device)
        self.demos: Demonstrations | None = None

    def set_demonstrations(self, states: np.ndarray, actions: np.ndarray, weight: float) -> None:
        """Expert (state, action) pairs, actions in [−1, 1]; ``weight`` is w ≥ 0."""
        self.demos = Demonstrations(states, actions, weight, self.obs_dim, self.act_dim, self.core.device)

    def update(self, rollout: Rollout) -> dict[str, float]:
        if self.demos is None:
            raise CorkitError("bc-sac imitates demonstrations: pass --bc-dataset NAME@V (and --bc-weight W)")
        return super().update(rollout)

    def imitation_term(self) -> torch.Tensor:
        states, actions = self.demos.minibatch(self.config.bc_batch_size, self.core.generator)
        mean, log_std = self.core.actor(states)
        return self.demos.weight * log_likelihood(mean, log_std, actions)
