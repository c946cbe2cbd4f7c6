"""``corkit bench cor``: CoR throughput of each kernel against references timed in the same run,
and its share of a PPO-Lag iteration.

A store of two synthetic expert sets (``expert`` states each, dim ``dim``) is built and fitted
with the chosen kernel in a temporary directory, then ``Store.cor`` runs on ``states`` query
states. ``data = "trajectories"`` (the default) makes expert-like states — smooth random walks in
an 8-dim latent space, embedded in ``dim`` dims, 1000 steps per episode, the query states from
other walks of the same generator — which is what an approximate kNN index is built for;
``"gaussian"`` gives isotropic blobs (the worst case for approximate search).

References, per kernel:

* ``paper`` — ``np.copy`` of the states (the floor of any method that reads every state), and
  the paper's formula taken literally (for each state the mean over *all* expert states of
  ||s − x||², a square root, the kernel ratio; float64) on ``brute`` states, extrapolated;
* ``knn`` — numpy brute force (for each state, ||s − x||² to every expert state in float64, the K
  smallest, their RMS, the kernel ratio) on ``brute`` states, extrapolated; the same states give
  the largest CoR difference and, for an approximate index, its recall@K;
* ``classifier`` — the same network evaluated in float64 numpy (brute force) on up to 10 000
  states (at least ``brute``); also the paper kernel's closed form on the same states, timed in
  the same rounds.

PPO-Lag share: one PPO-Lag iteration (``ppo_steps`` env steps on point-goal1 with the paper's
2×512 networks, :mod:`corkit.benchmarks.train`) is timed in the same run; the share is the time
CoR takes on ``ppo_steps`` states (one call, as the trainer makes per rollout) over that
iteration's time with this kernel's CoR in place of the iteration's own. Target for knn: < 5 %.
Benchmarks run torch on one thread. Times are best of ``repeats`` interleaved rounds (the machine
is shared: the load average is reported).
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import numpy as np

from corkit.errors import CorkitError

TARGET_STATES_PER_S = 10e6
TARGET_COPY_RATIO = 5.0
TARGET_PPO_SHARE = 0.05
DEFAULT_STATES = {"paper": 1_000_000, "knn": 20_000, "classifier": 200_000}
DATA = ("trajectories", "gaussian")


@dataclass
class CorBenchConfig:
    states: int | None = None          # None: per kernel (DEFAULT_STATES)
    expert: int = 100_000
    dim: int = 60
    repeats: int = 5
    brute: int = 32
    seed: int = 0
    torch: bool = True
    kernel: str = "paper"
    k: int = 16
    index: str = "flat"
    hidden: tuple[int, ...] = (64, 64)
    data: str = "trajectories"
    ppo: bool = True                   # time a PPO-Lag iteration for the share
    ppo_steps: int = 5000
    fit: dict[str, Any] = field(default_factory=dict)   # extra FitConfig fields


def _best(fn: Callable[[], Any], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def brute_force_cor(states: np.ndarray, reward: np.ndarray, safe: np.ndarray, alpha: float) -> np.ndarray:
    """The paper's definition, literally: Δ_X = sqrt(mean_x ||s − x||²), kernel ratio."""
    return brute_force_knn_cor(states, reward, safe, alpha, None)


def brute_force_knn_cor(states: np.ndarray, reward: np.ndarray, safe: np.ndarray, alpha: float,
                        k: int | None, scale: np.ndarray | None = None) -> np.ndarray:
    """Δ_X = sqrt(mean of the K smallest ||(s − x)·w||² over x ∈ X) (all of them when k is None),
    the kernel ratio; one state at a time, float64."""
    out = np.empty(len(states))
    kk = (alpha + 1.0) / 2.0
    w = 1.0 if scale is None else scale
    for i, s in enumerate(states.astype(np.float64)):
        d = []
        for X in (reward, safe):
            d2 = (((X - s) * w) ** 2).sum(axis=1)
            if k is not None and k < len(d2):
                d2 = np.partition(d2, k - 1)[:k]
            d.append(np.sqrt(d2.mean()))
        ta = (1.0 + d[0] / alpha) ** -kk
        tb = (1.0 + d[1] / alpha) ** -kk
        out[i] = ta / (ta + tb)
    return out


