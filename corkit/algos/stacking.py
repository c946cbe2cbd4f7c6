"""Several MLPs of one shape run as one: stacked layers, one Adam — for the off-policy critics.

The off-policy learners keep several critics over the same input: SAC-Lag's twin reward
critics and its cost critic on (s, a), their three polyak targets, SDAC's 2 × 2 quantile
critics. Each is an :func:`~corkit.algos.nets.mlp` of the same shape, and each step evaluates
them all on one batch. At SAC's batch of 256 a step is ≈ 30 small ops per critic beside its
matrix products — module calls, autograd nodes, Adam's and polyak's loops over every tensor —
so three critics pay that three times. :class:`MLPStack` holds the members' layers as
``(k, out, in)`` tensors while it is open, runs each layer for all of them as one
``baddbmm``, and :class:`StackedAdam` steps one Adam over the stacked tensors with each
member's Adam state copied in before and back out after.

It is the same maths — every member sees its own loss, its own gradient-norm clipping group
and its own Adam update (Adam is elementwise, so a stacked tensor's update is its members'
side by side, to the bit) — but not the same bits: a batched matrix product may sum in another
order than the single one. So stacking is a setting (``stack_critics``) that runs written
before it resume without (``LEGACY_DEFAULTS``). The stack is opened around a block of steps
(one ``update`` call) and closed after it, which writes every weight and Adam state back into
the members: networks, optimisers and checkpoints keep their layout, and between updates the
modules are what everything else reads.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn


def linears(net: nn.Sequential) -> list[nn.Linear]:
    return [m for m in net if isinstance(m, nn.Linear)]


def stackable(members: Sequence[nn.Sequential]) -> bool:
    """Same layer types and shapes (the activation modules' types included)."""
    if not members:
        return False
    kinds = [type(m) for m in members[0]]
    shapes = [p.shape for p in members[0].parameters()]
    return all([type(m) for m in net] == kinds and [p.shape for p in net.parameters()] == shapes for net in members)


class MLPStack:
    """``members`` (MLPs of one shape) as stacked leaves while open.

    Leaves are in the order of ``net.parameters()``: per layer the weights ``(k, out, in)``
    and the biases ``(k, 1, out)``. ``__call__(x)`` takes ``x`` shaped (B, in), the same input
    for every member, or (k, B, in), and returns (k, B, out)."""

    def __init__(self, members: Sequence[nn.Sequential], requires_grad: bool = True):
        if not stackable(members):
            raise ValueError("only MLPs of one shape can be stacked")
        self.members = list(members)
        self.requires_grad = requires_grad
        self.activations = [m for m in self.members[0] if not isinstance(m, nn.Linear)]
        self.leaves: list[torch.Tensor] = []

    @property
    def k(self) -> int:
        return len(self.members)

    @property
    def is_open(self) -> bool:
        return bool(self.leaves)

    def open(self) -> None:
        layers = [linears(net) for net in self.members]
        self.leaves = []
        for j in range(len(layers[0])):
            for name in ("weight", "bias"):
                leaf = torch.stack([getattr(ls[j], name).detach() for ls in layers])
                self.leaves.append((leaf if name == "weight" else leaf.unsqueeze(1)).requires_grad_(self.requires_grad))

    def close(self) -> None:
        """Write the leaves back into the members' parameters and drop them."""
        with torch.no_grad():
            for i, net in enumerate(self.members):
                for leaf, param in zip(self.leaves, net.parameters()):
                    param.copy_(leaf[i].reshape(param.shape))
        self.leaves = []

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        h = x.expand(self.k, *x.shape) if x.dim() == 2 else x
        for j in range(len(self.leaves) // 2):
            h = torch.baddbmm(self.leaves[2 * j + 1], h, self.leaves[2 * j].transpose(1, 2))
            if j < len(self.activations):
                h = self.activations[j](h)
        return h

    def member_params(self, i: int) -> list[torch.Tensor]:
        """Member ``i``'s slices of the leaves (views, in the order of its parameters)."""
        return [leaf[i] for leaf in self.leaves]


def adam_settings(opt: torch.optim.Optimizer) -> dict:
    """The hyperparameters of ``opt``'s (first) parameter group: lr, betas, eps, foreach, …"""
    return {k: v for k, v in opt.param_groups[0].items() if k != "params"}


def adam_steps(opt: torch.optim.Optimizer, params: Sequence[nn.Parameter]) -> tuple[float, ...] | None:
    """Each parameter's Adam step count (0 before the first step); None if a state has none."""
    states = [opt.state.get(p, {}) for p in params]
    if any(s and "step" not in s for s in states):
        return None
    return tuple(float(s["step"]) if s else 0.0 for s in states)


class StackedAdam:
    """One Adam over an open :class:`MLPStack`'s leaves that is each group's own Adam.

    ``groups``: (optimizer, member indices) per optimizer — an Adam with one parameter group
    over exactly those members' parameters, in member order. All must share their settings
    and step counts (:meth:`compatible`). ``clip``: per group, the gradient-norm bound of that
    optimizer's parameters (0: none), as ``clip_grad_norm_`` over them would apply it."""

    def __init__(self, stack: MLPStack, groups: Sequence[tuple[torch.optim.Adam, Sequence[int]]],
                 clip: float = 0.0):
        self.stack, self.groups, self.clip = stack, [(opt, list(idx)) for opt, idx in groups], float(clip)
        self.opt = torch.optim.Adam(stack.leaves, **adam_settings(self.groups[0][0]))
        owner = {}
        for opt, idx in self.groups:
            for i in idx:
                owner[i] = opt
        states = [[owner[i].state.get(p) for p in stack.members[i].parameters()] for i in range(stack.k)]
        for j, leaf in enumerate(stack.leaves):
            if states[0][j]:
                self.opt.state[leaf] = {key: (value.clone() if key == "step" else
                                              torch.stack([s[j][key] for s in states]).reshape(leaf.shape))
                                        for key, value in states[0][j].items()}

    @staticmethod
    def compatible(stack_members: Sequence[nn.Sequential],
                   groups: Sequence[tuple[torch.optim.Optimizer, Sequence[int]]]) -> bool:
        """Adams with one group over their members' parameters, one setting and one step count."""
        settings = adam_settings(groups[0][0])
        steps = None
        for opt, idx in groups:
            params = [p for i in idx for p in stack_members[i].parameters()]
            if (type(opt) is not torch.optim.Adam or len(opt.param_groups) != 1
                    or [id(p) for p in opt.param_groups[0]["params"]] != [id(p) for p in params]
                    or adam_settings(opt) != settings):
                return False
            own = adam_steps(opt, params)
            if own is None or len(set(own)) > 1 or (steps is not None and own[:1] != steps[:1]):
                return False
            steps = own
        return True

    def step(self, loss: torch.Tensor) -> None:
        """zero_grad, backward of ``loss`` (the sum of the groups' losses) to the leaves,
        each group's clipping, one step."""
        self.opt.zero_grad()
        loss.backward(inputs=self.stack.leaves)
        if self.clip > 0:
            for _, idx in self.groups:
                grads = [leaf.grad[i] for leaf in self.stack.leaves for i in idx]
                coef = torch.clamp(self.clip / (torch.nn.utils.get_total_norm(grads) + 1e-6), max=1.0)
                for g in grads:
                    g.mul_(coef)
        self.opt.step()

    def close(self) -> None:
        """Each member's Adam state back into its own optimizer (before the stack closes)."""
        owner = {}
        for opt, idx in self.groups:
            for i in idx:
                owner[i] = opt
        for i, net in enumerate(self.stack.members):
            for leaf, param in zip(self.stack.leaves, net.parameters()):
                state = self.opt.state.get(leaf)
                if state:
                    owner[i].state[param] = {key: (value.clone() if key == "step" else
                                                   value[i].reshape(param.shape).clone())
                                             for key, value in state.items()}
