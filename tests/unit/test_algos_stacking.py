"""Stacked MLPs and their Adam against the members run one by one; SAC-Lag and WCSAC with
stacked critics against their one-by-one path."""

import math

import pytest
import torch

from corkit import algos
from corkit.algos.nets import mlp
from corkit.algos.stacking import MLPStack, StackedAdam, stackable
from corkit.training.config import TrainConfig, algo_config, _with_legacy_defaults
from test_algos_sac_common import ToyCollector, all_params

pytestmark = pytest.mark.usefixtures("torch_one_thread")


def members(k=3, seed=0, hidden=(8, 8), out=2):
    torch.manual_seed(seed)
    return [mlp(5, hidden, out) for _ in range(k)]


def test_a_stack_evaluates_each_member_and_closes_without_changing_a_bit():
    nets = members()
    before = [[p.clone() for p in n.parameters()] for n in nets]
    stack = MLPStack(nets)
    stack.open()
    x, xs = torch.randn(7, 5), torch.randn(3, 7, 5)
    torch.testing.assert_close(stack(x), torch.stack([n(x) for n in nets]), rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(stack(xs), torch.stack([n(xi) for n, xi in zip(nets, xs)]), rtol=1e-6, atol=1e-7)
    stack.close()
    assert all(torch.equal(a, b) for n, ps in zip(nets, before) for a, b in zip(n.parameters(), ps))
    assert not stackable([mlp(5, (8, 8), 2), mlp(5, (8, 4), 2)]) and not stackable([])


def one_by_one(nets, opts, groups, x, ys, clip):
    """The reference: each optimizer's own loss (½·MSE summed over its members), clipping, step."""
    for opt, idx in zip(opts, groups):
        loss = sum(0.5 * ((nets[i](x) - ys[i]) ** 2).mean() for i in idx)
        opt.zero_grad()
        loss.backward()
        if clip > 0:
            torch.nn.utils.clip_grad_norm_([p for i in idx for p in nets[i].parameters()], clip)
        opt.step()


@pytest.mark.parametrize("clip", [0.0, 0.05])
def test_stacked_adam_steps_are_each_groups_own_adam_steps(clip):
    x = torch.randn(64, 5)
    ys = [torch.randn(64, 2) * (i + 1) for i in range(3)]
    groups = [[0, 1], [2]]  # a twin critic and a single one, as SAC-Lag's q and cost_q

    def make():
        nets = members(seed=1)
        opts = [torch.optim.Adam([p for i in idx for p in nets[i].parameters()], lr=1e-2, foreach=True)
                for idx in groups]
        return nets, opts

    ref_nets, ref_opts = make()
    nets, opts = make()
    one_by_one(ref_nets, ref_opts, groups, x, ys, clip)  # Adam states exist before the stack opens
    one_by_one(nets, opts, groups, x, ys, clip)
    assert StackedAdam.compatible(nets, list(zip(opts, groups)))
    for block in range(2):
        stack = MLPStack(nets)
        stack.open()
        adam = StackedAdam(stack, list(zip(opts, groups)), clip)
        for _ in range(5):
            out = stack(x)
            adam.step(sum(0.5 * ((out[i] - ys[i]) ** 2).mean() for i in range(3)))
            one_by_one(ref_nets, ref_opts, groups, x, ys, clip)
        adam.close()
        stack.close()
    for a, b in zip(nets, ref_nets):
        for p, q in zip(a.parameters(), b.parameters()):
            torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-6)
    for opt, ref in zip(opts, ref_opts):
        for p, q in zip(opt.param_groups[0]["params"], ref.param_groups[0]["params"]):
            s, r = opt.state[p], ref.state[q]
            assert float(s["step"]) == float(r["step"]) == 11.0
            torch.testing.assert_close(s["exp_avg"], r["exp_avg"], rtol=1e-4, atol=1e-7)
            torch.testing.assert_close(s["exp_avg_sq"], r["exp_avg_sq"], rtol=1e-4, atol=1e-9)


