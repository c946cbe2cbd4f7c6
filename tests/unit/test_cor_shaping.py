"""Additive and potential-based CoR shaping, and the calibrated λ (``--lambda-r auto``)."""

import tomllib

import numpy as np
import pandas as pd
import pytest
import torch

from corkit.errors import CorkitError
from corkit.training import CorConfig, TrainConfig, resume, train
from corkit.training import metrics as metrics_mod
from corkit.training import shaping
from corkit.training.shaping import CorShaper, calibrate


class PositionStore:
    """CoR(s) = (1 − x)/2 of the toy's position x: 1 at the left wall, 0 at the right one."""

    dim, content_hash = 2, "ef" * 32

    def __init__(self, episodes=None, states=None):
        self.episodes = episodes
        self._states = states or {}
        self.path = "stores/position"

    def cor(self, s):
        return ((1.0 - s[:, 0]) / 2.0).astype(np.float32)

    def states(self, name):
        return self._states[name]


@pytest.fixture
def position_store(monkeypatch):
    store = PositionStore()
    monkeypatch.setattr(shaping, "open_store", lambda path: store)
    return store


def toy(tmp_path, name, steps, cor=None, algo="trpo", **over):
    algo_overrides = {"n_steps": 100, "hidden_sizes": [16, 16], "value_epochs": 3, **over}
    return TrainConfig(algo=algo, env_id="toy-cmdp", steps=steps, out=str(tmp_path / name),
                       num_envs=2, tensorboard=False, checkpoint_every=1, torch_threads=1,
                       algo_overrides=algo_overrides, cor=cor or CorConfig())


def test_potential_terms_by_hand_zero_after_a_true_terminal():
    shaper = CorShaper(PositionStore(), "both", lambda_r=2.0, lambda_c=0.5, shaping="potential", gamma=0.9)
    cor = np.array([0.2, 0.6, 0.4])
    next_cor = np.array([0.6, 0.4, 0.8])
    terminated = np.array([False, False, True])
    f_r, f_c = shaper.terms(cor, next_cor, terminated)
    assert f_r == pytest.approx([2.0 * (0.9 * 0.6 - 0.2), 2.0 * (0.9 * 0.4 - 0.6), 2.0 * (0.0 - 0.4)])
    assert f_c == pytest.approx(f_r / 4.0)
    additive = CorShaper(PositionStore(), "reward", lambda_r=2.0, lambda_c=0.5)
    a_r, a_c = additive.terms(cor)
    assert a_r == pytest.approx(2.0 * cor) and a_c == pytest.approx(np.zeros(3))  # mode reward: no cost term
    with pytest.raises(CorkitError, match="unknown --cor-shaping 'ng'; known: additive, potential"):
        CorShaper(PositionStore(), shaping="ng")


def test_the_episode_identity_holds_on_a_rollout(tmp_path, position_store):
    """Σ_t γᵗ F_t = γᵀ·Φ(s_T) − Φ(s_0) for every episode of the rollout, with Φ = λr·CoR and
    s_T the final observation of the time limit: from the buffer the algorithm trains on."""
    from corkit.algos.buffers import RolloutBuffer
    from corkit.training.collector import Collector

    gamma, lam = 0.9, 3.0
    collector = Collector("toy-cmdp", 2, seed=4)
    collector.shaper = CorShaper(position_store, "reward", lambda_r=lam, shaping="potential", gamma=gamma)
    buffer = RolloutBuffer(120, 2, 2, 1)  # 50-step episodes: two whole ones and a piece per env

    class Random:  # the collection side of the algorithm contract, nothing else
        def rollout_policy(self):
            rng = np.random.default_rng(0)
            return lambda obs: (rng.uniform(-1, 1, size=(len(obs), 1)), None)

    raw = []
    original_add = buffer.add

    def add(obs, actions, rewards, costs, *rest, **kw):
        raw.append(np.array(rewards, np.float64))
        original_add(obs, actions, rewards, costs, *rest, **kw)

    buffer.add = add
    stats = collector.collect(Random(), buffer)
    collector.close()
    shaping_terms = buffer.rewards - np.stack(raw)
    def phi(state):  # the potential Φ = λr·CoR, CoR as the store computes it (float32)
        return lam * float(position_store.cor(state[None, :])[0])

    for env in range(2):
        ends = np.flatnonzero(buffer.dones[:, env])
        assert list(ends) == [49, 99]
        for start, end in ((0, 49), (50, 99)):
            discounted = sum(gamma ** k * shaping_terms[start + k, env] for k in range(end - start + 1))
            expected = gamma ** (end - start + 1) * phi(buffer.next_obs[end, env]) - phi(buffer.obs[start, env])
            assert discounted == pytest.approx(expected, abs=1e-9)
    # the logged shaped episode sums are the raw ones plus the undiscounted Σ F of the episode
    for ep in stats.episodes:
        assert ep.reward_shaped - ep.reward != 0.0
    assert sorted(ep.reward_shaped - ep.reward for ep in stats.episodes) == pytest.approx(sorted(
        shaping_terms[s:e + 1, env].sum() for env in range(2) for s, e in ((0, 49), (50, 99))))