def _episodes(rng: np.random.Generator, n: int, dim: int, data: str, shift: float,
              per_ep: int = 1000) -> np.ndarray:
    if data == "gaussian":
        return rng.standard_normal((n, dim), dtype=np.float32) + np.float32(shift)
    latent = 8
    emb = np.random.default_rng(12345).normal(size=(latent, dim)) / np.sqrt(latent)
    parts = []
    for lo in range(0, n, per_ep):
        m = min(per_ep, n - lo)
        z = np.cumsum(rng.normal(0, 0.1, (m, latent)), axis=0) + rng.normal(shift, 1.0, latent)
        parts.append(np.tanh(z) @ emb * 3 + 0.05 * rng.standard_normal((m, dim)))
    return np.concatenate(parts).astype(np.float32)


def ppo_iteration(steps: int, seed: int) -> dict[str, Any]:
    """Time one PPO-Lag iteration (paper-sized nets, paper-kernel CoR on a random store)."""
    from corkit.benchmarks.train import TrainBenchConfig, run

    r = run(TrainBenchConfig(steps=steps, raw_steps=100, seed=seed, threads=1,
                             algo_overrides={"n_steps": steps}))
    total = r["train_steps"] / r["train_steps_per_s"]
    cor = r["cor_us_per_step"] * 1e-6 * r["train_steps"]
    return {"env": r["env"], "n_steps": steps, "iteration_s": total / r["iterations"],
            "iteration_without_cor_s": (total - cor) / r["iterations"]}


def run_cor_bench(cfg: CorBenchConfig, on_phase: Callable[[str], None] | None = None) -> dict[str, Any]:
    from corkit.store import FitConfig, array_source, fit_store, open_store, write_store
    from corkit.store.kernels import check_kernel_name

    check_kernel_name(cfg.kernel)
    if cfg.data not in DATA:
        raise CorkitError(f"unknown --data {cfg.data!r}; choose {' or '.join(DATA)}")
    states_n = cfg.states if cfg.states is not None else DEFAULT_STATES[cfg.kernel]
    if min(states_n, cfg.expert, cfg.dim, cfg.repeats, cfg.brute, cfg.ppo_steps) < 1:
        raise CorkitError("bench cor: --states, --expert, --dim, --repeats, --brute and --ppo-steps "
                          "must be >= 1")
    import torch

    say = on_phase or (lambda _msg: None)
    torch_threads_before = torch.get_num_threads()
    torch.set_num_threads(1)
    load_before = os.getloadavg()[0]
    rng = np.random.default_rng(cfg.seed)
    try:
        with tempfile.TemporaryDirectory(prefix="corkit-bench-cor-") as tmp:
            say("building the expert store")
            per_ep = 1000

            def episodes(shift: float) -> list:
                x = _episodes(rng, cfg.expert, cfg.dim, cfg.data, shift, per_ep)
                a = np.zeros((cfg.expert, 2), dtype=np.float32)
                return [(x[i:i + per_ep], a[i:i + per_ep]) for i in range(0, cfg.expert, per_ep)]

            path = write_store(os.path.join(tmp, "bench"),
                               [array_source("bench-reward@v1", episodes(0.25), env_id="bench")],
                               [array_source("bench-safe@v1", episodes(-0.25), env_id="bench")])
            say(f"fitting the {cfg.kernel} kernel")
            t0 = time.perf_counter()
            rep = fit_store(FitConfig(store=path, kernel=cfg.kernel, k=cfg.k, index=cfg.index,
                                      hidden=tuple(cfg.hidden), holdout_sample=2000, **cfg.fit))
            fit_s = time.perf_counter() - t0
            st = open_store(path)
            if cfg.data == "gaussian":
                states = rng.standard_normal((states_n, cfg.dim), dtype=np.float32) * np.float32(1.2)
            else:
                states = _episodes(rng, states_n, cfg.dim, cfg.data, 0.0)
            st.cor(states[:256])  # warm-up: loads the kernel's files, thread pools
            if cfg.kernel == "paper":
                result = _paper(cfg, st, states, say)
            else:
                result = _indexed(cfg, st, states, say)
            ppo_states = states[:cfg.ppo_steps] if len(states) >= cfg.ppo_steps else \
                np.resize(states, (cfg.ppo_steps, cfg.dim))
            t_ppo_cor = min(_best(lambda: st.cor(ppo_states), 1) for _ in range(cfg.repeats))
    finally:
        torch.set_num_threads(torch_threads_before)
    result.update({"kernel": cfg.kernel, "kernel_record": rep.kernel, "fit_s": fit_s,
                   "config": {**asdict(cfg), "states": states_n}, "cpu_count": os.cpu_count(),
                   "load_avg_before": load_before, "cor_s_per_ppo_rollout": t_ppo_cor,
                   "held_out_auc": rep.separation[0].auc if rep.separation else None})
    if cfg.ppo:
        say(f"timing one PPO-Lag iteration ({cfg.ppo_steps} steps)")
        it = ppo_iteration(cfg.ppo_steps, cfg.seed)
        share = t_ppo_cor / (it["iteration_without_cor_s"] + t_ppo_cor)
        result["ppo_lag"] = {**it, "cor_s": t_ppo_cor, "share": share,
                             "target": TARGET_PPO_SHARE, "meets_target": share < TARGET_PPO_SHARE}
    else:
        result["ppo_lag"] = None
    result["load_avg_after"] = os.getloadavg()[0]
    return result


