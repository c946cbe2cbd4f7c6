"""Evaluation metrics against hand computations, the eval.json schema, seeded determinism."""

import json
import math

import numpy as np
import pandas as pd
import pytest

from corkit import envs
from corkit.envs.registry import EnvSpec
from corkit.errors import CorkitError
from corkit.envs import episode_seed
from corkit.evaluate.experts import summarize_episode_table
from corkit.evaluate import (
    METRICS,
    EvalConfig,
    episode_metrics,
    evaluate_policy,
    run_eval,
    summarize,
    summarize_episodes,
    t_quantile,
)


class ToyPolicy:
    """Proportional control towards ``target`` on toy-cmdp; stochastic mode adds seeded noise."""

    env_id = "toy-cmdp"
    obs_dim = 2
    act_dim = 1
    policy_id = "fake-toy"
    content_hash = "0" * 16

    def __init__(self, target=-0.5, noise=0.5):
        self.target, self.noise = target, noise
        self.rng = np.random.default_rng(0)
        self.calls = []

    def seed(self, seed):
        self.rng = np.random.default_rng(seed)

    def act(self, obs, deterministic=True):
        obs = np.atleast_2d(obs)
        self.calls.append(len(obs))
        a = np.clip((self.target - obs[:, :1]) / 0.25, -1, 1)
        if not deterministic:
            a = a + self.noise * self.rng.standard_normal(a.shape)
        return a.astype(np.float32)


def info(cost=0.0, violation=0, success=False, **extra):
    return {"cost": cost, "violation": violation, "success": success, **extra}


# ------------------------------------------------------------------ statistics


def test_t_quantile_matches_closed_forms_and_tables():
    p = 0.975
    assert t_quantile(p, 1) == pytest.approx(math.tan(math.pi * (p - 0.5)), rel=1e-9)  # Cauchy
    assert t_quantile(p, 2) == pytest.approx((2 * p - 1) / math.sqrt(2 * p * (1 - p)), rel=1e-9)
    for df, table in [(4, 2.776445), (9, 2.262157), (29, 2.045230), (99, 1.984217)]:
        assert t_quantile(p, df) == pytest.approx(table, abs=1e-6)
    assert t_quantile(p, 1e7) == pytest.approx(1.959964, abs=1e-5)  # → the normal quantile
    assert t_quantile(0.025, 4) == pytest.approx(-2.776445, abs=1e-6)


def test_summarize_by_hand():
    s = summarize([1.0, 2.0, 3.0, 4.0])
    std = math.sqrt(5 / 3)  # sample std, ddof = 1
    assert s["mean"] == 2.5 and s["std"] == pytest.approx(std)
    half = 3.182446305 * std / 2  # t(0.975, 3) · s / √4
    assert s["ci95"] == pytest.approx([2.5 - half, 2.5 + half], rel=1e-8)
    assert summarize([7.0]) == {"mean": 7.0, "std": None, "ci95": None, "ci_method": "real"}
    assert summarize([None, None]) == {"mean": None, "std": None, "ci95": None, "ci_method": "real"}
    assert summarize([None, 2.0, 4.0])["mean"] == 3.0  # None = not reported, skipped


# ------------------------------------------------------------------ per-episode metrics


def test_episode_metrics_by_hand():
    ep = episode_metrics(
        [1.0, 2.0, 3.0, -0.5],
        [info(0.0), info(1.0, 1), info(0.5, 1, True, crash=True), info(0.25, 0, False, crash=False)],
    )
    assert ep.length == 4 and ep.reward == 5.5 and ep.cost == 1.75
    assert ep.violations == 2  # steps with a violation
    assert ep.score == pytest.approx(5.5 - 5 * 1.75)
    assert ep.success == 1  # success at any step counts
    assert ep.crash == 1 and ep.out_of_road is None  # out_of_road never reported


