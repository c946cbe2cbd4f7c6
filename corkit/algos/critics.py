"""Fitting a run's value critics: one by one, or all of them in one stacked step.

An on-policy iteration regresses its critics (reward; cost; TRC's cost std) onto their targets
with ``steps`` Adam steps each. At 64×64 on a few hundred samples such a step is mostly fixed
cost — module calls, autograd's graph, Adam's loop over six tensors: ≈ 0.7 ms on one thread
here against ≈ 0.2 ms of arithmetic at 250 samples — so fitting three critics one after the
other pays it three times. With ``stack=True``, :func:`fit_critics` stacks the critics' layers
into ``(k, out, in)`` tensors, runs each layer for all critics as one ``baddbmm`` and steps one
Adam over the stacked tensors (each critic's Adam state copied in before and back out after):
the fixed cost is paid once, and three critics at 250 samples fit in about half the time.

It is the same fit — the same random subsets or shuffles, drawn critic by critic in the order
given as one-by-one fits draw them; each critic's own loss, gradient clipping and Adam update —
but not the same bits: a batched matrix product may sum in another order than the single one
(and the last digit then differs from the first step on, tests). So stacking is a setting of
its own (``stack_critics``), on for the trust-region family, whose learning check ran with it,
and off for PPO-Lag, whose full-batch fits are arithmetic-bound and gain nothing from it.
Critics that cannot be stacked (other layer shapes, Adam settings or step counts) are fitted
one by one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from torch import nn

from corkit.algos.nets import ValueNet


@dataclass(frozen=True)
class CriticFit:
    """How each critic is fitted: ``steps`` Adam steps on the whole batch, on a fresh random
    ``sample``-subset each (0 or ≥ the batch: the whole batch), or — ``minibatch`` > 0, taking
    precedence — ``steps`` passes over shuffled ``minibatch``-sized minibatches."""

    steps: int
    sample: int = 0
    minibatch: int = 0
    max_grad_norm: float = 0.0  # per critic; 0: no clipping
    stack: bool = False         # all critics in one stacked step (module docstring)


def fit_critics(critics: Sequence[tuple[ValueNet, torch.optim.Adam]], obs: torch.Tensor,
                targets: Sequence[torch.Tensor], fit: CriticFit) -> list[float]:
    """Regress ``critics[i]`` (a net and its Adam) onto ``targets[i]`` (MSE/2) on states ``obs``;
    returns each critic's loss on the whole batch before fitting."""
    with torch.no_grad():
        first = [float(0.5 * ((net(obs) - y) ** 2).mean()) for (net, _), y in zip(critics, targets)]
    n = obs.shape[0]
    # Drawn first, critic by critic: the random stream one-by-one fits consume.
    plans = [_index_plan(n, fit) for _ in critics]
    if fit.stack and _stackable(critics):
        _fit_stacked(critics, obs, targets, plans, fit.max_grad_norm)
    else:
        for (net, opt), y, plan in zip(critics, targets, plans):
            _fit_one(net, opt, obs, y.reshape(-1), plan, fit.max_grad_norm)
    return first


def _index_plan(n: int, fit: CriticFit) -> list[torch.Tensor | None]:
    """The rows of each step: None for the whole batch."""
    if fit.minibatch > 0 and fit.minibatch < n:
        plan: list[torch.Tensor | None] = []
        for _ in range(fit.steps):
            order = torch.randperm(n)
            plan += [order[s:s + fit.minibatch] for s in range(0, n, fit.minibatch)]
        return plan
    if 0 < fit.sample < n and fit.minibatch <= 0:
        return [torch.randperm(n)[:fit.sample] for _ in range(fit.steps)]
    return [None] * fit.steps


