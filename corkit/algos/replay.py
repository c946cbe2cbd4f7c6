"""Replay for the off-policy family: one contiguous ring of transitions per env.

The trainer hands every ``n_steps`` collected steps to ``algorithm.update`` as a
:class:`~corkit.algos.buffers.Rollout` (arrays ``(T, N, …)``); the algorithm appends it here.
Each env ``i`` owns row ``i`` of every array, a ring of ``capacity_per_env`` transitions in
the order they were collected, so a slice of consecutive ages is a piece of one env's
trajectory. That is what the λ-return targets of SDAC and OffTRC need: they run backwards over
contiguous segments and cut their traces where ``dones`` marks an episode end.

Ages, not slots: ``age 0`` is the oldest stored transition of an env and ``age size − 1`` the
newest; slot = (oldest slot + age) mod capacity. A window taken in ages never crosses the
ring's write point (where the newest transition meets the oldest) but may cross the physical
end of the arrays, which is no discontinuity in time. All envs receive the same number of
steps per append, so one ``size`` and one write position serve every row.

Per transition: obs, actions (the squashed action the env received, in [−1, 1]), rewards and
costs (already CoR-shaped by the trainer), terminated (= "fail": a true terminal, no
bootstrap), dones (terminated or truncated: traces are cut), next_obs (the final observation
on an episode end), and any per-step extras an algorithm's ``explore`` returned — by default
the pre-tanh sample ``u`` and the behaviour log-probability ``logp`` = log μ(u|s).

Two ways to read it:

* :meth:`SegmentReplay.latest_and_window` — per env the newest ``n_latest`` transitions plus
  one random contiguous window of ``window`` older ones, as the SDAC/OffTRC reference code
  draws a batch (200 + 1,800 per env, 5 envs → 10,000). Returned as segment batches shaped
  ``(num_envs, length, …)``.
* :meth:`SegmentReplay.sample_transitions` — ``batch_size`` transitions uniformly over all
  stored ones (the SAC family).

``num_envs`` may be given as ``None``: the arrays are then allocated on the first
:meth:`~SegmentReplay.append` (or :meth:`~SegmentReplay.load_state_dict`), with the rollout's
number of envs. ``state_dict`` holds CPU tensors and ints only, the stored transitions in age
order, so it loads with ``torch.load(weights_only=True)`` on any machine and a loaded replay
answers every query exactly as the saved one.

**Device.** The rings are torch tensors on ``device`` (the algorithm's: ``corkit train
--device``), so every batch is read where the networks are; a rollout is copied there once
when appended. Which transitions are read is drawn on the CPU with the algorithm's
generator, as on the CPU: a run's draws do not depend on its device.
"""

from __future__ import annotations

import numpy as np
import torch

from corkit.algos.buffers import Rollout
from corkit.errors import CorkitError

_TORCH = {np.float32: torch.float32, np.bool_: torch.bool}
# name → (dtype, per-step shape builder); extras are float32 with their declared shapes.
_CORE = ("obs", "actions", "rewards", "costs", "terminated", "dones", "next_obs")
DEFAULT_EXTRAS: dict[str, tuple[int, ...]] = {"u": (-1,), "logp": ()}  # -1: act_dim


