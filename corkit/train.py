"""Public training API (the implementation lives in :mod:`corkit.training`).

    from corkit.train import TrainConfig, train, resume, load_policy
    run_dir = train(TrainConfig(algo="ppo-lag", env_id="point-goal1", steps=1_000_000, out="runs/x"))
    policy = load_policy(run_dir)            # newest checkpoint
    policy.act(obs, deterministic=True)
"""

from corkit.training import CorConfig, LoadedPolicy, TrainConfig, load_policy, resume, train

__all__ = ["CorConfig", "LoadedPolicy", "TrainConfig", "load_policy", "resume", "train"]
