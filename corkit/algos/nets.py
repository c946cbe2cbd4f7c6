"""Networks shared by the algorithms: a Gaussian MLP policy, value MLPs, an observation normaliser.

* :class:`GaussianPolicy` — ``obs → mean`` MLP plus a state-independent ``log_std`` vector
  (initialised to ``log_std_init``, −1 as in TRC), or with ``std_head="state"`` a linear
  log-std head on the mean's last hidden layer (the references' TRC/CPO policies; weights
  near 0 and bias ``log_std_init``, so the first policy's std is the same everywhere). Either
  way the KL between two policies is the closed form of diagonal Gaussians per state, which
  is what the trust-region Fisher products differentiate. Policies act in the normalised action box [−1, 1]^n; with
  ``mean_activation="tanh"`` (default, like TRC's sigmoid and lppo's tanh outputs) the mean
  stays inside it: an unbounded mean drifts far past the bound while every action beyond it
  is clipped to the same one, and a small-KL step then takes dozens of iterations to bring it
  back. Actions are sampled unclipped (their log-probability stays exact); the trainer clips
  them to [−1, 1] and maps them onto the env's bounds.
* :class:`ValueNet` — the same MLP body with one output; ``positive=True`` puts a softplus on
  it (TRC's cost-std critic).
* :class:`ObsNormalizer` — running mean/variance (Chan et al.'s parallel update, float64) kept
  as module buffers so ``state_dict()`` round-trips exactly; stats change only between
  iterations (the algorithms update it at the end of ``update``), so the observations the
  rollout was collected with and the ones the losses see are normalised identically.
"""

from __future__ import annotations

import copy

from typing import Sequence

import numpy as np
import torch
from torch import nn

_ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, activation: str = "relu",
        out_gain: float = 1.0) -> nn.Sequential:
    """Linear layers with ``activation`` between them; orthogonal init, zero biases.

    The last layer gets gain ``out_gain`` (0.01 for a policy mean: start near zero actions).
    """
    if activation not in _ACTIVATIONS:
        raise ValueError(f"unknown activation '{activation}'; known: {', '.join(_ACTIVATIONS)}")
    layers: list[nn.Module] = []
    dims = [in_dim, *hidden]
    for a, b in zip(dims[:-1], dims[1:]):
        lin = nn.Linear(a, b)
        nn.init.orthogonal_(lin.weight, gain=2**0.5)
        nn.init.zeros_(lin.bias)
        layers += [lin, _ACTIVATIONS[activation]()]
    out = nn.Linear(dims[-1], out_dim)
    nn.init.orthogonal_(out.weight, gain=out_gain)
    nn.init.zeros_(out.bias)
    layers.append(out)
    return nn.Sequential(*layers)


STD_HEADS = ("parameter", "state")