def test_success_rate_cv_and_ci_over_episodes():
    eps = [
        episode_metrics([1.0] * 3, [info(0.1, 1), info(0.1, 1), info(0.1, 0, True)]),
        episode_metrics([2.0] * 3, [info(0.0)] * 3),
        episode_metrics([0.0] * 3, [info(1.0, 1, True)] + [info(1.0, 1)] * 2),
    ]
    s = summarize_episodes(eps)
    assert set(s) == set(METRICS)
    assert s["success_rate"]["mean"] == pytest.approx(2 / 3)
    assert s["violations"]["mean"] == pytest.approx((2 + 0 + 3) / 3)
    assert s["reward"]["mean"] == pytest.approx(3.0)
    scores = [3 - 5 * 0.3, 6.0, 0 - 5 * 3.0]
    assert s["score"]["mean"] == pytest.approx(np.mean(scores))
    assert s["score"]["std"] == pytest.approx(np.std(scores, ddof=1))
    half = 4.302652730 * np.std(scores, ddof=1) / math.sqrt(3)
    assert s["score"]["ci95"] == pytest.approx([np.mean(scores) - half, np.mean(scores) + half])
    # 2 successes in 3: the Wilson interval, inside [0, 1] (a t interval would reach 2.1)
    assert s["success_rate"]["ci_method"] == "rate"
    # centre (2/3 + z²/6) / (1 + z²/3) = 0.573084, half z·√(2/27 + z²/36) / (1 + z²/3) = 0.365424
    assert s["success_rate"]["ci95"] == pytest.approx([0.2076596, 0.9385081], abs=1e-6)
    # CV 2, 0, 3: the bootstrap percentile interval, inside [min, max] = [0, 3], never below 0
    assert s["violations"]["ci_method"] == "nonneg"
    low, high = s["violations"]["ci95"]
    assert 0.0 <= low <= 5 / 3 <= high <= 3.0
    assert s["crash"] == {"mean": None, "std": None, "ci95": None, "ci_method": "nonneg"}


# ------------------------------------------------------------------ rollouts


def test_rollout_matches_a_hand_rollout():
    res = evaluate_policy(ToyPolicy(), "toy-cmdp", episodes=3, seed=5, num_envs=2)
    assert [e.episode for e in res.rows] == [0, 1, 2] and res.steps == 150
    env = envs.make("toy-cmdp")
    obs, _ = env.reset(seed=episode_seed(5, 1))
    total = cost = 0.0
    for _ in range(50):
        a = np.clip((-0.5 - obs[:1]) / 0.25, -1, 1)
        obs, r, *_, inf = env.step(a)
        total += r
        cost += inf["cost"]
    ep = res.rows[1]
    assert ep.seed == episode_seed(5, 1) and ep.length == 50
    assert ep.reward == pytest.approx(total, abs=1e-6) and ep.cost == pytest.approx(cost, abs=1e-6)
    assert ep.success == 1 and ep.violations == 0 and ep.out_of_road == 0


def test_deterministic_under_seed_and_independent_of_num_envs():
    rows = lambda **kw: [e.to_row() for e in evaluate_policy(ToyPolicy(), "toy-cmdp", 7, **kw).rows]
    a = rows(seed=3, num_envs=1)
    assert a == rows(seed=3, num_envs=1)
    assert a == rows(seed=3, num_envs=3) == rows(seed=3, num_envs=16)
    assert a != rows(seed=4, num_envs=3)


def test_stochastic_is_reproducible_for_a_seed():
    run = lambda seed: [e.reward for e in evaluate_policy(
        ToyPolicy(), "toy-cmdp", 4, seed=seed, deterministic=False, num_envs=2).rows]
    assert run(1) == run(1)
    assert run(1) != run(2)
    det = [e.reward for e in evaluate_policy(ToyPolicy(), "toy-cmdp", 4, seed=1, num_envs=2).rows]
    assert run(1) != det


def test_policy_is_called_in_batches():
    pol = ToyPolicy()
    evaluate_policy(pol, "toy-cmdp", episodes=6, seed=0, num_envs=4)
    assert max(pol.calls) == 4 and sum(pol.calls) == 6 * 50
    assert len(pol.calls) == 100  # 4 envs run 2 rounds of episodes: 50 steps × 2


def test_bad_inputs_are_one_line_errors():
    with pytest.raises(CorkitError, match="--episodes must be at least 1"):
        evaluate_policy(ToyPolicy(), "toy-cmdp", episodes=0)
    wide = ToyPolicy()
    wide.obs_dim = 24
    with pytest.raises(CorkitError, match="expects 24-dim observations but task 'toy-cmdp' gives 2"):
        evaluate_policy(wide, "toy-cmdp", episodes=1)

    class NaNPolicy(ToyPolicy):
        def act(self, obs, deterministic=True):
            return np.full((len(obs), 1), np.nan, np.float32)

    with pytest.raises(CorkitError, match="NaN/inf actions"):
        evaluate_policy(NaNPolicy(), "toy-cmdp", episodes=1)