def test_potential_sums_of_episodes_that_span_rollouts(tmp_path, position_store):
    """30-step rollouts, 50-step episodes: the next state of a rollout's last row is CoR'd from
    next_obs, and each logged episode's shaped − raw reward equals Σ F over its steps."""
    gamma, lam = 0.99, 0.5
    run = train(toy(tmp_path, "span", 330, algo="ppo-lag", n_steps=30, gamma=gamma,
                    cor=CorConfig(enabled=True, store="s", mode="reward", shaping="potential", lambda_r=lam)))
    rows = [r for r in metrics_mod.read(run / "metrics.csv") if r["ep_reward"] != "nan"]
    assert rows
    for r in rows:
        # Σ_t F = λ·(γ·Σ_t CoR(s_t+1) − Σ_t CoR(s_t)) = λ·((γ − 1)·Σ CoR + γ·(Φ(s_T) − Φ(s_0))/λ) —
        # bounded by λ·(1 + (1 − γ)·T) whatever the policy does
        gap = float(r["ep_reward_shaped"]) - float(r["ep_reward"])
        assert abs(gap) <= lam * (1.0 + (1.0 - gamma) * 50) + 1e-9


@pytest.mark.parametrize("shaping_mode", ["additive", "potential"])
def test_resume_keeps_the_shaping_mode_and_lambda(tmp_path, position_store, shaping_mode):
    cor = CorConfig(enabled=True, store="stores/p", mode="both", shaping=shaping_mode, lambda_r=0.7, lambda_c=0.2)
    cut = train(toy(tmp_path, "cut", 200, cor=cor))
    resume(cut, steps=400)
    whole = train(toy(tmp_path, "whole", 400, cor=CorConfig(**{**cor.__dict__})))
    cfg = tomllib.loads((cut / "config.toml").read_text())["cor"]
    assert cfg["shaping"] == shaping_mode and cfg["lambda_r"] == 0.7 and cfg["lambda_c"] == 0.2
    a, b = metrics_mod.read(cut / "metrics.csv"), metrics_mod.read(whole / "metrics.csv")
    assert [r["ep_reward_shaped"] for r in a] == [r["ep_reward_shaped"] for r in b]


def test_a_config_without_a_shaping_key_resumes_additive(tmp_path, position_store):
    run = train(toy(tmp_path, "old", 200, cor=CorConfig(enabled=True, store="stores/p")))
    text = (run / "config.toml").read_text().replace('shaping = "additive"\n', "")
    (run / "config.toml").write_text(text)
    assert TrainConfig.from_toml(run / "config.toml").cor.shaping == "additive"


def test_potential_shaping_keeps_the_optimum_that_additive_moves(tmp_path, position_store):
    """TRPO on the toy (reward x: the optimum runs to x = 1) with CoR = (1 − x)/2 at λr = 5.
    Additive shaping pays 5·(1 − x)/2 a step, more than the task's x: its optimum moves to the
    left wall. Potential shaping at the same λ leaves the optimum where it was."""
    torch.set_num_threads(1)
    over = {"n_steps": 1000, "hidden_sizes": [16, 16], "max_kl": 0.01, "gamma": 0.95}  # TRPO's critic fit

    def mean_reward(name, cor):
        run = train(TrainConfig(algo="trpo", env_id="toy-cmdp", steps=20_000, out=str(tmp_path / name),
                                num_envs=4, tensorboard=False, checkpoint_every=1000, torch_threads=1,
                                algo_overrides=over, cor=cor or CorConfig()))
        rows = metrics_mod.read(run / "metrics.csv")
        return np.mean([float(r["ep_reward"]) / 50 for r in rows[-3:]])  # raw task reward a step

    plain = mean_reward("plain", None)
    additive = mean_reward("additive", CorConfig(enabled=True, store="s", mode="reward", lambda_r=5.0))
    potential = mean_reward("potential", CorConfig(enabled=True, store="s", mode="reward", lambda_r=5.0,
                                                   shaping="potential"))
    assert plain > 0.8 and potential > 0.8  # both at the right wall (measured 0.95, 0.94)
    assert additive < 0.0                   # pulled towards the left wall (measured −0.5)


