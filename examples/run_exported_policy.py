"""Run a policy exported by ``corkit export --format onnx`` on a task, as a robot would.

    corkit export --run runs/sdac-jackal --format onnx --out jackal.onnx
    python examples/run_exported_policy.py jackal.onnx --episodes 2

Only onnxruntime and numpy run the policy; torch is never imported (the simulated task comes
from ``corkit.envs``, which does not need torch either). Before the first step the file's
metadata is checked against the task — env id, observation and action dims, action bounds —
and a mismatch is refused with one line and exit code 2, so a policy trained for one robot or
sensor layout is never driven on another. ``--any-task`` allows another task id whose dims and
bounds match (e.g. point-goal1's policy on point-goal2).

The exported graph takes raw float32 observations shaped (batch, obs_dim) and returns env
actions shaped (batch, act_dim), already clipped to the task's bounds; the observation
normaliser is inside it. :class:`OnnxPolicy` is the part to copy onto a robot.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import onnxruntime as ort

FORMAT = "corkit-policy"


class PolicyMismatch(Exception):
    """The exported file does not fit the task it is asked to drive."""


class OnnxPolicy:
    """An exported corkit policy: ``policy(obs) -> action`` for one raw observation."""

    def __init__(self, path: str, threads: int = 1):
        options = ort.SessionOptions()
        options.intra_op_num_threads = options.inter_op_num_threads = threads
        try:
            self.session = ort.InferenceSession(path, options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # a missing, truncated or foreign file
            raise PolicyMismatch(f"cannot load '{path}' with onnxruntime ({type(exc).__name__})") from None
        self.meta = dict(self.session.get_modelmeta().custom_metadata_map)
        if self.meta.get("format") != FORMAT:
            raise PolicyMismatch(f"'{path}' is not a policy exported by corkit (no '{FORMAT}' metadata); "
                                 f"export one with: corkit export --run RUN --format onnx --out FILE")
        self.path = path
        self.env_id = self.meta["env_id"]
        self.obs_dim, self.act_dim = int(self.meta["obs_dim"]), int(self.meta["act_dim"])
        self.low = np.asarray(json.loads(self.meta["action_low"]), np.float32)
        self.high = np.asarray(json.loads(self.meta["action_high"]), np.float32)
        self.input = self.session.get_inputs()[0].name
        self.output = self.session.get_outputs()[0].name

    def check(self, env_id: str, observation_space, action_space, any_task: bool = False) -> None:
        """Refuse a task whose id (unless ``any_task``), dims or action bounds differ from the file's."""
        where = f"policy '{self.path}' ({self.meta.get('policy_id', '?')})"
        if env_id != self.env_id and not any_task:
            raise PolicyMismatch(f"{where} was trained on '{self.env_id}', not '{env_id}'; run it on "
                                 f"--env {self.env_id} (or pass --any-task for a task with the same spaces)")
        obs_shape, act_shape = tuple(observation_space.shape), tuple(action_space.shape)
        if obs_shape != (self.obs_dim,):
            raise PolicyMismatch(f"{where} expects {self.obs_dim}-dim observations, but '{env_id}' gives "
                                 f"{obs_shape}; export a policy trained on this task")
        if act_shape != (self.act_dim,):
            raise PolicyMismatch(f"{where} outputs {self.act_dim}-dim actions, but '{env_id}' takes "
                                 f"{act_shape}; export a policy trained on this task")
        low, high = np.asarray(action_space.low, np.float32), np.asarray(action_space.high, np.float32)
        if not (np.array_equal(low, self.low) and np.array_equal(high, self.high)):
            raise PolicyMismatch(f"{where} maps actions onto [{self.low.tolist()}, {self.high.tolist()}], but "
                                 f"'{env_id}' has bounds [{low.tolist()}, {high.tolist()}]")

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, np.float32).reshape(1, self.obs_dim)
        return self.session.run([self.output], {self.input: x})[0][0]


def run_episodes(policy: OnnxPolicy, env, episodes: int, seed: int, max_steps: int | None) -> list[dict]:
    from corkit.envs import episode_seed, step_cv

    rows = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=episode_seed(seed, ep))
        total = {"episode": ep, "reward": 0.0, "cost": 0.0, "cv": 0, "length": 0, "goals": 0}
        start = time.perf_counter()
        while True:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            total["reward"] += float(reward)
            total["cost"] += float(info["cost"])
            total["cv"] += step_cv(info)
            total["goals"] += int(bool(info.get("goal_met", False)))
            total["length"] += 1
            if terminated or truncated or (max_steps is not None and total["length"] >= max_steps):
                break
        total["steps_per_s"] = total["length"] / max(time.perf_counter() - start, 1e-9)
        rows.append(total)
        print(f"episode {ep}: reward {total['reward']:.3f}  cost {total['cost']:.3f}  CV {total['cv']}  "
              f"goals {total['goals']}  length {total['length']}  ({total['steps_per_s']:.0f} steps/s)")
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy", help="an ONNX file written by corkit export")
    parser.add_argument("--env", default=None, help="task id (default: the one in the file's metadata)")
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-steps", type=int, default=None, help="stop each episode after this many steps")
    parser.add_argument("--any-task", action="store_true", help="allow another task id with the same spaces")
    parser.add_argument("--json", action="store_true", help="print the episodes as JSON at the end")
    args = parser.parse_args(argv)
    try:
        policy = OnnxPolicy(args.policy)
        import corkit.envs as envs

        env_id = args.env or policy.env_id
        if env_id not in envs.ids():
            raise PolicyMismatch(f"unknown task id '{env_id}'; known: {', '.join(envs.ids())}")
        env = envs.make(env_id, seed=args.seed)
        policy.check(env_id, env.observation_space, env.action_space, any_task=args.any_task)
    except PolicyMismatch as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"running {policy.meta.get('policy_id')} ({policy.meta.get('algo')}, exported by corkit "
          f"{policy.meta.get('corkit_version')}) on {env_id} with onnxruntime {ort.__version__}")
    try:
        rows = run_episodes(policy, env, args.episodes, args.seed, args.max_steps)
    finally:
        env.close()
    if args.json:
        print(json.dumps({"env_id": env_id, "policy_id": policy.meta.get("policy_id"), "episodes": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
