"""SegmentReplay: per-env contiguous rings; windows stay inside one env and clear of the seam."""


import numpy as np
import pytest
import torch

from corkit.algos.buffers import Rollout
from corkit.algos.replay import SegmentReplay
from corkit.errors import CorkitError
from algo_helpers import through_file


def stamped_rollout(T, N, start, obs_dim=3, act_dim=2, done_every=0):
    """A rollout whose every field encodes (env, global step) so a read can be traced back.

    obs[..., 0] = step, obs[..., 1] = env; next_obs = obs + 0.5 in column 0."""
    steps = np.arange(start, start + T, dtype=np.float32)[:, None] * np.ones((1, N), np.float32)
    envs = np.ones((T, 1), np.float32) * np.arange(N, dtype=np.float32)[None, :]
    obs = np.zeros((T, N, obs_dim), np.float32)
    obs[..., 0], obs[..., 1] = steps, envs
    next_obs = obs.copy()
    next_obs[..., 0] += 0.5
    dones = np.zeros((T, N), bool)
    if done_every:
        dones = (steps.astype(int) + 1) % done_every == 0
    return Rollout(obs=obs, actions=np.tanh(obs[..., :act_dim]), rewards=steps.astype(np.float64),
                   costs=envs.astype(np.float64), terminated=np.zeros((T, N), bool), dones=dones,
                   next_obs=next_obs,
                   extras={"u": obs[..., :act_dim] * 2, "logp": -steps})


def fill(replay, total_per_env, T, N, **kw):
    for start in range(0, total_per_env, T):
        replay.append(stamped_rollout(T, N, start, **kw))


def test_append_keeps_per_env_time_order_and_overwrites_the_oldest():
    r = SegmentReplay(capacity_per_env=10, num_envs=3, obs_dim=3, act_dim=2)
    fill(r, 24, 4, 3)  # 24 steps per env into rings of 10: ages 0..9 are steps 14..23
    assert len(r) == 30 and r.size == 10
    seg = r.segment(0, 10)
    np.testing.assert_array_equal(seg["obs"][..., 0].numpy(), np.tile(np.arange(14, 24), (3, 1)))
    np.testing.assert_array_equal(seg["obs"][..., 1].numpy(), np.repeat(np.arange(3), 10).reshape(3, 10))
    np.testing.assert_array_equal(seg["rewards"].numpy(), seg["obs"][..., 0].numpy())
    np.testing.assert_array_equal(seg["logp"].numpy(), -seg["obs"][..., 0].numpy())
    assert seg["u"].shape == (3, 10, 2) and seg["dones"].dtype == torch.bool


def test_lazy_num_envs_and_rollouts_longer_than_the_ring():
    r = SegmentReplay(5, None, 3, 2)
    assert len(r) == 0
    r.append(stamped_rollout(8, 2, 0))
    assert r.num_envs == 2 and r.size == 5
    np.testing.assert_array_equal(r.segment(0, 5)["obs"][0, :, 0].numpy(), np.arange(3, 8))
    with pytest.raises(ValueError, match="3 envs, the replay holds 2"):
        r.append(stamped_rollout(2, 3, 8))
    bad = stamped_rollout(2, 2, 8)
    del bad.extras["logp"]
    with pytest.raises(ValueError, match="logp"):
        r.append(bad)


@pytest.mark.parametrize("total", [37, 100, 173])  # partly filled, exactly full, wrapped
def test_windows_never_cross_an_env_or_the_write_point(total):
    r = SegmentReplay(capacity_per_env=50, num_envs=4, obs_dim=3, act_dim=2)
    fill(r, total - total % 7 if total > 50 else total, 7 if total > 50 else total, 4)
    newest = int(r.segment(r.size - 1, 1)["obs"][0, 0, 0])
    oldest = newest - r.size + 1
    gen = torch.Generator().manual_seed(0)
    starts = set()
    for _ in range(200):
        batches = r.latest_and_window(n_latest=6, window=20, generator=gen)
        latest = batches[0]["obs"]
        assert latest.shape[:2] == (4, min(6, r.size))
        np.testing.assert_array_equal(latest[..., 0].numpy(), np.tile(np.arange(newest - latest.shape[1] + 1,
                                                                                newest + 1), (4, 1)))
        if len(batches) == 1:
            assert r.size <= 6
            continue
        win = batches[1]["obs"].numpy()
        assert win.shape[1] == min(r.size, 26) - 6
        steps = win[..., 0]
        # contiguous in time, inside one env, older than the latest block, never before the oldest
        assert np.all(np.diff(steps, axis=1) == 1)
        assert np.all(win[..., 1] == np.arange(4)[:, None])
        assert np.all(steps[:, -1] < newest - 6 + 1) and np.all(steps[:, 0] >= oldest)
        starts.update(steps[:, 0].tolist())
    if r.size > 26:
        assert len(starts) > 1  # the window start is random, drawn per env