def test_adams_of_other_settings_or_step_counts_are_not_stacked():
    nets = members()
    a = torch.optim.Adam([p for n in nets[:2] for p in n.parameters()], lr=1e-3)
    b = torch.optim.Adam(nets[2].parameters(), lr=3e-4)
    assert not StackedAdam.compatible(nets, [(a, [0, 1]), (b, [2])])
    b = torch.optim.Adam(nets[2].parameters(), lr=1e-3)
    assert StackedAdam.compatible(nets, [(a, [0, 1]), (b, [2])])
    nets[2](torch.randn(3, 5)).sum().backward()
    b.step()  # one step ahead of the twin
    assert not StackedAdam.compatible(nets, [(a, [0, 1]), (b, [2])])


# ----------------------------------------------------------------------------- the SAC family
TINY = dict(n_steps=100, hidden_sizes=(16, 16), batch_size=32, warmup_steps=100, replay_size=2000,
            updates_per_step=0.5, cost_limit=0.25, max_grad_norm=1.0)


def trained(name, stack, updates=6, **over):
    torch.manual_seed(0)
    cls = algos.get(name)
    cfg = {**TINY, **over, "stack_critics": stack}
    if name == "wcsac":
        cfg["num_quantiles"] = 4
    algo = cls(2, 1, cls.Config(**cfg))
    col = ToyCollector(2, 0)
    stats = [algo.update(col.rollout(algo, 50)) for _ in range(updates)]
    return algo, stats


@pytest.mark.parametrize("name, over", [("sac-lag", {}), ("sac-lag", {"cost_critics": 2}), ("wcsac", {})])
def test_stacked_critics_take_the_one_by_one_steps(name, over):
    """≈ 250 gradient steps: the same weights, Adam states and statistics up to rounding, and
    the checkpoint of the same layout."""
    fast, fast_stats = trained(name, True, **over)
    slow, slow_stats = trained(name, False, **over)
    assert fast.core.joint == (["q", "cost_q"] if name == "sac-lag" else ["q"])
    pf, ps = all_params(fast), all_params(slow)
    assert pf.keys() == ps.keys()
    for k in pf:
        torch.testing.assert_close(pf[k], ps[k], rtol=1e-4, atol=1e-5, msg=k)
    for a, b in zip(fast_stats[1:], slow_stats[1:]):
        for k in ("value_loss", "cost_value_loss", "actor_loss", "entropy"):
            assert a[k] == pytest.approx(b[k], rel=1e-3, abs=1e-5), k
    sf, ss = fast.state_dict()["sac"], slow.state_dict()["sac"]
    assert {k: {n: t.shape for n, t in v.items()} for k, v in sf["nets"].items()} == \
        {k: {n: t.shape for n, t in v.items()} for k, v in ss["nets"].items()}
    for k in sf["optimizers"]:
        of, os_ = sf["optimizers"][k], ss["optimizers"][k]
        assert of["state"].keys() == os_["state"].keys()
        for i in of["state"]:
            assert {n: tuple(t.shape) for n, t in of["state"][i].items()} == \
                {n: tuple(t.shape) for n, t in os_["state"][i].items()}
            assert float(of["state"][i]["step"]) == float(os_["state"][i]["step"])


def test_a_stacked_block_writes_back_when_a_step_fails():
    algo, _ = trained("sac-lag", True, updates=3)
    core = algo.core
    b = core.sample()
    before = all_params(algo)
    with pytest.raises(RuntimeError, match="boom"):
        with core.critic_block():
            y, _, nv = core.reward_target(b)
            core.fit_critics(b["obs"], b["actions"], {"q": y, "cost_q": nv["cost_q"].max(0).values})
            raise RuntimeError("boom")
    after = all_params(algo)
    assert core._stack is None
    assert not torch.equal(before["q.nets.0.0.weight"], after["q.nets.0.0.weight"])  # the step landed
    assert torch.equal(before["policy.net.0.weight"], after["policy.net.0.weight"])
    assert all(math.isfinite(float(v.abs().sum())) for v in after.values())