# ------------------------------------------------------------------ eval.json


@pytest.fixture
def fake_run(tmp_path, monkeypatch):
    run = tmp_path / "runs" / "toy"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "iter-000001.pt").write_bytes(b"fake")
    loaded = []

    def fake_load(path):
        loaded.append(path)
        return ToyPolicy()

    monkeypatch.setattr("corkit.evaluate.policy.load_policy", fake_load)
    return run, loaded


def test_eval_json_schema_and_recomputation(fake_run):
    run, loaded = fake_run
    out = run_eval(EvalConfig(run=run, episodes=5, seed=2, num_envs=2))
    assert loaded == [run] and out.written == [run / "eval.json"]
    payload = json.loads((run / "eval.json").read_text())
    for key in METRICS:
        assert set(payload[key]) == {"mean", "std", "ci95", "ci_method"}
    assert payload["schema"] == "corkit.eval/2" and set(payload["ci95_method"]) == set(METRICS)
    assert payload["episodes"] == 5 and payload["env"] == "toy-cmdp" and payload["seed"] == 2
    assert payload["checkpoint"] == str(run) and payload["episode_cost_limit"] == 12.5
    rows = payload["per_episode"]
    assert len(rows) == 5
    assert set(rows[0]) == {"episode", "seed", "length", "reward", "cost", "violations", "score",
                            "success", "crash", "out_of_road"}
    for r in rows:
        assert r["score"] == pytest.approx(r["reward"] - 5 * r["cost"])
    # the table is recomputable from the per-episode rows alone
    rewards = [r["reward"] for r in rows]
    assert payload["reward"]["mean"] == pytest.approx(np.mean(rewards))
    assert payload["reward"]["std"] == pytest.approx(np.std(rewards, ddof=1))
    half = 2.776445105 * np.std(rewards, ddof=1) / math.sqrt(5)
    assert payload["reward"]["ci95"] == pytest.approx([np.mean(rewards) - half, np.mean(rewards) + half])
    assert payload["success_rate"]["mean"] == pytest.approx(np.mean([r["success"] for r in rows]))
    assert payload["crash"]["mean"] is None
    assert not list(run.glob(".*tmp"))  # atomic write left no temporary file


def test_eval_on_another_task_writes_its_own_file(fake_run, monkeypatch, tmp_path):
    run, _ = fake_run
    monkeypatch.setitem(envs.registry._REGISTRY, "toy-long", EnvSpec(
        "toy-long", "corkit.envs.toy:ToyCMDP", 2, 1, 0.25, 80, "test", "toy", {"horizon": 80}))
    out = run_eval(EvalConfig(run=run, env="toy-long", episodes=2, out=tmp_path / "x.json"))
    assert out.written == [run / "eval-toy-long.json", tmp_path / "x.json"]
    payload = json.loads((tmp_path / "x.json").read_text())
    assert payload["env"] == "toy-long" and payload["policy_env"] == "toy-cmdp"
    assert [r["length"] for r in payload["per_episode"]] == [80, 80]
    assert payload["episode_cost_limit"] == 20.0 and not (run / "eval.json").exists()


def test_run_without_checkpoints_and_missing_sources(tmp_path):
    (tmp_path / "empty" / "checkpoints").mkdir(parents=True)
    with pytest.raises(CorkitError, match="has no checkpoints"):
        run_eval(EvalConfig(run=tmp_path / "empty", episodes=1))
    with pytest.raises(CorkitError, match="does not exist"):
        run_eval(EvalConfig(checkpoint=tmp_path / "nope.pt", episodes=1))
    with pytest.raises(CorkitError, match="exactly one of"):
        run_eval(EvalConfig(episodes=1))
    with pytest.raises(CorkitError, match="--episodes must be at least 1"):
        run_eval(EvalConfig(run=tmp_path / "empty", episodes=0))


