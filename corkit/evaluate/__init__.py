"""Evaluation: the paper's per-episode metrics for a trained policy (vectorised rollouts).

Definitions (one episode = the task's length, ``EnvSpec.max_episode_steps``, unless the env
terminates earlier):

* ``reward``      — sum of the env reward (raw, never CoR-shaped);
* ``cost``        — sum of ``info["cost"]``; compared with ``d · T`` ("Cost (≤ 25)");
* ``violations``  — CV, the number of steps with ``info["violation"]`` set;
* ``score``       — Θ = reward − 5 · cost (paper Eq. score, l_c = 5);
* ``success``     — 1 if ``info["success"]`` was true at *any* step of the episode, else 0;
  ``success_rate`` is its mean. What success means is the task's: on the navigation tasks
  it is reaching ``success_goals`` goals (or goal buttons) in one episode (see
  :mod:`corkit.envs.nav`), on the driving tasks reaching the destination;
* ``crash``, ``out_of_road`` — the number of steps whose info flag was set; ``None`` when the
  task never reports the key. Under the driving protocol
  (:class:`corkit.envs.wrappers.ReturnToStartOnOffRoad`) each off-road step is one event.

Summaries are ``{mean, std, ci95, ci_method}`` with the sample std (ddof = 1) and ``ci95`` a
95 % interval ``[low, high]`` fit for the quantity (:mod:`corkit.intervals`): Wilson for the
success rate, a percentile bootstrap of the mean for the non-negative cost, CV, crash and
out-of-road (so no interval goes below 0 or above 1), Student-t for reward and score. ``std``
and ``ci95`` are ``None`` for fewer than two episodes; the payload's ``ci95_method`` says how
each metric's interval was computed.

Vectorised rollouts: a manual batch of ``num_envs`` envs is stepped in lock-step with one
batched policy forward per step. Episode ``i`` is always reset with the seed derived from
``(seed, i)`` whichever env slot runs it, so with a deterministic policy the results do not
depend on ``num_envs`` (up to float rounding differences of batched forward passes).
Stochastic actions draw from the policy's RNG, seeded once with ``seed``: reproducible for a
fixed ``(seed, num_envs)``, not across different ``num_envs``.

Files: ``corkit eval --run R`` writes ``R/eval.json`` (``R/eval-<task>.json`` when ``--env``
names another task, so the run's own evaluation is never overwritten by a transfer test),
atomically (temporary file + rename). Its keys: the seven summaries above, ``episodes`` (the
count), ``env``, ``checkpoint``, ``seed``, the settings, and ``per_episode`` rows from which
every number can be recomputed. Datasets get the same metrics in :mod:`.experts`.

Modules: :mod:`.episodes` (the metrics of one episode and their summaries), :mod:`.policy`
(vectorised rollouts of a policy), :mod:`.experts` (the same lens on demonstration datasets),
:mod:`.job` (``corkit eval``: a run, a checkpoint or a dataset → ``eval.json``).
"""

from corkit.evaluate.episodes import (EVAL_SCHEMA, METRICS, SCORE_COST_COEF, EpisodeMetrics,
                                      episode_metrics, summarize_episodes)
from corkit.evaluate.job import EvalConfig, EvalOutcome, run_eval
from corkit.evaluate.policy import (EvalResult, Policy, eval_json_path, evaluate_policy, load_policy,
                                    resolve_policy_source)
from corkit.intervals import CI_METHOD, CI_METHODS, summarize, t_quantile

__all__ = ["CI_METHOD", "CI_METHODS", "EVAL_SCHEMA", "METRICS", "SCORE_COST_COEF", "EpisodeMetrics", "EvalConfig",
           "EvalOutcome", "EvalResult", "Policy", "episode_metrics", "eval_json_path", "evaluate_policy",
           "load_policy", "resolve_policy_source", "run_eval", "summarize", "summarize_episodes",
           "t_quantile"]