class SegmentReplay:
    def __init__(self, capacity_per_env: int, num_envs: int | None, obs_dim: int, act_dim: int,
                 extras: dict[str, tuple[int, ...]] | None = None, device: torch.device | str = "cpu"):
        if int(capacity_per_env) < 1:
            raise ValueError(f"capacity_per_env must be at least 1, got {capacity_per_env}")
        self.capacity = int(capacity_per_env)
        self.device = torch.device(device)
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        extras = DEFAULT_EXTRAS if extras is None else extras
        self.extra_shapes = {k: tuple(self.act_dim if d == -1 else int(d) for d in shape)
                             for k, shape in extras.items()}
        self.num_envs: int | None = None
        self.size = 0  # transitions stored per env
        self.pos = 0   # the slot the next transition goes to
        self._data: dict[str, torch.Tensor] = {}
        if num_envs is not None:
            self._allocate(int(num_envs))

    # ------------------------------------------------------------------ layout
    def _shapes(self) -> dict[str, tuple[tuple[int, ...], type]]:
        shapes = {"obs": ((self.obs_dim,), np.float32), "actions": ((self.act_dim,), np.float32),
                  "rewards": ((), np.float32), "costs": ((), np.float32), "terminated": ((), np.bool_),
                  "dones": ((), np.bool_), "next_obs": ((self.obs_dim,), np.float32)}
        shapes.update({k: (s, np.float32) for k, s in self.extra_shapes.items()})
        return shapes

    def _allocate(self, num_envs: int) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self.num_envs = num_envs
        self._data = {k: torch.zeros((num_envs, self.capacity, *shape), dtype=_TORCH[dtype], device=self.device)
                      for k, (shape, dtype) in self._shapes().items()}

    @property
    def fields(self) -> tuple[str, ...]:
        return (*_CORE, *self.extra_shapes)

    def __len__(self) -> int:
        """Stored transitions over all envs."""
        return self.size * (self.num_envs or 0)

    def _slots(self, ages: np.ndarray) -> np.ndarray:
        oldest = (self.pos - self.size) % self.capacity
        return (oldest + ages) % self.capacity

    # ------------------------------------------------------------------ writing
    def append(self, rollout: Rollout) -> None:
        """Append a rollout's (T, N, …) steps to the N env rings (the oldest are overwritten)."""
        T, N = rollout.rewards.shape
        if self.num_envs is None:
            self._allocate(N)
        if N != self.num_envs:
            raise ValueError(f"rollout has {N} envs, the replay holds {self.num_envs}")
        missing = [k for k in self.extra_shapes if k not in rollout.extras]
        if missing:
            raise ValueError(f"rollout.extras lacks {missing} (explore() must return them)")
        keep = min(T, self.capacity)  # a rollout longer than the ring keeps its newest steps
        slots = torch.from_numpy((self.pos + np.arange(keep)) % self.capacity).to(self.device)
        shapes = self._shapes()
        for name in self.fields:
            src = rollout.extras[name] if name in self.extra_shapes else getattr(rollout, name)
            shape, dtype = shapes[name]
            # cast in numpy (float64 rewards → float32 as the numpy rings did), then one copy to the device
            src = np.ascontiguousarray(np.swapaxes(np.asarray(src)[T - keep:], 0, 1), dtype=dtype)
            self._data[name][:, slots] = torch.from_numpy(src.reshape(N, keep, *shape)).to(self.device)
        self.pos = (self.pos + keep) % self.capacity
        self.size = min(self.size + keep, self.capacity)

    def cut_episodes(self) -> None:
        """Mark every env's newest transition as an episode end (``dones`` true, ``terminated``
        unchanged: the episode was interrupted, not finished). After a resume the trainer resets
        the envs, so the next transition stored starts a new episode; without the mark, λ-traces
        and TD(λ) targets would run from the interrupted episode into the new one."""
        if self.size == 0 or self.num_envs is None:
            return
        self._data["dones"][:, (self.pos - 1) % self.capacity] = True

    # ------------------------------------------------------------------ reading
    def _gather(self, ages: np.ndarray) -> dict[str, torch.Tensor]:
        """Fields at per-env ``ages`` (N, L) → tensors (N, L, …)."""
        slots = torch.from_numpy(self._slots(ages)).to(self.device)
        rows = torch.arange(self.num_envs, device=self.device)[:, None]
        return {k: v[rows, slots] for k, v in self._data.items()}

    def segment(self, start: int, length: int) -> dict[str, torch.Tensor]:
        """Ages ``start … start + length − 1`` of every env, shaped (num_envs, length, …)."""
        if not (0 <= start and length >= 1 and start + length <= self.size):
            raise ValueError(f"segment [{start}, {start + length}) outside the {self.size} stored ages")
        ages = np.broadcast_to(np.arange(start, start + length), (self.num_envs, length))
        return self._gather(ages)

    def latest_and_window(self, n_latest: int, window: int, generator: torch.Generator | None = None
                          ) -> list[dict[str, torch.Tensor]]:
        """Segment batches as the SDAC/OffTRC reference draws them: ``[latest]`` or ``[latest, window]``.

        * latest — every env's newest ``min(size, n_latest)`` transitions;
        * window — per env one contiguous run of ``min(size, n_latest + window) − n_latest``
          older transitions with its start drawn uniformly (independently per env) from the
          ages that keep the run clear of the latest ones; left out while there are none.

        Each is a dict of tensors shaped (num_envs, length, …). Episode boundaries inside a
        segment are marked by ``dones``; the target computations cut their traces there.
        """
        if self.size == 0:
            raise RuntimeError("cannot draw segments from an empty replay")
        n_latest = min(self.size, int(n_latest))
        batches = [self.segment(self.size - n_latest, n_latest)]
        length = min(self.size, n_latest + int(window)) - n_latest
        if length > 0:
            # The run [start, start + length) must end before the latest block: start ≤ size − n_latest − length.
            high = self.size - n_latest - length + 1
            starts = torch.randint(0, high, (self.num_envs,), generator=generator).numpy()
            batches.append(self._gather(starts[:, None] + np.arange(length)[None, :]))
        return batches

    def sample_transitions(self, batch_size: int, generator: torch.Generator | None = None
                           ) -> dict[str, torch.Tensor]:
        """``batch_size`` transitions drawn uniformly (with replacement) over all stored ones;
        tensors shaped (batch_size, …)."""
        if self.size == 0:
            raise RuntimeError("cannot sample from an empty replay")
        flat = torch.randint(0, self.num_envs * self.size, (int(batch_size),), generator=generator).numpy()
        env = torch.from_numpy(flat // self.size).to(self.device)
        slots = torch.from_numpy(self._slots(flat % self.size)).to(self.device)
        return {k: v[env, slots] for k, v in self._data.items()}

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict:
        """The stored transitions in age order (copies) plus the sizes that define the layout."""
        state: dict = {"capacity_per_env": self.capacity, "num_envs": int(self.num_envs or 0),
                       "size": self.size}
        if self.num_envs is not None:
            slots = torch.from_numpy(self._slots(np.arange(self.size))).to(self.device)
            for k, v in self._data.items():
                state[f"data.{k}"] = v[:, slots].cpu()
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict`; raises CorkitError when it does not fit this replay."""
        try:
            capacity, num_envs, size = int(state["capacity_per_env"]), int(state["num_envs"]), int(state["size"])
        except (KeyError, TypeError, ValueError):
            raise CorkitError("replay checkpoint is unreadable (no capacity/num_envs/size); "
                              "start a new run or use a checkpoint of this corkit version") from None
        if capacity != self.capacity:
            raise CorkitError(f"replay checkpoint holds {capacity} transitions per env, the config asks for "
                              f"{self.capacity}; resume with the run's own config.toml")
        if self.num_envs is not None and num_envs not in (0, self.num_envs):
            raise CorkitError(f"replay checkpoint has {num_envs} envs, this run has {self.num_envs}")
        if num_envs == 0:
            self.size = self.pos = 0
            return
        if not 0 <= size <= capacity:
            raise CorkitError(f"replay checkpoint size {size} is outside [0, {capacity}]")
        expected = {k: (num_envs, size, *shape) for k, (shape, _) in self._shapes().items()}
        for k, shape in expected.items():
            got = state.get(f"data.{k}")
            if got is None or tuple(got.shape) != shape:
                found = "missing" if got is None else f"shaped {tuple(got.shape)}"
                raise CorkitError(f"replay checkpoint field '{k}' is {found}, the config needs {shape} "
                                  f"(obs_dim {self.obs_dim}, act_dim {self.act_dim}); resume with the run's "
                                  f"own config")
        if self.num_envs is None:
            self._allocate(num_envs)
        for k, (_, dtype) in self._shapes().items():
            self._data[k][:, :size] = state[f"data.{k}"].to(device=self.device, dtype=_TORCH[dtype])
        self.size, self.pos = size, size % capacity
