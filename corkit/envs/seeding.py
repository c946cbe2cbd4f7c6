"""Per-episode seeds: one derivation for training, evaluation and collection."""

from __future__ import annotations

import numpy as np


def episode_seed(*keys: int) -> int:
    """A reset seed from integer keys, e.g. ``(seed, env_index, episode)`` in training or
    ``(seed, episode)`` in evaluation; independent streams for different keys."""
    return int(np.random.SeedSequence([int(k) for k in keys]).generate_state(1)[0])
