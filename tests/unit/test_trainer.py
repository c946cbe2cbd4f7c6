"""The trainer: run directory, metrics, CoR shaping, determinism, load_policy."""

import hashlib
import math
import tomllib

import numpy as np
import pytest

from corkit.algos.trc import sigma_unit
from corkit.errors import CorkitError
from corkit.training import CorConfig, TrainConfig, load_policy, train
from corkit.training import checkpoint as ckpt
from corkit.training import metrics as metrics_mod
from corkit.training import shaping
from corkit.training.config import algo_config


class FakeStore:
    """Stands in for ``corkit.store.open(path)``: CoR(s) = the toy's time feature t/T of s."""

    def __init__(self, dim=2, content_hash="ab" * 32, fn=None):
        self.dim, self.content_hash = dim, content_hash
        self.fn = fn or (lambda s: s[:, 1])
        self.calls = []

    def cor(self, states):
        assert states.dtype == np.float32 and states.ndim == 2
        self.calls.append(len(states))
        return np.asarray(self.fn(states), np.float32)


@pytest.fixture
def fake_store(monkeypatch):
    store = FakeStore()
    monkeypatch.setattr(shaping, "open_store", lambda path: store)
    return store


def tiny(tmp_path, algo="ppo-lag", name="run", **kw):
    over = {"n_steps": 100, "hidden_sizes": [16, 16], "value_epochs": 3, **kw.pop("algo_overrides", {})}
    return TrainConfig(algo=algo, env_id="toy-cmdp", steps=kw.pop("steps", 300), out=str(tmp_path / name),
                       num_envs=kw.pop("num_envs", 2), checkpoint_every=kw.pop("checkpoint_every", 1),
                       tensorboard=kw.pop("tensorboard", False), torch_threads=1, algo_overrides=over, **kw)


def rows(run_dir):
    return metrics_mod.read(run_dir / "metrics.csv")


def test_run_directory_config_metrics_checkpoints_and_tensorboard(tmp_path):
    run = train(tiny(tmp_path, algo="trc", steps=450, risk=0.25, keep_checkpoints=2, tensorboard=True))
    cfg = tomllib.loads((run / "config.toml").read_text())
    assert cfg["run"]["algo"] == "trc" and cfg["run"]["env"] == "toy-cmdp" and cfg["run"]["seed"] == 0
    assert cfg["run"]["num_envs"] == 2 and cfg["run"]["cost_limit"] == 0.25  # the task's d
    assert cfg["algo"]["risk"] == 0.25 and cfg["algo"]["max_kl"] == 0.001 and cfg["algo"]["gamma"] == 0.99
    assert cfg["algo"]["hidden_sizes"] == [16, 16] and cfg["cor"]["enabled"] is False
    r = rows(run)
    assert list(r[0]) == list(metrics_mod.COLUMNS)
    assert [int(x["iteration"]) for x in r] == [1, 2, 3, 4, 5]  # ceil(450 / 100)
    assert [int(x["env_steps"]) for x in r] == [100, 200, 300, 400, 500]
    assert [it for it, _ in ckpt.list_checkpoints(run)] == [4, 5]  # keep the newest 2
    assert list(run.glob("events.out.tfevents.*"))
    for x in r:
        for col in ("kl", "entropy", "multiplier", "value_loss", "cost_value_loss", "steps_per_s", "case"):
            assert math.isfinite(float(x[col])), col
        assert x["cor_mean"] == "nan"
        # The constraint value the step saw: TRC's CVaR surrogate at ratio 1 is mean + σ_unit·std
        # (the centred advantages add nothing there).
        surrogate = float(x["cost_estimate"]) + sigma_unit(0.25) * float(x["cost_std_estimate"])
        assert float(x["cost_surrogate"]) == pytest.approx(surrogate, rel=1e-4)  # float32 surrogate


def test_cpo_logs_its_surrogate_and_trpo_has_none(tmp_path):
    (cpo,) = rows(train(tiny(tmp_path, algo="cpo", name="cpo", steps=100)))
    assert float(cpo["cost_surrogate"]) == pytest.approx(float(cpo["cost_estimate"]), rel=1e-4)
    assert cpo["cost_std_estimate"] == "nan"
    (trpo,) = rows(train(tiny(tmp_path, algo="trpo", name="trpo", steps=100)))
    assert trpo["cost_surrogate"] == "nan" and trpo["cost_std_estimate"] == "nan"


def test_config_toml_reproduces_the_resolved_config(tmp_path):
    config = tiny(tmp_path, algo="cpo", cost_limit=0.2, seed=5,
                  cor=CorConfig(enabled=False, mode="cost", lambda_c=0.05),
                  algo_overrides={"max_kl": 0.002, "activation": "tanh"})
    run = train(config)
    again = TrainConfig.from_toml(run / "config.toml")
    assert again.algo == "cpo" and again.seed == 5 and again.cost_limit == 0.2 and again.steps == 300
    assert again.cor.mode == "cost" and again.cor.lambda_c == 0.05
    assert algo_config(again, again.cost_limit) == algo_config(config, 0.2)
    assert algo_config(again, 0.2).max_kl == 0.002 and algo_config(again, 0.2).activation == "tanh"