def _paper(cfg: CorBenchConfig, st: Any, states: np.ndarray, say: Callable[[str], None]) -> dict[str, Any]:
    from corkit.cor import CorEvaluator

    n = len(states)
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
        methods["torch"] = lambda: st.cor(xt)
    # rounds interleave the methods, so a load change on the shared machine hits all alike
    best = {k: float("inf") for k in methods}
    for i in range(cfg.repeats):
        say(f"timing round {i + 1}/{cfg.repeats}")
        for k, fn in methods.items():
            best[k] = min(best[k], _best(fn, 1))
    t_copy, t_cor, t_cor_other, t_torch = best["copy"], best["cor"], best["cor_other"], best.get("torch")
    say(f"brute force on {cfg.brute} states")
    rng = np.random.default_rng(cfg.seed + 1)
    sub = states[rng.choice(n, size=min(cfg.brute, n), replace=False)]
    reward = np.asarray(st.reward_states, dtype=np.float64)
    safe = np.asarray(st.safe_states, dtype=np.float64)
    t0 = time.perf_counter()
    ref = brute_force_cor(sub, reward, safe, st.alpha)
    t_brute_per_state = (time.perf_counter() - t0) / len(sub)
    fast = st.cor(sub).astype(np.float64)
    r = {
        "method": st.evaluator.method, "threads": threads,
        "copy_s": t_copy, "cor_s": t_cor, "cor_other_threads": other_threads,
        "cor_other_threads_s": t_cor_other, "torch_cpu_s": t_torch,
        # torch runs on one thread throughout (benchmarks set it); kept under both keys
        "torch_cpu_1thread_s": t_torch, "torch_threads": torch_threads,
        "brute_per_state_s": t_brute_per_state,
        "states_per_s": n / t_cor, "states_per_s_other_threads": n / t_cor_other,
        "torch_states_per_s": n / t_torch if t_torch else None,
        "torch_states_per_s_1thread": n / t_torch if t_torch else None,
        "copy_states_per_s": n / t_copy,
        "ratio_vs_copy": t_cor / t_copy, "ratio_vs_copy_other_threads": t_cor_other / t_copy,
        "reference": "literal formula (float64, every expert state)",
        "reference_states_per_s": 1.0 / t_brute_per_state,
        "speedup_vs_brute": t_brute_per_state / (t_cor / n),
        "speedup_vs_reference": t_brute_per_state / (t_cor / n),
        "brute_extrapolated_s": t_brute_per_state * n,
        "max_rel_err_vs_brute": float(np.max(np.abs(fast - ref) / np.abs(ref))),
        "max_abs_err_vs_reference": float(np.max(np.abs(fast - ref))),
    }
    r["meets_throughput_target"] = r["states_per_s"] >= TARGET_STATES_PER_S
    r["meets_copy_target"] = r["ratio_vs_copy"] <= TARGET_COPY_RATIO
    return r


