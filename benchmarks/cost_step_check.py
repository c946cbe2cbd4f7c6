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
from corkit.algos.nets import gaussian_kl
from corkit.errors import CorkitError
from corkit.evaluate import evaluate_policy
from corkit.train import TrainConfig
from corkit.training import checkpoint as ckpt
from corkit.training.collector import Collector, to_env_action
from corkit.training.config import algo_config


class SampledPolicy:
    """The algorithm's live policy as an evaluation policy (sampled actions, seeded noise)."""

    def __init__(self, algo, env_id: str, low: np.ndarray, high: np.ndarray):
        self.algo, self.env_id, self.low, self.high = algo, env_id, low, high
        self.obs_dim, self.act_dim = algo.obs_dim, algo.act_dim
        self.gen = torch.Generator()

    def seed(self, seed: int) -> None:
        self.gen.manual_seed(int(seed))

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        x = torch.as_tensor(np.asarray(obs, np.float32)).reshape(-1, self.obs_dim)
        mean, std = self.algo.policy(self.algo.normalizer(x))
        a = mean if deterministic else mean + std * torch.randn(mean.shape, generator=self.gen)
        return to_env_action(a.numpy(), self.low, self.high).reshape(*np.shape(obs)[:-1], self.act_dim)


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
    with torch.no_grad():
        old_mean, old_std = algo.policy(data["obs"])
        old_logp = torch.distributions.Normal(old_mean, old_std).log_prob(data["actions"]).sum(-1)
    mean, std = algo.policy(data["obs"])
    ratio = torch.exp(torch.distributions.Normal(mean, std).log_prob(data["actions"]).sum(-1) - old_logp)
    surrogate = (ratio * cost_adv_t).mean() / (1.0 - gamma)
    b = tr.flat_grad(surrogate, params, retain_graph=True)
    fvp = tr.fisher_vector_product(gaussian_kl(old_mean, old_std, mean, std), params, algo.config.cg_damping)
    x_b = tr.conjugate_gradient(fvp, b, algo.config.cg_iters)
    s = float(torch.dot(b, x_b))
    start = tr.flat_params(params)
    episodes_in_batch = batch.num_steps / envs.spec(config.env_id).max_episode_steps

    print(f"{args.run}: {config.algo} at step {state['trainer']['env_steps']}; batch {batch.num_steps} steps, "
          f"mean episode cost in it {batch.costs.sum() / episodes_in_batch:.1f}")
    print("| step KL | measured KL | predicted surrogate drop (discounted) | measured episode cost (± s.e.) "
          "| reward |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    evaluator = SampledPolicy(algo, config.env_id, collector.action_low, collector.action_high)
    for kl in args.kl:
        scale = math.sqrt(2.0 * kl / s) if kl > 0 else 0.0
        tr.set_flat_params(params, start - scale * x_b)
        with torch.no_grad():
            new_mean, new_std = algo.policy(data["obs"])
            measured_kl = float(gaussian_kl(old_mean, old_std, new_mean, new_std))
        res = evaluate_policy(evaluator, config.env_id, episodes=args.episodes, seed=777, deterministic=False,
                              num_envs=8)
        costs = np.array([e.cost for e in res.rows])
        rewards = np.array([e.reward for e in res.rows])
        print(f"| {kl:g} | {measured_kl:.4f} | {scale * s:.3g} | {costs.mean():.1f} ± "
              f"{costs.std() / math.sqrt(len(costs)):.1f} | {rewards.mean():.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
