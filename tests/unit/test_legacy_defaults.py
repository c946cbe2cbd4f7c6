"""Runs written before a setting existed resume with what they ran with, whatever today's default."""

import shutil
from pathlib import Path

from corkit.training.config import TrainConfig, algo_config, legacy_defaults

RESULTS = Path(__file__).resolve().parents[2] / "results" / "claim-table" / "runs"


def test_a_claim_table_run_resumes_with_the_settings_it_predates(tmp_path):
    """The committed PPO-Lag and TRC base runs predate issue 26's options; a resume of either
    carries them as explicit overrides from LEGACY_DEFAULTS, so a later change of the algorithm's
    default leaves the resumed run as it ran."""
    for name, expected in (("ppo-lag-base-s0", {"normalizer_start": "second_iteration", "std_head": "parameter",
                                                "kl_stop_factor": 1.0, "advantage_norm": "reward_scale"}),
                           ("trc-base-s1", {"normalizer_start": "second_iteration", "std_head": "parameter",
                                            "value_sample": 250, "stack_critics": True})):  # recorded: kept
        shutil.copy(RESULTS / name / "config.toml", tmp_path / "config.toml")
        text = (tmp_path / "config.toml").read_text()
        assert not any(f"\n{key} =" in text for key in ("normalizer_start", "std_head", "kl_stop_factor"))
        config = TrainConfig.from_toml(tmp_path / "config.toml")
        assert {key: config.algo_overrides[key] for key in expected} == expected
        resolved = algo_config(config, 0.025)
        assert {key: getattr(resolved, key) for key in expected} == expected
    assert "kl_stop_factor" not in legacy_defaults("trc") and legacy_defaults("nope") == {}
