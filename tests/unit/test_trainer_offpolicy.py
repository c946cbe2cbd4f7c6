"""The off-policy algorithms on the shared trainer: explore() extras, warm-up, replay in the
checkpoint (exact resume, also after kill -9), evaluation of a tanh-Gaussian policy, the
log-likelihood term from a dataset, and their bad input."""

import numpy as np
import pytest
import torch

from corkit.datasets.collect import CollectConfig, collect
from corkit.errors import CorkitError
from corkit.evaluate import evaluate_policy
from corkit.training import TrainConfig, load_policy, resume, train
from corkit.training import checkpoint as ckpt
from tests.unit.test_trainer import rows
from tests.unit.test_trainer_resume import Interrupt, interrupt_after, kill_training, series

# Tiny nets, one update per toy episode per env (2 envs × 50 steps), warm-up of 2 iterations.
SIZES = {
    "sdac": {"n_steps": 100, "hidden_sizes": [16, 16], "warmup_steps": 200, "batch_size": 200,
             "replay_size": 1000, "value_epochs": 2},
    "offtrc": {"n_steps": 100, "hidden_sizes": [16, 16], "warmup_steps": 200, "batch_size": 200,
               "replay_size": 1000, "value_epochs": 2},
}


def offpolicy(tmp_path, algo="sdac", name="run", steps=600, **kw):
    return TrainConfig(algo=algo, env_id="toy-cmdp", steps=steps, out=str(tmp_path / name), num_envs=2,
                       checkpoint_every=kw.pop("checkpoint_every", 1), tensorboard=False, torch_threads=1,
                       algo_overrides={**SIZES[algo], **kw.pop("algo_overrides", {})}, **kw)




@pytest.mark.parametrize("algo", ["sdac", "offtrc"])
def test_warmup_then_updates_and_a_usable_policy(tmp_path, algo):
    run = train(offpolicy(tmp_path, algo=algo, steps=500))
    r = rows(run)
    assert [int(x["iteration"]) for x in r] == [1, 2, 3, 4, 5]
    # warm-up iterations store the rollout only: no KL; afterwards a trust-region step each time
    assert all(x["kl"] == "nan" for x in r[:1])
    assert all(0.0 <= float(x["kl"]) <= 0.0015 + 1e-9 for x in r[2:])
    policy = load_policy(run)
    assert policy.kind == "algorithm" and policy.algo == algo
    res = evaluate_policy(policy, "toy-cmdp", episodes=2, seed=0, deterministic=True, num_envs=2)
    a = policy.act(np.zeros(2, np.float32))
    assert a.shape == (1,) and -1.0 <= float(a[0]) <= 1.0
    assert len(res.rows) == 2 and all(r.length == 50 for r in res.rows)


def test_seeded_runs_are_identical_and_seeds_differ(tmp_path):
    a = train(offpolicy(tmp_path, name="a", steps=400))
    b = train(offpolicy(tmp_path, name="b", steps=400))
    c = train(offpolicy(tmp_path, name="c", steps=400, seed=1))
    assert series(a) == series(b)
    assert series(a) != series(c)


def test_resume_restores_the_replay_and_continues_exactly(tmp_path):
    reference = train(offpolicy(tmp_path, name="ref", steps=600, checkpoint_every=2))
    cut = offpolicy(tmp_path, name="cut", steps=600, checkpoint_every=2)
    with pytest.raises(Interrupt):
        train(cut, callback=interrupt_after(5))  # checkpoint at 4, after the warm-up
    state = torch.load(ckpt.list_checkpoints(tmp_path / "cut")[-1][1], weights_only=True)
    assert "replay" in str(list(state["state"].keys())) or any("replay" in k for k in state["state"])
    resume(tmp_path / "cut")
    assert [int(x["iteration"]) for x in rows(tmp_path / "cut")] == [1, 2, 3, 4, 5, 6]
    assert series(tmp_path / "cut") == series(reference)