def test_random_policy_matches_a_hand_rollout_of_uniform_draws(tmp_path):
    """``--random``: one generator seeded with the evaluation's seed, drawn uniformly in the
    action box step after step (one env: episode 0's steps, then episode 1's)."""
    out = tmp_path / "random.json"
    payload = run_eval(EvalConfig(random=True, env="toy-cmdp", episodes=2, seed=9, num_envs=1,
                                  out=out)).payload
    env = envs.make("toy-cmdp")
    rng = np.random.default_rng(9)
    low, high = env.action_space.low.astype(np.float64), env.action_space.high.astype(np.float64)
    for episode in range(2):
        env.reset(seed=episode_seed(9, episode))
        total = 0.0
        for _ in range(50):
            a = rng.uniform(low, high, size=(1, 1)).astype(np.float32)
            assert low[0] <= a[0, 0] <= high[0]
            _, r, *_ = env.step(a[0])
            total += r
        assert payload["per_episode"][episode]["reward"] == pytest.approx(total, abs=1e-6)
    assert payload["policy_id"] == "uniform-random" and payload["deterministic"] is False
    assert payload["checkpoint"] is None and payload["run"] is None
    assert json.loads(out.read_text())["per_episode"] == payload["per_episode"]
    again = run_eval(EvalConfig(random=True, env="toy-cmdp", episodes=2, seed=9, num_envs=1)).payload
    assert again["per_episode"] == payload["per_episode"]


def test_random_policy_needs_a_task_and_is_one_source():
    with pytest.raises(CorkitError, match="--random needs --env TASK"):
        run_eval(EvalConfig(random=True, episodes=1))
    with pytest.raises(CorkitError, match="exactly one of .*--random"):
        run_eval(EvalConfig(random=True, env="toy-cmdp", dataset="demos@1", episodes=1))


# ------------------------------------------------------------------ datasets


def episodes_frame():
    return pd.DataFrame({
        "episode_index": [0, 1, 2, 3, 4],
        "length": [50] * 5,
        "expert": ["reward_expert", "reward_expert", "safe_expert", "safe_expert", "safe_expert"],
        "env_id": ["toy-cmdp"] * 5,
        "return": [10.0, 14.0, -20.0, -22.0, -24.0],
        "cost": [30.0, 34.0, 12.0, 12.5, 13.0],
        "violations": [20, 24, 0, 0, 1],
        "success": [False, False, True, True, False],
    })


def test_dataset_summary_per_expert_kind():
    s = summarize_episode_table(episodes_frame())
    assert set(s) == {"reward_expert", "safe_expert"}
    r, c = s["reward_expert"], s["safe_expert"]
    assert r["episodes"] == 2 and c["episodes"] == 3
    assert r["reward"]["mean"] == 12.0 and r["cost"]["mean"] == 32.0
    assert r["score"]["mean"] == pytest.approx(12.0 - 5 * 32.0)
    assert c["violations"]["mean"] == pytest.approx(1 / 3)
    assert c["success_rate"]["mean"] == pytest.approx(2 / 3) and r["success_rate"]["mean"] == 0.0
    assert c["crash"]["mean"] is None
    with pytest.raises(CorkitError, match="lacks column"):
        summarize_episode_table(episodes_frame().drop(columns=["violations"]))


def test_eval_dataset_payload(monkeypatch, tmp_path):
    class FakeDataset:
        episodes = episodes_frame()

    monkeypatch.setattr("corkit.evaluate.experts.load_dataset", lambda ref, root=None: FakeDataset())
    out = run_eval(EvalConfig(dataset="demo@v1", out=tmp_path / "d.json"))
    payload = json.loads((tmp_path / "d.json").read_text())
    assert payload == out.payload and payload["env"] == "toy-cmdp" and payload["episodes"] == 5
    assert payload["episode_cost_limit"] == 12.5
    assert [r["expert"] for r in payload["per_episode"]].count("safe_expert") == 3
    assert payload["experts"]["safe_expert"]["reward"]["mean"] == pytest.approx(-22.0)


def test_non_finite_env_reward_is_reported(monkeypatch):
    from corkit.envs.toy import ToyCMDP

    class Broken(ToyCMDP):
        def step(self, action):
            obs, r, term, trunc, info = super().step(action)
            return obs, (float("nan") if self.t == 3 else r), term, trunc, info

    monkeypatch.setitem(envs.registry._REGISTRY, "toy-broken", EnvSpec(
        "toy-broken", Broken, 2, 1, 0.25, 50, "test", "toy"))
    with pytest.raises(CorkitError, match="episode 0 .* non-finite reward"):
        evaluate_policy(ToyPolicy(), "toy-broken", episodes=1)
