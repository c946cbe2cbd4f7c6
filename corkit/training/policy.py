"""``load_policy``: a trained policy, alone, from a run directory or a checkpoint file.

Used by ``corkit collect --policy``, ``corkit eval`` and ``corkit export``. The returned object
rebuilds only the Gaussian policy and its observation normaliser, or, for any other policy, the
algorithm without its replay (the checkpoint is memory-mapped, so an off-policy run's replay is
neither read into memory nor copied: only the integrity digest reads its bytes). ``act``
accepts (obs_dim,) or (N, obs_dim) raw observations and returns env actions (clipped to
[−1, 1] and mapped onto the task's bounds, as during training). Callers compare ``env_id`` /
``obs_dim`` with their task and reject a mismatch.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from corkit import algos
from corkit.algos.nets import GaussianPolicy, ObsNormalizer
from corkit.errors import CorkitError
from corkit.hashing import sha256_file
from corkit.training import checkpoint as ckpt
from corkit.training.collector import to_env_action


def _display(path: Path) -> str:
    rel = os.path.relpath(path)
    return str(path) if rel.startswith("..") else rel


class LoadedPolicy:
    """A trained policy for acting: the on-policy Gaussian rebuilt alone, any other policy
    through its algorithm rebuilt from the checkpoint (``policy.kind`` says which)."""

    def __init__(self, data: dict, path: Path, run_dir: Path | None):
        meta = data["policy"]
        self.env_id: str = data["env_id"]
        self.algo: str = data["algo"]
        self.obs_dim, self.act_dim = int(meta["obs_dim"]), int(meta["act_dim"])
        self.env_steps = int(data["trainer"]["env_steps"])
        self.checkpoint = Path(path)
        self.policy_id = f"{_display(run_dir if run_dir is not None else path)}@step{self.env_steps}"
        self.content_hash = sha256_file(path)
        self.kind = meta.get("kind", "gaussian")
        try:
            if self.kind == "gaussian":
                self._build_gaussian(meta, data["state"])
            else:
                self._build_algorithm(data)
        except (KeyError, RuntimeError, TypeError, ValueError, CorkitError) as exc:
            raise CorkitError(f"checkpoint '{path}' holds no usable policy ({str(exc).splitlines()[0]})") from None
        self._low = meta["action_low"].numpy().astype(np.float32)
        self._high = meta["action_high"].numpy().astype(np.float32)
        self._gen = torch.Generator().manual_seed(0)

    def _build_gaussian(self, meta: dict, state: dict) -> None:
        self._net = GaussianPolicy(self.obs_dim, self.act_dim, tuple(meta["hidden_sizes"]), meta["activation"],
                                   meta["log_std_init"], meta["mean_activation"],
                                   meta.get("std_head", "parameter"))  # checkpoints before it: the vector
        self._norm = ObsNormalizer(self.obs_dim, enabled=bool(meta["normalize_obs"]))
        self._net.load_state_dict(state["nets"]["policy"])
        self._norm.load_state_dict(state["nets"]["normalizer"])
        self._net.eval()

    def _build_algorithm(self, data: dict) -> None:
        cls = algos.get(self.algo)
        defaults = cls.Config()
        table = {k: tuple(v) if isinstance(getattr(defaults, k, None), tuple) else v
                 for k, v in data["algo_config"].items()}
        self._algo = cls(self.obs_dim, self.act_dim, cls.Config(**table))
        # acting needs the networks, never the replay: an empty one is neither allocated nor
        # copied (an off-policy learner makes its replay at its first rollout or from a state)
        self._algo.load_state_dict(_without_replay(data["state"]))

    @property
    def action_low(self) -> np.ndarray:
        return self._low.copy()

    @property
    def action_high(self) -> np.ndarray:
        return self._high.copy()

    def modules(self) -> tuple[torch.nn.Module, ObsNormalizer | None] | object:
        """What ``act`` runs: ``(policy net, normaliser)`` for the on-policy Gaussian, else the
        rebuilt algorithm (whose policy and normaliser its own attributes name)."""
        return (self._net, self._norm) if self.kind == "gaussian" else self._algo

    def seed(self, seed: int) -> None:
        """Seed the sampling noise of stochastic ``act`` calls."""
        self._gen.manual_seed(int(seed))
        if self.kind != "gaussian":
            torch.manual_seed(int(seed))  # the algorithm samples from torch's generator

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        if x.shape[-1] != self.obs_dim or x.ndim not in (1, 2):
            raise CorkitError(f"policy '{self.policy_id}' expects observations shaped ({self.obs_dim},) or "
                              f"(N, {self.obs_dim}), got {x.shape}")
        x = x.reshape(-1, self.obs_dim)
        if self.kind == "gaussian":
            mean, std = self._net(self._norm(torch.from_numpy(x)))
            a = (mean if deterministic else mean + std * torch.randn(mean.shape, generator=self._gen)).numpy()
        else:
            a = np.asarray(self._algo.act(x, deterministic=deterministic), np.float32).reshape(-1, self.act_dim)
        a = to_env_action(a, self._low, self._high)
        return a[0] if single else a

    def set_weights(self, policy_state: dict) -> None:
        """Replace the policy network's weights, e.g. by a perturbed copy (diagnostics)."""
        self._net.load_state_dict(policy_state)

    def __repr__(self) -> str:
        return f"LoadedPolicy({self.policy_id}, {self.algo} on {self.env_id})"


def _without_replay(state):
    """``state`` with every ``replay`` entry emptied (the off-policy learners' experience)."""
    if not isinstance(state, dict):
        return state
    return {k: ({} if k == "replay" and isinstance(v, dict) else _without_replay(v)) for k, v in state.items()}


def load_policy(path: str | Path) -> LoadedPolicy:
    """The policy in run directory ``path`` (its newest checkpoint) or checkpoint file ``path``."""
    path = Path(path)
    if path.is_dir():
        found = ckpt.list_checkpoints(path)
        if not found:
            raise CorkitError(f"run '{path}' has no checkpoints (looked in {path / 'checkpoints'}); train it first")
        file, run_dir = found[-1][1], path
    elif path.is_file():
        file = path
        run_dir = path.parent.parent if path.parent.name == "checkpoints" else None
    else:
        raise CorkitError(f"policy '{path}' does not exist (give a run directory or a checkpoint file)")
    return LoadedPolicy(ckpt.load(file, mmap=True), file, run_dir)  # mmap: the replay stays on disk