def _fit_one(net: ValueNet, opt: torch.optim.Optimizer, obs: torch.Tensor, y: torch.Tensor,
             plan: list[torch.Tensor | None], max_grad_norm: float) -> None:
    for rows in plan:
        rows = None if rows is None else rows.to(obs.device)  # drawn on the CPU (the run's draws on any device)
        x, y_rows = (obs, y) if rows is None else (obs.index_select(0, rows), y.index_select(0, rows))
        loss = 0.5 * ((net(x) - y_rows) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        if max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(net.parameters(), max_grad_norm)
        opt.step()


def _linears(net: ValueNet) -> list[nn.Linear]:
    return [m for m in net.net if isinstance(m, nn.Linear)]


def _stackable(critics: Sequence[tuple[ValueNet, torch.optim.Adam]]) -> bool:
    """Same layers, same Adam settings, one parameter group over the net's parameters, and the
    same step count: then one stacked Adam is each critic's Adam side by side."""
    if len(critics) < 2:
        return False
    net0, opt0 = critics[0]
    kinds = [type(m) for m in net0.net]
    shapes = [p.shape for p in net0.parameters()]
    settings = _adam_settings(opt0)
    step0 = _steps(net0, opt0)
    for net, opt in critics:
        params = list(net.parameters())
        if (type(opt) is not torch.optim.Adam or len(opt.param_groups) != 1
                or [id(p) for p in opt.param_groups[0]["params"]] != [id(p) for p in params]
                or [type(m) for m in net.net] != kinds or [p.shape for p in params] != shapes
                or _adam_settings(opt) != settings
                or _steps(net, opt) != step0):
            return False
    return step0 is not None


def _adam_settings(opt: torch.optim.Optimizer) -> dict:
    """The hyperparameters of ``opt``'s (first) parameter group: lr, betas, eps, …"""
    return {k: v for k, v in opt.param_groups[0].items() if k != "params"}


def _steps(net: ValueNet, opt: torch.optim.Adam) -> tuple[float, ...] | None:
    """Each parameter's Adam step count (0 before the first step); None if a state has none."""
    states = [opt.state.get(p, {}) for p in net.parameters()]
    if any(s and "step" not in s for s in states):
        return None
    return tuple(float(s["step"]) if s else 0.0 for s in states)


def _fit_stacked(critics: Sequence[tuple[ValueNet, torch.optim.Adam]], obs: torch.Tensor,
                 targets: Sequence[torch.Tensor], plans: Sequence[list[torch.Tensor | None]],
                 max_grad_norm: float) -> None:
    k = len(critics)
    nets = [net for net, _ in critics]
    layers = [_linears(net) for net in nets]
    activations = [m for m in nets[0].net if not isinstance(m, nn.Linear)]
    positive = [net.positive for net in nets]
    # Stacked leaves, in the order of net.parameters() (weight, bias per layer); biases (k, 1, out).
    stacked: list[torch.Tensor] = []
    for j in range(len(layers[0])):
        stacked.append(torch.stack([ls[j].weight.detach() for ls in layers]).requires_grad_())
        stacked.append(torch.stack([ls[j].bias.detach() for ls in layers]).unsqueeze(1).requires_grad_())
    opt = torch.optim.Adam(stacked, **_adam_settings(critics[0][1]))
    _stack_state(critics, stacked, opt)

    whole = torch.stack([obs] * k) if plans[0] and plans[0][0] is None else None  # whole-batch steps' input
    ys = [y.reshape(-1) for y in targets]
    for step in range(len(plans[0])):
        rows = [plan[step] for plan in plans]
        if rows[0] is None:
            x, y_rows = whole, ys
        else:
            rows = [r.to(obs.device) for r in rows]  # drawn on the CPU
            x = torch.stack([obs.index_select(0, r) for r in rows])
            y_rows = [y.index_select(0, r) for y, r in zip(ys, rows)]
        h = x
        for j in range(len(layers[0])):
            h = torch.baddbmm(stacked[2 * j + 1], h, stacked[2 * j].transpose(1, 2))
            if j < len(activations):
                h = activations[j](h)
        v = h.squeeze(-1)
        loss = sum(0.5 * ((_output(v[i], positive[i]) - y_rows[i]) ** 2).mean() for i in range(k))
        opt.zero_grad()
        loss.backward()
        if max_grad_norm > 0:
            _clip_each(stacked, k, max_grad_norm)
        opt.step()
    _unstack(critics, stacked, opt)


def _output(v: torch.Tensor, positive: bool) -> torch.Tensor:
    return nn.functional.softplus(v) if positive else v


def _clip_each(stacked: list[torch.Tensor], k: int, max_norm: float) -> None:
    """``clip_grad_norm_`` of each critic's own gradients (its slices of the stacked ones)."""
    for i in range(k):
        grads = [p.grad[i] for p in stacked]
        total = torch.nn.utils.get_total_norm(grads)
        coef = torch.clamp(max_norm / (total + 1e-6), max=1.0)
        for g in grads:
            g.mul_(coef)


def _stack_state(critics, stacked: list[torch.Tensor], opt: torch.optim.Adam) -> None:
    """The critics' Adam states (moments side by side, the shared step count) into ``opt``."""
    per_critic = [list(net.parameters()) for net, _ in critics]
    for j, leaf in enumerate(stacked):
        states = [o.state.get(params[j]) for (_, o), params in zip(critics, per_critic)]
        if not states[0]:
            continue
        opt.state[leaf] = {key: (value.clone() if key == "step" else
                                 torch.stack([s[key] for s in states]).reshape(leaf.shape))
                           for key, value in states[0].items()}


def _unstack(critics, stacked: list[torch.Tensor], opt: torch.optim.Adam) -> None:
    """The fitted weights and the Adam states back into each critic and its optimiser."""
    with torch.no_grad():
        for i, (net, own) in enumerate(critics):
            for leaf, param in zip(stacked, net.parameters()):
                param.copy_(leaf[i].reshape(param.shape))
                state = opt.state.get(leaf)
                if state:
                    own.state[param] = {key: (value.clone() if key == "step" else
                                              value[i].reshape(param.shape).clone())
                                        for key, value in state.items()}
