"""The trainer: vector-env collection, Safe CoR shaping, logging, checkpoints and resume.

Modules: :mod:`config` (TrainConfig, config.toml), :mod:`collector` (vector envs, episode
seeding), :mod:`shaping` (CoR), :mod:`checkpoint`, :mod:`metrics`, :mod:`loop` (``train``,
``resume``), :mod:`policy` (``load_policy``).
"""

from corkit.training.config import CorConfig, TrainConfig
from corkit.training.loop import resume, train
from corkit.training.policy import LoadedPolicy, load_policy

__all__ = ["CorConfig", "LoadedPolicy", "TrainConfig", "load_policy", "resume", "train"]