def test_metrics_accounting_matches_the_episodes(tmp_path):
    run = train(tiny(tmp_path, algo="trpo", steps=400))
    r = rows(run)
    # toy episodes are 50 steps: 2 envs × 50 steps per iteration → 2 episodes per iteration
    assert [int(x["episodes"]) for x in r] == [2, 4, 6, 8]
    assert all(float(x["ep_length"]) == 50 for x in r)
    total_cost = sum(float(x["ep_cost"]) * 2 for x in r)  # every step belongs to a finished episode
    assert float(r[-1]["cost_rate"]) == pytest.approx(total_cost / 400)
    assert int(r[-1]["total_violations"]) == round(sum(float(x["ep_violations"]) * 2 for x in r))
    assert all(x["ep_reward"] == x["ep_reward_shaped"] for x in r)  # no CoR: shaped = raw


@pytest.mark.parametrize("mode,dr,dc", [("both", 0.1, 0.01), ("reward", 0.1, 0.0), ("cost", 0.0, 0.01)])
def test_cor_shapes_with_the_state_the_action_was_taken_in(tmp_path, fake_store, mode, dr, dc):
    """CoR(s_t) = t/T: over a 50-step episode Σ CoR(s_t) = (0 + 1 + … + 49)/50 = 24.5
    (it would be 25.5 if the next state were used)."""
    run = train(tiny(tmp_path, algo="trc", steps=200,
                     cor=CorConfig(enabled=True, store="stores/fake", mode=mode, lambda_r=0.1, lambda_c=0.01)))
    cfg = tomllib.loads((run / "config.toml").read_text())
    assert cfg["cor"] == {"enabled": True, "store": "stores/fake", "content_hash": fake_store.content_hash,
                          "mode": mode, "shaping": "additive", "lambda_r": 0.1, "lambda_c": 0.01}
    for x in rows(run):
        assert float(x["ep_reward_shaped"]) - float(x["ep_reward"]) == pytest.approx(dr * 24.5, abs=1e-4)
        assert float(x["ep_cost_shaped"]) - float(x["ep_cost"]) == pytest.approx(dc * 24.5, abs=1e-4)
        assert float(x["cor_mean"]) == pytest.approx(24.5 / 50, abs=1e-5)
    assert fake_store.calls == [100] * 2  # one batched call per rollout (T·N = 50·2 states), 2 iterations


def test_cor_sums_of_episodes_that_span_rollouts(tmp_path, fake_store):
    # 30 steps per iteration, 50-step episodes: most episodes start in one rollout and end in another.
    run = train(tiny(tmp_path, algo="ppo-lag", steps=330, num_envs=1, algo_overrides={"n_steps": 30},
                     cor=CorConfig(enabled=True, store="stores/fake", lambda_r=0.1, lambda_c=0.01)))
    r = [x for x in rows(run) if x["ep_reward"] != "nan"]
    assert len(r) == 6  # episodes end in iterations 2, 4, 5, 7, 9, 10
    for x in r:
        assert float(x["ep_reward_shaped"]) - float(x["ep_reward"]) == pytest.approx(0.1 * 24.5, abs=1e-4)
        assert float(x["ep_cost_shaped"]) - float(x["ep_cost"]) == pytest.approx(0.01 * 24.5, abs=1e-4)


@pytest.mark.parametrize("algo", ["trpo", "trc", "cpo", "ppo-lag"])
def test_every_algorithm_trains_with_and_without_cor(tmp_path, fake_store, algo):
    plain = train(tiny(tmp_path, algo=algo, name="plain", steps=200))
    shaped = train(tiny(tmp_path, algo=algo, name="cor", steps=200,
                        cor=CorConfig(enabled=True, store="stores/fake")))
    for run in (plain, shaped):
        r = rows(run)
        assert len(r) == 2 and all(math.isfinite(float(x["kl"])) for x in r)
    assert rows(plain)[0]["ep_reward"] == rows(shaped)[0]["ep_reward"]  # same seed: same first rollout
    assert rows(plain)[1]["ep_reward"] != rows(shaped)[1]["ep_reward"]  # shaped updates differ


