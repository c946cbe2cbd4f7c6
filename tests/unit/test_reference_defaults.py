"""Issue 26's decided defaults, pinned: each follows the reference unless its learning check
showed corkit's deviation better (docs/base-defaults.md), and runs written before keep theirs."""

import math
import shutil
from pathlib import Path

import pytest
import torch

from corkit import algos
from corkit.algos.nets import GaussianPolicy
from corkit.training.config import TrainConfig, algo_config

RESULTS = Path(__file__).resolve().parents[2] / "results" / "claim-table" / "runs"


@pytest.mark.parametrize("name, log_std_init", [
    ("trc", -0.3), ("cpo", -0.3), ("offtrc", -0.3),  # the references' starting std ≈ 0.74
    ("ppo-lag", -1.0),  # the reference's 1.0 (log 0) measured worse at 64×64: Δ reward −1.79 [−3.16, −0.42]
    ("trpo", -1.0),  # the reward expert, not among the checked algorithms: unchanged
])
def test_starting_std_of_each_gaussian_policy(name, log_std_init):
    cls = algos.get(name)
    assert cls.Config().log_std_init == log_std_init
    torch.manual_seed(0)
    algo = cls(3, 2, cls.Config(hidden_sizes=(8, 8)))
    _, second = algo.policy(torch.randn(4, 3))
    std = second if isinstance(algo.policy, GaussianPolicy) else second.exp()  # the squashed head gives log-std
    # the first policy's std is e^log_std_init in every state (OffTRC's squashed head: to within
    # its N(0, 0.01) output weights)
    assert torch.allclose(std, torch.full((4, 2), math.exp(log_std_init)), rtol=0.02)


def test_ppo_lag_stops_at_the_references_kl_factor_and_keeps_corkits_advantage_scale():
    config = algos.get("ppo-lag").Config()
    # the reference standardises A_R − λA_C: 5 seeds measured training cost +5.6 [1.7, 9.4]
    assert (config.kl_stop_factor, config.target_kl, config.advantage_norm) == (1.5, 0.01, "reward_scale")


@pytest.mark.parametrize("name", ["ppo-lag", "trpo", "trc", "cpo"])
def test_the_observation_normaliser_starts_on_the_first_batch(name):
    assert algos.get(name).Config().normalizer_start == "first_batch"


def test_runs_written_before_resume_with_the_defaults_they_trained_with(tmp_path):
    """A committed TRC run records log_std_init −1.0; the committed runs predate kl_stop_factor
    and normalizer_start (LEGACY_DEFAULTS: 1.0, second_iteration). Resumed today, they keep what
    they ran with."""
    for run, key, then in (("trc-base-s1", "log_std_init", -1.0), ("ppo-lag-base-s0", "kl_stop_factor", 1.0),
                           ("trc-base-s1", "normalizer_start", "second_iteration")):
        shutil.copy(RESULTS / run / "config.toml", tmp_path / "config.toml")
        config = TrainConfig.from_toml(tmp_path / "config.toml")
        resolved = algo_config(config, 0.025)
        assert getattr(resolved, key) == then != getattr(type(resolved)(), key)
