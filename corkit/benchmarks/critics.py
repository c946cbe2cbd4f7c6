"""``corkit bench critics``: one iteration's critic fits, stacked against one by one.

Workload: an on-policy iteration's critic regression — ``k`` value critics (hidden × hidden,
ReLU, Adam 3e-4) on a batch of ``batch`` states of ``obs_dim`` dims, ``steps`` Adam steps each on
random ``sample``-subsets (0: the whole batch). Both paths run :func:`corkit.algos.critics.fit_critics`
on identical copies of the same critics and targets, from the same seed; the reference is the
one-by-one fit (``stack=False``), timed in the same run, best of ``repeats``. The report also
gives how far the stacked fit's weights end from the one-by-one fit's (rounding only).
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass

import torch

from corkit.algos.critics import CriticFit, fit_critics
from corkit.algos.nets import ValueNet


@dataclass
class CriticBenchConfig:
    critics: tuple[int, ...] = (1, 2, 3)   # stack sizes to time (CPO: 2, TRC: 3)
    samples: tuple[int, ...] = (250, 1000, 0)
    batch: int = 4000
    obs_dim: int = 24                      # point-goal1
    hidden: int = 64
    steps: int = 80
    repeats: int = 3
    seed: int = 0


def _problem(k: int, cfg: CriticBenchConfig):
    g = torch.Generator().manual_seed(cfg.seed)
    obs = torch.randn(cfg.batch, cfg.obs_dim, generator=g)
    targets = [obs[:, i % cfg.obs_dim] * (i + 1) + torch.randn(cfg.batch, generator=g) for i in range(k)]
    torch.manual_seed(cfg.seed)
    nets = [ValueNet(cfg.obs_dim, (cfg.hidden, cfg.hidden), positive=(i == 2)) for i in range(k)]
    return obs, targets, nets


def _timed(nets, obs, targets, fit: CriticFit, seed: int) -> tuple[float, list[ValueNet]]:
    nets = copy.deepcopy(nets)
    critics = [(n, torch.optim.Adam(n.parameters(), lr=3e-4)) for n in nets]
    torch.manual_seed(seed)
    start = time.perf_counter()
    fit_critics(critics, obs, targets, fit)
    return time.perf_counter() - start, nets


def run_critic_bench(cfg: CriticBenchConfig) -> dict:
    rows = []
    for k in cfg.critics:
        obs, targets, nets = _problem(k, cfg)
        for sample in cfg.samples:
            times = {False: [], True: []}
            fitted = {}
            for _ in range(cfg.repeats):
                for stack in (False, True):  # interleaved: drift on a shared machine hits both
                    seconds, fitted[stack] = _timed(nets, obs, targets,
                                                    CriticFit(cfg.steps, sample, stack=stack), cfg.seed)
                    times[stack].append(seconds)
            gap = max(float((a.detach() - b.detach()).abs().max()) for na, nb in zip(fitted[False], fitted[True])
                      for a, b in zip(na.parameters(), nb.parameters()))
            one, stacked = min(times[False]), min(times[True])
            rows.append({"critics": k, "sample": sample or cfg.batch, "one_by_one_ms": 1e3 * one,
                         "stacked_ms": 1e3 * stacked, "speedup": one / stacked, "max_weight_gap": gap})
    return {"config": {**cfg.__dict__, "torch_threads": torch.get_num_threads()}, "rows": rows}