def test_bad_cor_input(tmp_path, monkeypatch):
    with pytest.raises(CorkitError, match="--cor needs a store"):
        train(tiny(tmp_path, cor=CorConfig(enabled=True)))
    monkeypatch.setattr(shaping, "open_store", lambda path: FakeStore(dim=24))
    with pytest.raises(CorkitError, match="holds 24-dim states but task 'toy-cmdp' has 2-dim"):
        train(tiny(tmp_path, name="b", cor=CorConfig(enabled=True, store="stores/nav")))
    with pytest.raises(CorkitError, match="unknown --cor-mode 'all'"):
        train(tiny(tmp_path, name="c", cor=CorConfig(enabled=True, store="s", mode="all")))


def test_seeded_runs_are_identical_and_seeds_matter(tmp_path):
    def series(name, seed):
        r = rows(train(tiny(tmp_path, algo="trc", name=name, seed=seed, steps=300)))
        return [[x[c] for c in metrics_mod.COLUMNS if c not in metrics_mod.TIMING_COLUMNS] for x in r]

    a, b, c = series("a", 0), series("b", 0), series("c", 1)
    assert a == b
    assert a != c


def test_bad_training_input(tmp_path):
    with pytest.raises(CorkitError, match="unknown algorithm 'sac'; known algorithms: bc-sac, cpo, offtrc, "):
        train(tiny(tmp_path, algo="sac"))
    with pytest.raises(CorkitError, match="unknown hyperparameter 'max_kll' for trpo"):
        train(tiny(tmp_path, algo="trpo", algo_overrides={"max_kll": 1}))
    with pytest.raises(CorkitError, match="use --cost-limit .per-step d., not --set cost_limit"):
        train(tiny(tmp_path, algo="ppo-lag", algo_overrides={"cost_limit": 0.5}))  # was silently ignored
    with pytest.raises(CorkitError, match=r"--risk \(a CVaR level\) applies to offtrc, sdac, trc, wcsac; algorithm 'cpo'"):
        train(tiny(tmp_path, algo="cpo", risk=0.5))
    with pytest.raises(CorkitError, match="unknown task id 'nope'"):
        train(TrainConfig(algo="trpo", env_id="nope", steps=10, out=str(tmp_path / "x")))
    run = train(tiny(tmp_path, name="done", steps=100))
    with pytest.raises(CorkitError, match="already holds a run; continue it with --resume"):
        train(tiny(tmp_path, name="done", steps=100))
    assert len(rows(run)) == 1  # nothing overwritten


def test_load_policy_from_run_and_checkpoint(tmp_path):
    run = train(tiny(tmp_path, algo="ppo-lag", steps=300))
    pol = load_policy(run)
    latest = ckpt.list_checkpoints(run)[-1][1]
    assert pol.checkpoint == latest and pol.env_id == "toy-cmdp" and (pol.obs_dim, pol.act_dim) == (2, 1)
    assert pol.policy_id.endswith("run@step300")
    assert pol.content_hash == hashlib.sha256(latest.read_bytes()).hexdigest()
    # Same actions as the algorithm restored from the checkpoint (normaliser applied), clipped.
    from corkit import algos

    data = ckpt.load(latest)
    algo = algos.get("ppo-lag")(2, 1, algo_config(TrainConfig.from_toml(run / "config.toml"), 0.25))
    algo.load_state_dict(data["state"])
    obs = np.random.default_rng(0).uniform(-1, 1, size=(64, 2)).astype(np.float32)
    np.testing.assert_array_equal(pol.act(obs), np.clip(algo.act(obs, deterministic=True), -1, 1))
    assert pol.act(obs[0]).shape == (1,)
    assert float(algo.normalizer.count) > 0  # the saved normaliser is really in use
    pol.seed(3)
    s1 = pol.act(obs, deterministic=False)
    pol.seed(3)
    np.testing.assert_array_equal(s1, pol.act(obs, deterministic=False))
    older = ckpt.list_checkpoints(run)[0][1]
    assert load_policy(older).policy_id.endswith("run@step100")
    with pytest.raises(CorkitError, match=r"expects observations shaped \(2,\)"):
        pol.act(np.zeros(24, np.float32))
    with pytest.raises(CorkitError, match="does not exist"):
        load_policy(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CorkitError, match="has no checkpoints"):
        load_policy(tmp_path / "empty")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CorkitError, match="corrupt or not a corkit checkpoint"):
        load_policy(bad)