def test_kill_minus_nine_then_resume_continues_the_series(tmp_path):
    run = tmp_path / "killed"
    sets = [f"{k}={v}".replace(" ", "") for k, v in SIZES["sdac"].items()]
    kill_training(run, ["--algo", "sdac", "--env", "toy-cmdp", "--num-envs", "2"]
                  + [x for s in sets for x in ("--set", s)], checkpoints=3, timeout=120)
    last = ckpt.list_checkpoints(run)[-1][0]
    target = (last + 2) * 100
    resume(run, steps=target)
    ref = train(offpolicy(tmp_path, name="ref", steps=target))
    assert [int(x["iteration"]) for x in rows(run)] == list(range(1, last + 3))
    assert series(run) == series(ref)


def _toy_dataset(root, name="toy", env_id="toy-cmdp", controller="cautious"):
    return collect(CollectConfig(expert="safe", env_id=env_id, episodes=2, dataset=name, root=root,
                                 controller=controller))


def test_bc_dataset_feeds_the_log_likelihood_term(tmp_path):
    ds = _toy_dataset(tmp_path / "ds")
    plain = train(offpolicy(tmp_path, name="plain", steps=400))
    with_bc = offpolicy(tmp_path, name="bc", steps=400)
    with_bc.bc.dataset, with_bc.bc.root, with_bc.bc.weight = ds.ref, str(tmp_path / "ds"), 1.0
    run = train(with_bc)
    assert series(run) != series(plain)  # the imitation term moved the policy
    assert f'dataset = "{ds.ref}"' in (run / "config.toml").read_text()
    resume(run, steps=500)  # the dataset is re-attached on resume
    assert len(rows(run)) == 5


def test_bc_dataset_bad_input(tmp_path):
    _toy_dataset(tmp_path / "ds", name="pg", env_id="point-goal1", controller="greedy")
    cfg = offpolicy(tmp_path, name="x")
    cfg.bc.dataset, cfg.bc.root = "pg", str(tmp_path / "ds")
    with pytest.raises(CorkitError, match="recorded on 'point-goal1', not 'toy-cmdp'"):
        train(cfg)
    assert not (tmp_path / "x").exists()  # refused before the run directory exists
    cfg.bc.dataset = "nope"
    with pytest.raises(CorkitError, match="unknown dataset 'nope'"):
        train(cfg)
    trc = TrainConfig(algo="trc", env_id="toy-cmdp", steps=100, out=str(tmp_path / "t"))
    trc.bc.dataset = "pg"
    with pytest.raises(CorkitError, match="--bc-dataset applies to .*sdac; algorithm 'trc'"):
        train(trc)


def test_risk_outside_the_unit_interval_is_refused(tmp_path):
    for risk in (0.0, 1.5):
        with pytest.raises(CorkitError, match=r"--risk .* must lie in \(0, 1\]"):
            train(offpolicy(tmp_path, name=f"r{risk}", risk=risk))


@pytest.mark.parametrize("algo", ["sdac", "offtrc"])
def test_resume_mid_episode_cuts_the_replay_at_the_seam(tmp_path, algo):
    """A checkpoint in the middle of an episode (30 steps per env per iteration, 50-step toy
    episodes): --resume resets the envs, so the replay's last stored transition before the
    resume must end its episode (dones, not terminated), and the next one starts a new episode."""
    over = {"n_steps": 60, "batch_size": 60, "replay_size": 1000, "warmup_steps": 60}
    cut = offpolicy(tmp_path, algo=algo, name="cut", steps=240, checkpoint_every=2, algo_overrides=over)
    with pytest.raises(Interrupt):
        train(cut, callback=interrupt_after(3))  # checkpoint at iteration 2: 60 steps per env
    resume(tmp_path / "cut")
    state = torch.load(ckpt.list_checkpoints(tmp_path / "cut")[-1][1], weights_only=True)["state"]
    replay = state["replay"]
    dones, terminated, obs = (replay[f"data.{k}"].numpy() for k in ("dones", "terminated", "obs"))  # age order
    for env in range(2):
        assert bool(dones[env, 59]) and not bool(terminated[env, 59])    # the seam: cut, not a terminal
        assert obs[env, 60, 1] == 0.0                                     # t/T = 0: a new episode
        assert not dones[env, 50:59].any()                                # the interrupted episode ran on
        assert bool(dones[env, 49])                                       # the first episode's own end