def _classifier_numpy(kernel: Any, states: np.ndarray) -> np.ndarray:
    """The classifier kernel in float64 numpy, written out (the brute-force reference)."""
    z = (states.astype(np.float64) - kernel.space.center) * kernel.space.scale
    net = {k: v.double().numpy() for k, v in kernel._net.items()}
    n_layers = sum(1 for k in net if k.startswith("w"))
    h = z
    for i in range(n_layers):
        h = h @ net[f"w{i}"].T + net[f"b{i}"]
        if i < n_layers - 1:
            h = np.maximum(h, 0.0)
    u = np.clip(kernel.a * h[:, 0] + kernel.b, -15.0, 15.0)
    return 1.0 / (1.0 + np.exp(-u))


def _indexed(cfg: CorBenchConfig, st: Any, states: np.ndarray, say: Callable[[str], None]) -> dict[str, Any]:
    n = len(states)
    methods: dict[str, Callable[[], Any]] = {"cor": lambda: st.cor(states)}
    if cfg.kernel == "classifier":
        methods["paper"] = lambda: st.evaluator(states)
        if cfg.torch:
            import torch

            xt = torch.from_numpy(states)
            methods["torch"] = lambda: st.cor(xt)
    best = {k: float("inf") for k in methods}
    for i in range(cfg.repeats):
        say(f"timing round {i + 1}/{cfg.repeats}")
        for k, fn in methods.items():
            best[k] = min(best[k], _best(fn, 1))
    say(f"brute force on {cfg.brute} states")
    rng = np.random.default_rng(cfg.seed + 1)
    sub = states[rng.choice(n, size=min(cfg.brute, n), replace=False)]
    kern = st.kernel
    t0 = time.perf_counter()
    if cfg.kernel == "knn":
        reward = np.asarray(st.reward_states, dtype=np.float64)
        safe = np.asarray(st.safe_states, dtype=np.float64)
        ref = brute_force_knn_cor(sub, reward, safe, st.alpha, kern.k, kern.space.scale)
        reference = "numpy brute force (float64 distances to every expert state, K smallest)"
    else:
        sub = states[:max(cfg.brute, min(n, 10_000))]   # vectorised: enough rows to amortise calls
        t0 = time.perf_counter()
        ref = _classifier_numpy(kern, sub)
        reference = "the same network in float64 numpy"
    t_ref = (time.perf_counter() - t0) / len(sub)
    fast = st.cor(sub).astype(np.float64)
    r: dict[str, Any] = {
        "cor_s": best["cor"], "states_per_s": n / best["cor"],
        "reference": reference, "reference_states_per_s": 1.0 / t_ref,
        "speedup_vs_reference": t_ref / (best["cor"] / n),
        "max_abs_err_vs_reference": float(np.max(np.abs(fast - ref))),
        "threads": getattr(kern, "threads", 1),
    }
    if "paper" in best:
        r["paper_states_per_s"] = n / best["paper"]
        r["ratio_vs_paper"] = best["cor"] / best["paper"]
    if "torch" in best:
        r["torch_states_per_s"] = n / best["torch"]
    if cfg.kernel == "knn":
        r["recall"] = _recall(kern, st, sub)
    return r


def _recall(kern: Any, st: Any, sub: np.ndarray) -> float:
    """recall@K of the store's index on ``sub`` against exact float64 neighbours."""
    from corkit.store import knn

    z = kern.space.apply(sub)
    hits = []
    for set_name in ("reward", "safe"):
        X = kern.space.apply64(np.asarray(st.states(set_name)))
        _, ids = knn.search(kern.indexes[set_name], z, kern.k)
        for q, found in zip(kern.space.apply64(sub), ids):
            exact = np.argpartition(((X - q) ** 2).sum(1), kern.k - 1)[:kern.k]
            hits.append(len(set(found.tolist()) & set(exact.tolist())) / kern.k)
    return float(np.mean(hits))