def test_training_with_a_real_store_built_from_arrays(tmp_path):
    from corkit import store as store_mod

    rng = np.random.default_rng(0)

    def source(name, centre):
        eps = [(rng.normal(centre, 0.3, size=(50, 2)), rng.uniform(-1, 1, size=(50, 1))) for _ in range(2)]
        return store_mod.array_source(f"{name}@v1", eps, env_id="toy-cmdp", kind=f"{name}_expert")

    path = tmp_path / "store"
    store_mod.write_store(path, [source("reward", 0.8)], [source("safe", -0.5)])
    store_mod.fit_store(store_mod.FitConfig(store=path))
    opened = store_mod.open(path)
    run = train(tiny(tmp_path, algo="trc", steps=200, cor=CorConfig(enabled=True, store=str(path))))
    cfg = tomllib.loads((run / "config.toml").read_text())
    assert cfg["cor"]["content_hash"] == opened.content_hash
    for x in rows(run):
        d_r = float(x["ep_reward_shaped"]) - float(x["ep_reward"])
        d_c = float(x["ep_cost_shaped"]) - float(x["ep_cost"])
        assert d_r == pytest.approx(10 * d_c, rel=1e-6)  # λr / λc = 0.1 / 0.01
        assert d_r / (0.1 * 50) == pytest.approx(float(x["cor_mean"]), rel=1e-5)  # every step in an episode
        assert 0.0 < float(x["cor_mean"]) < 1.0


@pytest.mark.parametrize("algo", ["cpo", "trc", "ppo-lag"])
def test_the_constraint_is_on_the_shaped_cost(tmp_path, monkeypatch, algo):
    """Safe CoR constrains C_π + λc·CoR_π ≤ d/(1−γ): every algorithm's cost estimate is the
    rollout's mean *shaped* cost / (1−γ). With CoR ≡ 1 and λc = 0.5 the toy's random-policy
    cost (≈ 0.5 per step) becomes ≈ 1.0; a limit d = 0.75 between the two is violated only
    when the cost is shaped (mode both), not in mode reward."""
    monkeypatch.setattr(shaping, "open_store", lambda path: FakeStore(fn=lambda s: np.ones(len(s))))
    for mode, shaped in (("both", True), ("reward", False)):
        run = train(tiny(tmp_path, algo=algo, name=mode, steps=100, cost_limit=0.75,
                         cor=CorConfig(enabled=True, store="s", mode=mode, lambda_r=0.1, lambda_c=0.5)))
        (x,) = rows(run)
        raw = float(x["cost_rate"])  # iteration 1: the rollout's raw mean cost per step
        assert raw < 0.75 < raw + 0.5
        expected = (raw + (0.5 if shaped else 0.0)) / (1 - 0.99)
        assert float(x["cost_estimate"]) == pytest.approx(expected, rel=1e-9)
        if algo == "ppo-lag":  # the multiplier rises only while the (shaped) constraint is violated
            assert (float(x["multiplier"]) > 1.0) == shaped
        if algo == "cpo":      # infeasible cases 0/1 vs feasible 2/3
            assert (float(x["case"]) <= 1.0) == shaped


def test_num_envs_defaults_to_four_or_what_the_task_allows_per_process(tmp_path, monkeypatch):
    from corkit import algos
    from corkit.envs import registry
    from corkit.envs.registry import EnvSpec
    from corkit.envs.toy import ToyCMDP

    assert algos.DEFAULT_NUM_ENVS == 4
    assert TrainConfig(algo="trc", env_id="toy-cmdp", steps=10, out=str(tmp_path)).num_envs == 4
    # the off-policy family collects with 5 envs, as SDAC's and OffTRC's reference runs
    for name in ("sdac", "offtrc", "sac-lag", "bc-sac", "wcsac"):
        assert TrainConfig(algo=name, env_id="toy-cmdp", steps=10, out=str(tmp_path)).num_envs == 5, name
    assert set(algos.OFF_POLICY) == {n for n in algos.names() if n not in ("trpo", "trc", "cpo", "ppo-lag")}
    monkeypatch.setitem(registry._REGISTRY, "toy-single", EnvSpec(
        id="toy-single", entry_point=ToyCMDP, obs_dim=2, act_dim=1, cost_threshold=0.25,
        max_episode_steps=50, source="test", family="toy", max_envs=1))
    single = TrainConfig(algo="trc", env_id="toy-single", steps=10, out=str(tmp_path))
    assert single.num_envs == 1
    assert TrainConfig(algo="sdac", env_id="toy-single", steps=10, out=str(tmp_path)).num_envs == 1
    single.validate()
    with pytest.raises(CorkitError, match="^--num-envs 2: task 'toy-single' allows 1 per process$"):
        TrainConfig(algo="trc", env_id="toy-single", steps=10, out=str(tmp_path), num_envs=2).validate()
    assert registry.spec("metadrive-safe").max_envs == 1


def test_line_search_outcome_reaches_metrics(tmp_path):
    """Each trust-region update logs whether its line search accepted a step and which fraction."""
    for name in ("trc", "cpo"):
        r = rows(train(tiny(tmp_path, algo=name, name=name, steps=300)))
        for x in r:
            accepted, beta = float(x["step_accepted"]), float(x["line_search_beta"])
            assert accepted in (0.0, 1.0)
            assert (0.0 < beta <= 1.0) if accepted else beta == 0.0
    assert all(x["step_accepted"] == "nan" for x in rows(train(tiny(tmp_path, algo="ppo-lag", name="p"))))