def test_runs_written_before_stacked_critics_resume_without_them(tmp_path):
    for name in ("sac-lag", "bc-sac", "wcsac"):
        assert _with_legacy_defaults(name, {})["stack_critics"] is False
        assert algos.get(name).Config().stack_critics is True
        cfg = TrainConfig(algo=name, env_id="toy-cmdp", steps=100, out=str(tmp_path),
                          algo_overrides=_with_legacy_defaults(name, {}))
        assert algo_config(cfg, 0.25).stack_critics is False


# ----------------------------------------------------------------------------- the trust-region family
TR_TINY = dict(n_steps=100, batch_size=300, replay_size=1000, warmup_steps=200, hidden_sizes=(16, 16),
               value_epochs=3, cost_limit=0.25)


def tr_trained(name, stack, updates=6):
    from test_algos_sdac import ToyCollector as SegmentCollector

    torch.manual_seed(0)
    cls = algos.get(name)
    cfg = {**TR_TINY, "stack_critics": stack}
    if name == "sdac":
        cfg.update(n_quantiles=5, n_target_quantiles=10)
    algo = cls(2, 1, cls.Config(**cfg))
    col = SegmentCollector(num_envs=3, seed=1)
    return algo, [algo.update(col.collect(algo, 50)) for _ in range(updates)]


@pytest.mark.parametrize("name", ["sdac", "offtrc"])
def test_stacked_fits_of_the_trust_region_family_take_the_one_by_one_steps(name, monkeypatch):
    calls = []
    from corkit.algos import squashed

    fit_stacked = squashed.SquashedCore.fit_stacked
    monkeypatch.setattr(squashed.SquashedCore, "fit_stacked",
                        lambda self, x, critics: _record(calls, fit_stacked, self, x, critics))
    fast, fast_stats = tr_trained(name, True)
    assert calls and all(calls)  # every update took the stacked path
    slow, slow_stats = tr_trained(name, False)
    pf, ps = all_params(fast), all_params(slow)
    for k in pf:
        torch.testing.assert_close(pf[k], ps[k], rtol=1e-4, atol=1e-5, msg=k)
    for a, b in zip(fast_stats[1:], slow_stats[1:]):
        for k in ("value_loss", "cost_value_loss", "kl", "objective"):
            assert a[k] == pytest.approx(b[k], rel=1e-3, abs=1e-6), k
    assert fast.state_dict()["optimizers"].keys() == slow.state_dict()["optimizers"].keys()


def _record(calls, fit_stacked, self, x, critics):
    out = fit_stacked(self, x, critics)
    calls.append(out is not None)
    return out


def test_a_nan_in_a_stacked_critic_names_that_critic():
    from corkit.errors import CorkitError
    from test_algos_sdac import ToyCollector as SegmentCollector

    torch.manual_seed(0)
    cls = algos.get("sdac")
    algo = cls(2, 1, cls.Config(**{**TR_TINY, "warmup_steps": 0, "n_quantiles": 5, "n_target_quantiles": 10}))
    with torch.no_grad():
        algo.cost_critic.critics[1][0].weight[0, 0] = math.nan
    with pytest.raises(CorkitError, match="NaN/inf in the cost_critic loss"):
        algo.update(SegmentCollector().collect(algo, 50))


def test_the_stacking_defaults_follow_the_measurement():
    # SDAC's four quantile MLPs fit faster stacked; OffTRC's three whole-batch critics slower
    # (offtrc.py's comment at the default has the numbers)
    assert algos.get("sdac").Config().stack_critics is True
    assert algos.get("offtrc").Config().stack_critics is False
