"""The exported policy as one torch module: raw observation → env action, deterministically.

``ExportedPolicy`` is a :class:`torch.nn.Sequential` of up to three stages, chosen when it is
built (no branches left in the graph):

1. **the observation normaliser, folded in** — ``clip((obs − μ) / sqrt(σ² + ε), ±c)`` in
   float64 with the running statistics as constants, cast back to float32, exactly as
   :class:`~corkit.algos.nets.ObsNormalizer` computes it; left out where the normaliser is
   disabled, has seen no data yet, or the algorithm has none (the SAC family);
2. **the deterministic policy action in [−1, 1]** — the mean of the on-policy
   :class:`~corkit.algos.nets.GaussianPolicy` (``kind = "gaussian"``), or tanh of the mean of
   the off-policy :class:`~corkit.algos.squashed.TanhGaussianPolicy` (``kind = "algorithm"``);
3. **the env action** — clipped to [−1, 1] and mapped onto the task's [low, high], as the
   trainer does (:func:`corkit.training.collector.to_env_action`); only the clip where the
   task's box is [−1, 1] already.

Input ``obs`` (N, obs_dim) float32, output ``action`` (N, act_dim) float32.

Where the off-policy algorithms keep their policy: SDAC and OffTRC
(:class:`~corkit.algos.squashed.SquashedTrustRegion`) as ``.policy`` and ``.normalizer``; the
SAC family (SAC-Lag, BC-SAC, WCSAC) holds its actor in its :class:`~corkit.algos.sac_common.SACCore`
as ``.core.actor`` and normalises nothing — :func:`_squashed_parts` is the one adapter for that.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from corkit.algos.nets import GaussianPolicy, ObsNormalizer
from corkit.algos.squashed import TanhGaussianPolicy
from corkit.errors import CorkitError
from corkit.training.policy import LoadedPolicy


class FoldedNormalizer(nn.Module):
    """An :class:`ObsNormalizer`'s forward with its statistics frozen as constants."""

    def __init__(self, norm: ObsNormalizer):
        super().__init__()
        self.clip = float(norm.clip)
        self.register_buffer("mean", norm.mean.detach().clone().to(torch.float64))
        # the same float64 sqrt the normaliser takes at every call, taken once
        self.register_buffer("std", torch.sqrt(norm.var.detach().to(torch.float64) + norm.eps))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        out = (obs.to(torch.float64) - self.mean) / self.std
        return out.clamp(-self.clip, self.clip).to(torch.float32)


class GaussianMean(nn.Module):
    """The mean action of a :class:`GaussianPolicy` (its tanh, if it has one, included)."""

    def __init__(self, policy: GaussianPolicy):
        super().__init__()
        self.policy = policy

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.policy(obs)[0]


class SquashedMean(nn.Module):
    """tanh(mean) of a :class:`TanhGaussianPolicy`."""

    def __init__(self, policy: TanhGaussianPolicy):
        super().__init__()
        self.policy = policy

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.policy(obs)[0])


class ClipToUnitBox(nn.Module):
    def forward(self, action: torch.Tensor) -> torch.Tensor:
        return action.clamp(-1.0, 1.0)


class ClipAndRescale(nn.Module):
    """clip(a, ±1) mapped onto [low, high]: low + (a + 1)·½·(high − low), in float32."""

    def __init__(self, low: np.ndarray, high: np.ndarray):
        super().__init__()
        self.register_buffer("low", torch.from_numpy(np.asarray(low, np.float32).copy()))
        self.register_buffer("span", torch.from_numpy((np.asarray(high, np.float32) - np.asarray(low, np.float32))))

    def forward(self, action: torch.Tensor) -> torch.Tensor:
        a = action.clamp(-1.0, 1.0)
        return self.low + (a + 1.0) * 0.5 * self.span


@dataclass
class PolicyParts:
    """What a loaded policy is made of, for export."""

    kind: str                        # "gaussian" or "algorithm"
    head: nn.Module                  # obs (normalised) → action in [−1, 1]
    normalizer: ObsNormalizer | None  # None: the algorithm does not normalise
    low: np.ndarray
    high: np.ndarray


def _squashed_parts(algo) -> tuple[TanhGaussianPolicy, ObsNormalizer | None]:
    """(tanh-Gaussian policy, normaliser) of an off-policy algorithm."""
    policy = getattr(algo, "policy", None)
    if isinstance(policy, TanhGaussianPolicy):  # SDAC, OffTRC
        norm = getattr(algo, "normalizer", None)
        return policy, norm if isinstance(norm, ObsNormalizer) else None
    # the adapter: SAC-Lag, BC-SAC and WCSAC keep the actor in SACCore and act on raw observations
    core = getattr(algo, "core", None)
    actor = getattr(core, "actor", None)
    if isinstance(actor, TanhGaussianPolicy):
        return actor, None
    raise CorkitError(f"cannot export the policy of algorithm '{getattr(algo, 'name', type(algo).__name__)}': "
                      f"it holds neither a Gaussian nor a tanh-Gaussian policy")


def policy_parts(loaded: LoadedPolicy) -> PolicyParts:
    """The networks ``loaded.act(obs, deterministic=True)`` runs, taken from the loaded policy
    (the very modules it acts with, so the export and ``act`` cannot drift apart)."""
    low, high = loaded.action_low.astype(np.float32), loaded.action_high.astype(np.float32)
    if loaded.kind == "gaussian":
        net, norm = loaded.modules()
        return PolicyParts("gaussian", GaussianMean(net), norm, low, high)
    policy, norm = _squashed_parts(loaded.modules())
    return PolicyParts(loaded.kind, SquashedMean(policy), norm, low, high)


@dataclass
class ExportModule:
    module: nn.Sequential          # eval mode, no gradients
    stages: dict[str, object]      # what each stage is (for the metadata and the report)
    low: np.ndarray                # the task's action bounds (float32)
    high: np.ndarray


def build_module(loaded: LoadedPolicy) -> ExportModule:
    """The export module of a loaded policy and a description of its stages."""
    parts = policy_parts(loaded)
    stages: list[nn.Module] = []
    norm = parts.normalizer
    folded = norm is not None and norm.enabled and float(norm.count) > 0.0
    if folded:
        stages.append(FoldedNormalizer(norm))
    stages.append(parts.head)
    unit_box = bool(np.all(parts.low == -1.0) and np.all(parts.high == 1.0))
    stages.append(ClipToUnitBox() if unit_box else ClipAndRescale(parts.low, parts.high))
    module = nn.Sequential(*stages).eval()
    for p in module.parameters():
        p.requires_grad_(False)
    info = {"normalizer": "folded" if folded else "none",
            "head": "mean" if parts.kind == "gaussian" else "tanh(mean)",
            "action_map": "clip" if unit_box else "clip+rescale"}
    return ExportModule(module, info, parts.low, parts.high)