def test_segments_carry_episode_boundaries_as_dones():
    r = SegmentReplay(30, 2, 3, 2)
    fill(r, 30, 10, 2, done_every=7)
    seg = r.segment(0, 30)
    steps = seg["obs"][..., 0].numpy().astype(int)
    np.testing.assert_array_equal(seg["dones"].numpy(), (steps + 1) % 7 == 0)
    np.testing.assert_array_equal(seg["next_obs"][..., 0].numpy(), steps + 0.5)


def test_sample_transitions_is_uniform_over_all_stored_transitions():
    r = SegmentReplay(20, 3, 3, 2)
    fill(r, 35, 5, 3)  # wrapped: steps 15..34 per env
    batch = r.sample_transitions(30_000, torch.Generator().manual_seed(1))
    assert set(batch) >= {"obs", "actions", "rewards", "costs", "terminated", "dones", "next_obs", "u", "logp"}
    steps, envs = batch["obs"][:, 0].numpy(), batch["obs"][:, 1].numpy()
    assert steps.min() == 15 and steps.max() == 34
    counts = np.bincount((envs * 20 + steps - 15).astype(int), minlength=60)
    assert counts.min() > 0.8 * 500 and counts.max() < 1.2 * 500  # 30,000 draws over 60 transitions
    np.testing.assert_array_equal(batch["rewards"].numpy(), steps)
    np.testing.assert_array_equal(batch["next_obs"][:, 0].numpy(), steps + 0.5)


def test_state_dict_round_trip_is_exact_and_loads_with_weights_only():
    r = SegmentReplay(16, 2, 3, 2)
    fill(r, 27, 9, 2, done_every=5)
    state = through_file(r.state_dict())
    q = SegmentReplay(16, None, 3, 2)
    q.load_state_dict(state)
    assert len(q) == len(r) and q.size == r.size
    for a, b in zip(r.latest_and_window(4, 6, torch.Generator().manual_seed(3)),
                    q.latest_and_window(4, 6, torch.Generator().manual_seed(3))):
        assert all(torch.equal(a[k], b[k]) for k in a)
    sa, sb = (x.sample_transitions(64, torch.Generator().manual_seed(4)) for x in (r, q))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    # both continue identically
    nxt = stamped_rollout(9, 2, 27, done_every=5)
    r.append(nxt)
    q.append(nxt)
    assert all(torch.equal(r.segment(0, 16)[k], q.segment(0, 16)[k]) for k in r.fields)


def test_load_state_dict_rejects_a_replay_of_another_shape():
    r = SegmentReplay(16, 2, 3, 2)
    fill(r, 10, 5, 2)
    state = r.state_dict()
    with pytest.raises(CorkitError, match="per env"):
        SegmentReplay(8, None, 3, 2).load_state_dict(state)
    with pytest.raises(CorkitError, match="obs_dim 4"):
        SegmentReplay(16, None, 4, 2).load_state_dict(state)
    with pytest.raises(CorkitError, match="2 envs, this run has 3"):
        SegmentReplay(16, 3, 3, 2).load_state_dict(state)
    with pytest.raises(CorkitError, match="'mean'"):
        SegmentReplay(16, None, 3, 2, extras={"u": (-1,), "logp": (), "mean": (-1,)}).load_state_dict(state)
    with pytest.raises(CorkitError, match="unreadable"):
        SegmentReplay(16, None, 3, 2).load_state_dict({})
    empty = SegmentReplay(16, None, 3, 2)
    empty.load_state_dict(SegmentReplay(16, None, 3, 2).state_dict())
    assert len(empty) == 0