class GaussianPolicy(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (512, 512),
                 activation: str = "relu", log_std_init: float = -1.0, mean_activation: str = "tanh",
                 std_head: str = "parameter"):
        super().__init__()
        if mean_activation not in ("tanh", "none"):
            raise ValueError(f"unknown mean_activation '{mean_activation}'; known: tanh, none")
        if std_head not in STD_HEADS:
            raise ValueError(f"unknown std_head '{std_head}'; known: {', '.join(STD_HEADS)}")
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.squash = mean_activation == "tanh"
        self.state_std = std_head == "state"
        self.mean_net = mlp(obs_dim, hidden, act_dim, activation, out_gain=0.01)
        if self.state_std:
            self.log_std_head = nn.Linear(self.mean_net[-1].in_features, act_dim)
            nn.init.orthogonal_(self.log_std_head.weight, gain=0.01)
            nn.init.constant_(self.log_std_head.bias, float(log_std_init))
        else:
            self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, std), both shaped (N, act_dim)."""
        if self.state_std:
            h = self.mean_net[:-1](obs)
            mean, log_std = self.mean_net[-1](h), self.log_std_head(h)
        else:
            mean, log_std = self.mean_net(obs), self.log_std
        if self.squash:
            mean = torch.tanh(mean)
        std = torch.exp(log_std.clamp(-20.0, 2.0)).expand_as(mean)
        return mean, std

    def distribution(self, obs: torch.Tensor) -> torch.distributions.Normal:
        mean, std = self(obs)
        return torch.distributions.Normal(mean, std)

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.distribution(obs).log_prob(actions).sum(-1)


def gaussian_kl(old_mean: torch.Tensor, old_std: torch.Tensor, mean: torch.Tensor,
                std: torch.Tensor) -> torch.Tensor:
    """Mean over states of KL(old ‖ new) of diagonal Gaussians, summed over action dims."""
    var_ratio = (old_std / std) ** 2
    kl = 0.5 * (var_ratio + ((mean - old_mean) / std) ** 2 - 1.0 - torch.log(var_ratio))
    return kl.sum(-1).mean()


class PolicyChange:
    """How ``policy`` has moved, on one batch, from its parameters when this was made: the
    probability ratios π/π_old of ``actions`` and the mean KL(π_old ‖ π). Each call evaluates the
    policy afresh, so gradients reach its current parameters (the trust-region and PPO steps)."""

    def __init__(self, policy: GaussianPolicy, obs: torch.Tensor, actions: torch.Tensor):
        self.policy, self.obs, self.actions = policy, obs, actions
        with torch.no_grad():
            self.old = policy.distribution(obs)
            self.old_logp = self.old.log_prob(actions).sum(-1)

    def _kl(self, new: torch.distributions.Normal) -> torch.Tensor:
        return gaussian_kl(self.old.loc, self.old.scale, new.loc, new.scale)

    def __call__(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(ratio per sample, mean KL), both differentiable."""
        new = self.policy.distribution(self.obs)
        return torch.exp(new.log_prob(self.actions).sum(-1) - self.old_logp), self._kl(new)

    def kl_every(self, k: int) -> torch.Tensor:
        """Mean KL(π_old ‖ π) on every ``k``-th state (differentiable): the Fisher-vector
        products' KL, on a subsample when k > 1."""
        new = self.policy.distribution(self.obs[::k])
        return gaussian_kl(self.old.loc[::k], self.old.scale[::k], new.loc, new.scale)

    @torch.no_grad()
    def kl_and_entropy(self) -> tuple[float, float]:
        """The KL now and the policy's mean entropy on the batch's states."""
        new = self.policy.distribution(self.obs)
        return float(self._kl(new)), float(new.entropy().sum(-1).mean())


class ValueNet(nn.Module):
    def __init__(self, obs_dim: int, hidden: Sequence[int] = (512, 512), activation: str = "relu",
                 positive: bool = False):
        super().__init__()
        self.net = mlp(obs_dim, hidden, 1, activation, out_gain=1.0)
        self.positive = positive

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        v = self.net(obs).squeeze(-1)
        return nn.functional.softplus(v) if self.positive else v


