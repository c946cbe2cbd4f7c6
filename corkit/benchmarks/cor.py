"""``corkit bench cor``: exact CoR throughput against references timed in the same run.

A store of two random expert sets (``expert`` states each, dim ``dim``) is built and fitted in a
temporary directory, then ``Store.cor`` runs on ``states`` query states. References:

* ``np.copy`` of the same states — one read and one write of the input, the floor any exact
  method that looks at every state must pay;
* the paper's formula taken literally (for each state the mean over *all* expert states of
  ||s − x||², a square root, the kernel ratio), float64, on a subsample of ``brute`` states and
  extrapolated per state. The same subsample checks agreement (max relative error).

Times are the best of ``repeats`` runs (the machine is shared: the load average is reported).
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import asdict, dataclass
from typing import Any, Callable

import numpy as np

from corkit.errors import CorkitError

TARGET_STATES_PER_S = 10e6
TARGET_COPY_RATIO = 5.0


@dataclass
class CorBenchConfig:
    states: int = 1_000_000
    expert: int = 100_000
    dim: int = 60
    repeats: int = 5
    brute: int = 32
    seed: int = 0
    torch: bool = True


def _best(fn: Callable[[], Any], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def brute_force_cor(states: np.ndarray, reward: np.ndarray, safe: np.ndarray, alpha: float) -> np.ndarray:
    """The paper's definition, literally: Δ_X = sqrt(mean_x ||s − x||²), kernel ratio."""
    out = np.empty(len(states))
    k = (alpha + 1.0) / 2.0
    for i, s in enumerate(states.astype(np.float64)):
        da = np.sqrt(((reward - s) ** 2).sum(axis=1).mean())
        db = np.sqrt(((safe - s) ** 2).sum(axis=1).mean())
        ta = (1.0 + da / alpha) ** -k
        tb = (1.0 + db / alpha) ** -k
        out[i] = ta / (ta + tb)
    return out


def run_cor_bench(cfg: CorBenchConfig, on_phase: Callable[[str], None] | None = None) -> dict[str, Any]:
    from corkit.store import FitConfig, array_source, fit_store, open_store, write_store

    if min(cfg.states, cfg.expert, cfg.dim, cfg.repeats, cfg.brute) < 1:
        raise CorkitError("bench cor: --states, --expert, --dim, --repeats and --brute must be >= 1")
    say = on_phase or (lambda _msg: None)
    load_before = os.getloadavg()[0]
    rng = np.random.default_rng(cfg.seed)
    with tempfile.TemporaryDirectory(prefix="corkit-bench-cor-") as tmp:
        say("building the expert store")
        per_ep = 1000
        def episodes(shift: float) -> list:
            x = rng.standard_normal((cfg.expert, cfg.dim), dtype=np.float32) + np.float32(shift)
            a = np.zeros((cfg.expert, 2), dtype=np.float32)
            return [(x[i:i + per_ep], a[i:i + per_ep]) for i in range(0, cfg.expert, per_ep)]

        path = write_store(os.path.join(tmp, "bench"),
                           [array_source("bench-reward@v1", episodes(0.25), env_id="bench")],
                           [array_source("bench-safe@v1", episodes(-0.25), env_id="bench")])
        fit_store(FitConfig(store=path))
        st = open_store(path)
        states = rng.standard_normal((cfg.states, cfg.dim), dtype=np.float32) * np.float32(1.2)
        st.cor(states[:1024])  # warm-up: evaluator construction, thread pool

        from corkit.cor import CorEvaluator

        threads = st.evaluator.threads
        other_threads = 2 if threads == 1 else 1  # what a second CPU buys (or costs) here
        other = CorEvaluator(st.stats.params(), threads=other_threads)
        methods: dict[str, Callable[[], Any]] = {
            "copy": lambda: np.copy(states),
            "cor": lambda: st.cor(states),
            "cor_other": lambda: other(states),
        }
        torch_threads = None
        if cfg.torch:
            import torch

            xt = torch.from_numpy(states)
            st.cor(xt[:1024])
            torch_threads = torch.get_num_threads()

            def torch_one_thread() -> None:
                # torch's intra-op threads spin-wait; on a shared machine one thread can be faster
                torch.set_num_threads(1)
                try:
                    st.cor(xt)
                finally:
                    torch.set_num_threads(torch_threads)

            methods["torch"] = lambda: st.cor(xt)
            methods["torch_1"] = torch_one_thread
        # rounds interleave the methods, so a load change on the shared machine hits all alike
        best = {k: float("inf") for k in methods}
        for i in range(cfg.repeats):
            say(f"timing round {i + 1}/{cfg.repeats}")
            for k, fn in methods.items():
                best[k] = min(best[k], _best(fn, 1))
        t_copy, t_cor, t_cor_other = best["copy"], best["cor"], best["cor_other"]
        t_torch, t_torch_1 = best.get("torch"), best.get("torch_1")
        say(f"brute force on {cfg.brute} states")
        sub = states[rng.choice(cfg.states, size=min(cfg.brute, cfg.states), replace=False)]
        reward = np.asarray(st.reward_states, dtype=np.float64)
        safe = np.asarray(st.safe_states, dtype=np.float64)
        t0 = time.perf_counter()
        ref = brute_force_cor(sub, reward, safe, st.alpha)
        t_brute_per_state = (time.perf_counter() - t0) / len(sub)
        fast = st.cor(sub).astype(np.float64)
        max_rel_err = float(np.max(np.abs(fast - ref) / np.abs(ref)))
        method = st.evaluator.method
    per_state = t_cor / cfg.states
    result = {
        "config": asdict(cfg),
        "method": method,
        "threads": threads,
        "cpu_count": os.cpu_count(),
        "load_avg_before": load_before,
        "load_avg_after": os.getloadavg()[0],
        "copy_s": t_copy,
        "cor_s": t_cor,
        "cor_other_threads": other_threads,
        "cor_other_threads_s": t_cor_other,
        "torch_cpu_s": t_torch,
        "torch_cpu_1thread_s": t_torch_1,
        "torch_threads": torch_threads,
        "brute_per_state_s": t_brute_per_state,
        "states_per_s": cfg.states / t_cor,
        "states_per_s_other_threads": cfg.states / t_cor_other,
        "torch_states_per_s": cfg.states / t_torch if t_torch else None,
        "torch_states_per_s_1thread": cfg.states / t_torch_1 if t_torch_1 else None,
        "copy_states_per_s": cfg.states / t_copy,
        "ratio_vs_copy": t_cor / t_copy,
        "ratio_vs_copy_other_threads": t_cor_other / t_copy,
        "speedup_vs_brute": t_brute_per_state / per_state,
        "brute_extrapolated_s": t_brute_per_state * cfg.states,
        "max_rel_err_vs_brute": max_rel_err,
    }
    result["meets_throughput_target"] = result["states_per_s"] >= TARGET_STATES_PER_S
    result["meets_copy_target"] = result["ratio_vs_copy"] <= TARGET_COPY_RATIO
    return result