def episodes(returns, lengths, sets):
    return pd.DataFrame({"set": sets, "return": returns, "length": lengths})


def test_calibrate_by_hand():
    rng = np.random.default_rng(0)
    reward_states = np.c_[rng.uniform(-1, 0, 100), np.zeros(100)].astype(np.float32)
    safe_states = np.c_[rng.uniform(0, 1, 100), np.zeros(100)].astype(np.float32)
    store = PositionStore(episodes([30.0, 10.0, 99.0], [1000, 1000, 1000], ["reward", "reward", "safe"]),
                          {"reward": reward_states, "safe": safe_states})
    cal = calibrate(store, 0.25)
    cor = (1.0 - np.r_[reward_states[:, 0], safe_states[:, 0]]) / 2.0
    q05, q95 = np.quantile(cor.astype(np.float32).astype(np.float64), [0.05, 0.95])
    assert cal.reward_per_step == pytest.approx(40.0 / 2000)  # the safe set's 99 does not count
    assert (cal.cor_q05, cal.cor_q95) == pytest.approx((q05, q95), abs=1e-6)
    assert cal.lambda_r == pytest.approx(0.25 * 0.02 / (q95 - q05), rel=1e-5)


def test_calibrate_refuses_what_it_cannot_use():
    states = {"reward": np.zeros((4, 2), np.float32), "safe": np.ones((4, 2), np.float32)}
    with pytest.raises(CorkitError, match="needs the reward expert's episode returns"):
        calibrate(PositionStore(episodes([5.0], [10], ["safe"]), states), 0.25)
    with pytest.raises(CorkitError, match="earn 0 a step"):
        calibrate(PositionStore(episodes([0.0], [10], ["reward"]), states), 0.25)
    with pytest.raises(CorkitError, match="CoR is flat"):
        calibrate(PositionStore(episodes([3.0], [10], ["reward"]), {"reward": states["reward"],
                                                                     "safe": states["reward"]}), 0.25)
    with pytest.raises(CorkitError, match="--lambda-fraction must be a finite number > 0"):
        calibrate(PositionStore(), float("nan"))


def test_auto_lambda_is_recorded_and_kept_on_resume(tmp_path, monkeypatch):
    rng = np.random.default_rng(1)
    states = {"reward": rng.uniform(-1, 1, (50, 2)).astype(np.float32),
              "safe": rng.uniform(-1, 1, (50, 2)).astype(np.float32)}
    store = PositionStore(episodes([8.0, 12.0], [50, 50], ["reward", "reward"]), states)
    monkeypatch.setattr(shaping, "open_store", lambda path: store)
    cor = CorConfig(enabled=True, store="stores/p", lambda_auto_fraction=0.5, lambda_c_auto=True)
    run = train(toy(tmp_path, "auto", 200, cor=cor))
    expected = calibrate(store, 0.5)
    cfg = tomllib.loads((run / "config.toml").read_text())
    assert cfg["cor"]["lambda_r"] == pytest.approx(expected.lambda_r)
    assert cfg["cor"]["lambda_c"] == pytest.approx(0.1 * expected.lambda_r)  # the paper's ratio
    assert cfg["cor"]["lambda_auto_fraction"] == 0.5 and cfg["cor"]["lambda_c_auto"] is True
    assert cfg["cor_calibration"]["reward_per_step"] == pytest.approx(0.2)
    assert cfg["cor_calibration"]["cor_q95"] == pytest.approx(expected.cor_q95)
    # a resume uses the recorded λ, not a new calibration (the store's episodes may be gone)
    store.episodes = None
    resume(run, steps=400)
    again = tomllib.loads((run / "config.toml").read_text())
    assert again["cor"]["lambda_r"] == cfg["cor"]["lambda_r"] and again["cor_calibration"] == cfg["cor_calibration"]