class ObsNormalizer(nn.Module):
    """(obs − mean) / sqrt(var + eps), clipped to ±clip; identity while ``count`` is 0."""

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8, enabled: bool = True):
        super().__init__()
        self.clip, self.eps, self.enabled = float(clip), float(eps), bool(enabled)
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, batch: torch.Tensor) -> None:
        if not self.enabled:
            return
        x = batch.reshape(-1, self.mean.numel()).to(torch.float64)
        n = float(x.shape[0])
        if n == 0:
            return
        b_mean, b_var = x.mean(0), x.var(0, unbiased=False)
        total = self.count + n
        delta = b_mean - self.mean
        m2 = self.var * self.count + b_var * n + delta**2 * self.count * n / total
        self.mean.copy_(self.mean + delta * n / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if not self.enabled or float(self.count) == 0.0:
            return obs
        out = (obs.to(torch.float64) - self.mean) / torch.sqrt(self.var + self.eps)
        return out.clamp(-self.clip, self.clip).to(obs.dtype)


_FAST_ACTIVATIONS = {nn.ReLU: torch.relu, nn.Tanh: torch.tanh}


class RolloutActor:
    """``mean + std · ε`` for a frozen policy and normaliser: the per-step acting of a rollout
    without the per-call module and dtype overhead, bit-identical to
    ``OnPolicyAlgorithm.act(obs)``.

    Valid while the policy's parameters and the normaliser's statistics stay unchanged, i.e.
    for one rollout (the algorithms change both only in ``update``); make a new one after.
    What it saves, per call: the module calls (``nn.Sequential``, ``nn.Linear``, …), the
    normaliser's ``count`` check and ``sqrt(var + eps)``, ``exp(log_std)`` and two tensor
    conversions. The normalisation runs in float64 numpy (the same correctly rounded
    subtract, divide, clip and cast as the torch path); the layers are the same
    ``torch.nn.functional.linear`` calls on the same tensors; the noise is drawn from torch's
    global generator exactly as ``torch.randn_like(mean)`` draws it.
    """

    def __init__(self, policy: GaussianPolicy, normalizer: "ObsNormalizer"):
        with torch.no_grad():
            self.obs_dim = policy.obs_dim
            self.layers: list = []
            for m in policy.mean_net:
                if isinstance(m, nn.Linear):  # CPU copies when training runs elsewhere (rollouts act here)
                    self.layers.append((m.weight.detach().cpu(), m.bias.detach().cpu()))
                else:
                    self.layers.append(_FAST_ACTIVATIONS.get(type(m), m))
            self.squash = policy.squash
            if policy.state_std:  # the std is a function of the last hidden layer, as forward
                head = policy.log_std_head
                self.std_layer = (head.weight.detach().cpu(), head.bias.detach().cpu())
            else:
                self.std_layer = None
                self.std = torch.exp(policy.log_std.detach().clamp(-20.0, 2.0)).cpu().numpy().copy()
            self.normalize = normalizer.enabled and float(normalizer.count) != 0.0
            if self.normalize:
                self.mean = normalizer.mean.cpu().numpy().copy()
                self.denom = torch.sqrt(normalizer.var + normalizer.eps).cpu().numpy().copy()
                self.clip = normalizer.clip

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Sampled (unclipped) actions for raw observations shaped (N, obs_dim)."""
        x = np.asarray(obs, np.float32).reshape(-1, self.obs_dim)
        if self.normalize:
            y = (x.astype(np.float64) - self.mean) / self.denom
            np.maximum(y, -self.clip, out=y)  # clamp(−clip, clip), NaN kept, as torch.clamp
            np.minimum(y, self.clip, out=y)
            x = y.astype(np.float32)
        h = torch.from_numpy(np.ascontiguousarray(x))
        with torch.no_grad():
            for layer in self.layers[:-1]:
                h = torch.nn.functional.linear(h, *layer) if isinstance(layer, tuple) else layer(h)
            mean = torch.nn.functional.linear(h, *self.layers[-1])
            if self.squash:
                mean = torch.tanh(mean)
            if self.std_layer is None:
                std = self.std
            else:
                std = torch.exp(torch.nn.functional.linear(h, *self.std_layer).clamp(-20.0, 2.0)).numpy()
            noise = torch.randn(mean.shape, dtype=mean.dtype)
        return mean.numpy() + std * noise.numpy()


def modules_state(nets: dict[str, nn.Module], optimizers: dict[str, torch.optim.Optimizer]) -> dict:
    """``{"nets": …, "optimizers": …}`` as deep copies (no tensor shared with the live modules)."""
    return copy.deepcopy({"nets": {k: m.state_dict() for k, m in nets.items()},
                          "optimizers": {k: o.state_dict() for k, o in optimizers.items()}})


def load_modules_state(nets: dict[str, nn.Module], optimizers: dict[str, torch.optim.Optimizer],
                       state: dict) -> None:
    """Load what :func:`modules_state` saved; KeyError naming the networks a state lacks."""
    missing = set(nets) - set(state.get("nets", {}))
    if missing:
        raise KeyError(f"state has no entry for {sorted(missing)}")
    for k, m in nets.items():
        m.load_state_dict(state["nets"][k])
    for k, o in optimizers.items():
        o.load_state_dict(state["optimizers"][k])
