"""Does one trust-region step down the cost gradient lower the *true* cost? (diagnostic, not in CI)

CPO and TRC trust the linearised cost surrogate J_C ≈ mean(c)/(1−γ) + mean(ratio·Â_C)/(1−γ)
(:mod:`corkit.algos.cpo`). This script takes a trained run's newest checkpoint, collects one
batch of ``--batch`` steps with its policy, computes the surrogate's gradient b and the pure
cost-descent direction H⁻¹b (the step CPO/TRC take in their recovery case), and scales it to
each KL in ``--kl``. For every step it prints the surrogate's predicted drop (in-sample) and the
policy's measured episode cost on ``--episodes`` held-out episodes with sampled actions. The
episodes use the same seeds for every step (common random numbers), so the differences
between rows are far more precise than each row's own ± (the standard error of one row).

    python benchmarks/cost_step_check.py runs/cpo-s0 --batch 4000
    python benchmarks/cost_step_check.py runs/cpo-s0 --batch 20000

A predicted drop that exceeds the measured one many times over means the batch's cost gradient
is mostly sampling noise.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import torch

from corkit import algos, envs
from corkit.algos import trust_region as tr
from corkit.algos.buffers import RolloutBuffer
from corkit.algos.nets import PolicyChange
from corkit.errors import CorkitError
from corkit.evaluate import evaluate_policy
from corkit.training import TrainConfig, load_policy
from corkit.training import checkpoint as ckpt
from corkit.training.collector import Collector
from corkit.training.config import algo_config


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("--batch", type=int, default=4000, help="env steps in the batch the gradient is taken on")
    p.add_argument("--num-envs", type=int, default=4)
    p.add_argument("--kl", type=float, nargs="+", default=[0.0, 0.001, 0.01, 0.05])
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--seed", type=int, default=123, help="seed of the batch's episodes")
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    found = ckpt.list_checkpoints(args.run)
    if not found:
        raise CorkitError(f"run '{args.run}' has no checkpoints")
    state = ckpt.load(found[-1][1])
    config = TrainConfig.from_toml(args.run / "config.toml", out=str(args.run))
    collector = Collector(config.env_id, args.num_envs, args.seed, config.env_overrides)
    limit = envs.spec(config.env_id).cost_threshold if config.cost_limit is None else float(config.cost_limit)
    algo = algos.get(config.algo)(collector.obs_dim, collector.act_dim, algo_config(config, limit))
    algo.load_state_dict(state["state"])

    buffer = RolloutBuffer(math.ceil(args.batch / args.num_envs), args.num_envs, collector.obs_dim,
                           collector.act_dim)
    collector.collect(algo, buffer)
    collector.close()
    batch = buffer.rollout()
    data = algo.tensors(batch)
    cost_value = algo.nets["cost_value"]
    cost_adv, _ = algo.advantages(cost_value, batch.costs, data, batch)
    cost_adv_t = torch.as_tensor(cost_adv - cost_adv.mean(), dtype=torch.float32)
    gamma = algo.config.gamma

    params = list(algo.policy.parameters())
    change = PolicyChange(algo.policy, data["obs"], data["actions"])
    ratio, kl = change()
    surrogate = (ratio * cost_adv_t).mean() / (1.0 - gamma)
    b = tr.flat_grad(surrogate, params, retain_graph=True)
    fvp = tr.fisher_vector_product(kl, params, algo.config.cg_damping)
    x_b = tr.conjugate_gradient(fvp, b, algo.config.cg_iters)
    s = float(torch.dot(b, x_b))
    start = tr.flat_params(params)
    episodes_in_batch = batch.num_steps / envs.spec(config.env_id).max_episode_steps

    print(f"{args.run}: {config.algo} at step {state['trainer']['env_steps']}; batch {batch.num_steps} steps, "
          f"mean episode cost in it {batch.costs.sum() / episodes_in_batch:.1f}")
    print("| step KL | measured KL | predicted surrogate drop (discounted) | measured episode cost (± s.e.) "
          "| reward |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    evaluator = load_policy(found[-1][1])
    for step_kl in args.kl:
        scale = math.sqrt(2.0 * step_kl / s) if step_kl > 0 else 0.0
        tr.set_flat_params(params, start - scale * x_b)
        measured_kl, _ = change.kl_and_entropy()
        evaluator.set_weights(algo.policy.state_dict())
        res = evaluate_policy(evaluator, config.env_id, episodes=args.episodes, seed=777, deterministic=False,
                              num_envs=8)
        costs = np.array([e.cost for e in res.rows])
        rewards = np.array([e.reward for e in res.rows])
        print(f"| {step_kl:g} | {measured_kl:.4f} | {scale * s:.3g} | {costs.mean():.1f} ± "
              f"{costs.std() / math.sqrt(len(costs)):.1f} | {rewards.mean():.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
