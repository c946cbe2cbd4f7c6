"""Safe-RL algorithms: one readable file each over shared, tested pieces.

``get(name)`` returns the algorithm class (with its ``Config`` dataclass); classes load
lazily so that listing names stays cheap. Contract (DESIGN.md): ``Algo(obs_dim, act_dim,
config)``, ``act(obs, deterministic=False)``, ``update(rollout) -> dict`` and
``state_dict()/load_state_dict()``; the trainer owns collection, CoR shaping and logging.
"""

from __future__ import annotations

import importlib

from corkit.errors import UnknownIdError

_ALGORITHMS = {
    "trpo": "corkit.algos.trpo:TRPO",
    "trc": "corkit.algos.trc:TRC",
    "cpo": "corkit.algos.cpo:CPO",
    "ppo-lag": "corkit.algos.ppo_lag:PPOLag",
    "sdac": "corkit.algos.sdac:SDAC",
    "offtrc": "corkit.algos.offtrc:OffTRC",
    "sac-lag": "corkit.algos.sac_lag:SACLag",
    "bc-sac": "corkit.algos.bc_sac:BCSAC",
    "wcsac": "corkit.algos.wcsac:WCSAC",
}

# Envs stepped together by default (``corkit train --num-envs``): one batched policy call serves
# them all, so at 4 the rollout runs at 0.8–0.9 of the bare vector env's rate on point-goal1,
# against 0.4–0.5 at 1 env (docs/scale.md). The off-policy family follows its reference (SDAC's
# and OffTRC's runs collect with 5 envs): its replay is split per env and its batches draw per
# env, so the env count is part of the algorithm's recipe there.
DEFAULT_NUM_ENVS = 4
OFF_POLICY_NUM_ENVS = 5
OFF_POLICY = ("bc-sac", "offtrc", "sac-lag", "sdac", "wcsac")


def default_num_envs(name: str) -> int:
    """Envs a run of algorithm ``name`` steps together unless told otherwise."""
    return OFF_POLICY_NUM_ENVS if name in OFF_POLICY else DEFAULT_NUM_ENVS


def names() -> list[str]:
    return sorted(_ALGORITHMS)


def get(name: str) -> type:
    try:
        target = _ALGORITHMS[name]
    except KeyError:
        raise UnknownIdError(f"unknown algorithm '{name}'; known algorithms: {', '.join(names())}") from None
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)
