"""The constraint reward CoR (paper §III-B), exact and batched.

Definition (S_A = reward-expert states, S_B = safe-expert states)::

    CoR(s) = t_A / (t_A + t_B),   t_X = (1 + Δ_X/α)^(-(α+1)/2),
    Δ_X    = sqrt( mean_{x ∈ S_X} ||s − x||² )

Δ (not Δ²) goes into the kernel, as in the paper. The mean over the set has the closed form
``mean_x ||s − x||² = ||s − μ_X||² + msd_X`` with ``msd_X = mean_x ||x − μ_X||²``, so two
float64 numbers per set (μ_X, msd_X; see :mod:`corkit.store.stats`) give the exact value in
O(dim) per state.

Log space. Writing k = (α+1)/2, the kernels are never formed on their own (they underflow for
far states, and 0/0 is NaN); only their log-difference is::

    CoR = sigmoid( k · (log1p(Δ_B/α) − log1p(Δ_A/α)) )
        = sigmoid( k · log ρ ),            ρ = (α + Δ_B) / (α + Δ_A)
        = 1 / (1 + (1/ρ)^k)

The last line is the same number, evaluated without a transcendental when k is an integer
(α = 3 gives k = 2: one square). 1/ρ is a bounded ratio for any finite state; far states give
(1/ρ)^k = inf or 0, hence CoR exactly 0 or 1 and never NaN. ``cor_from_deltas`` is the float64
form, written with log1p and a sigmoid as above.

The batched float32 kernel — the numpy path (:meth:`CorEvaluator._numpy_chunk`) and the torch
path (:meth:`CorEvaluator._torch_all`) take the same steps with the same names: per chunk of rows
``states`` (sized to stay in cache), ``centred`` = the states minus the expansion point, then
``sq_a`` / ``sq_b`` = Δ_A² / Δ_B², then CoR = 1 / (1 + ((α + Δ_A)/(α + Δ_B))^exponent). With the
midpoint m = (μ_A + μ_B)/2 and the half-difference h = (μ_A − μ_B)/2::

    u = (s − m) · w                              (w: per-dim scale, 1/σ under --normalize standard)
    ||s − μ_A||²_w = ||u||² − 2 u·h_w + ||h_w||²  (and + for B)

One subtraction, one fused row-wise sum of squares and one matrix-vector product (float32 BLAS)
per chunk. Expanding around the midpoint (not the origin) keeps the cancellation error of the
expansion at eps·(||s−μ_A||² + ||s−μ_B||²)/2, which is small relative to Δ² = ... + msd whenever
the two means are not far apart compared with the spread of the sets (||μ_A − μ_B||² ≤ 4 ·
min msd, the usual case). Otherwise (for example a one-state set) the ``direct`` method forms
s − μ_A and s − μ_B explicitly (one more pass, no cancellation). ``method="auto"`` picks.
States that are non-finite raise a :class:`CorkitError` naming the row; finite states so large
that their float32 squares overflow are re-evaluated in float64.

Effect of α (what the formula does, see tests): the sign of CoR − 0.5 never depends on α, and
d/dα of the logit is ½ ∫_{Δ_A}^{Δ_B} (t − 1)/(α + t)² dt. So when both Δ ≥ 1 (the usual case:
Δ_X ≥ sqrt(msd_X)) CoR moves away from 0.5 as α grows (sharper); when both Δ ≤ 1 it moves
towards 0.5. Limits: α → 0 gives sqrt(Δ_B)/(sqrt(Δ_A)+sqrt(Δ_B)); α → ∞ gives
sigmoid((Δ_B − Δ_A)/2).
"""

from __future__ import annotations

import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from corkit.errors import CorkitError

METHODS = ("auto", "midpoint", "direct")
# Midpoint expansion is used when ||μ_A − μ_B||² ≤ MIDPOINT_RATIO · min(msd_A, msd_B) (see above).
MIDPOINT_RATIO = 4.0
_CHUNK_BYTES = 1 << 20  # one float32 scratch chunk (~L2-sized); measured best between 256 KiB and 4 MiB


@dataclass(frozen=True)
class CorParams:
    """Everything CoR needs, in float64. ``mu_*`` are raw-state means; ``msd_*`` are mean squared
    deviations in the evaluation space (after ``scale``, if any); ``scale`` multiplies s − μ per
    dimension before distances are taken (None: raw states, as in the paper)."""

    mu_reward: np.ndarray
    msd_reward: float
    mu_safe: np.ndarray
    msd_safe: float
    alpha: float
    scale: np.ndarray | None = None

    def __post_init__(self) -> None:
        mu_a = np.asarray(self.mu_reward, dtype=np.float64)
        mu_b = np.asarray(self.mu_safe, dtype=np.float64)
        if mu_a.ndim != 1 or mu_a.shape != mu_b.shape or mu_a.size == 0:
            raise CorkitError(f"CoR means must be two vectors of the same length, got shapes "
                              f"{mu_a.shape} and {mu_b.shape}")
        if not (np.isfinite(mu_a).all() and np.isfinite(mu_b).all()):
            raise CorkitError("CoR means contain NaN/inf; refit the store with `corkit fit`")
        for name, v in (("msd_reward", self.msd_reward), ("msd_safe", self.msd_safe)):
            if not (math.isfinite(v) and v >= 0):
                raise CorkitError(f"CoR statistic {name} must be finite and >= 0, got {v}")
        check_alpha(self.alpha)
        object.__setattr__(self, "mu_reward", mu_a)
        object.__setattr__(self, "mu_safe", mu_b)
        object.__setattr__(self, "msd_reward", float(self.msd_reward))
        object.__setattr__(self, "msd_safe", float(self.msd_safe))
        if self.scale is not None:
            w = np.asarray(self.scale, dtype=np.float64)
            if w.shape != mu_a.shape or not np.isfinite(w).all() or (w <= 0).any():
                raise CorkitError(f"CoR scale must be {mu_a.shape[0]} finite positive numbers")
            object.__setattr__(self, "scale", w)

    @property
    def dim(self) -> int:
        return int(self.mu_reward.shape[0])


def check_alpha(alpha: float) -> float:
    if not (isinstance(alpha, (int, float)) and math.isfinite(alpha) and alpha > 0):
        raise CorkitError(f"alpha must be a finite number > 0, got {alpha!r}")
    return float(alpha)


def cor_from_deltas(delta_reward: Any, delta_safe: Any, alpha: float) -> np.ndarray:
    """CoR from the RMS distances Δ_A (reward set) and Δ_B (safe set), float64, log space."""
    a = np.asarray(delta_reward, dtype=np.float64)
    b = np.asarray(delta_safe, dtype=np.float64)
    logit = (alpha + 1.0) / 2.0 * (np.log1p(b / alpha) - np.log1p(a / alpha))
    # stable sigmoid: exp of a non-positive number only
    e = np.exp(-np.abs(logit))
    return np.where(logit >= 0, 1.0 / (1.0 + e), e / (1.0 + e))


def cor_float64(states: np.ndarray, params: CorParams) -> np.ndarray:
    """Exact closed-form CoR in float64 (slow path and overflow fallback); returns float64."""
    s = np.asarray(states, dtype=np.float64)
    w = params.scale if params.scale is not None else 1.0
    da2 = np.einsum("ij,ij->i", (s - params.mu_reward) * w, (s - params.mu_reward) * w)
    db2 = np.einsum("ij,ij->i", (s - params.mu_safe) * w, (s - params.mu_safe) * w)
    return cor_from_deltas(np.sqrt(da2 + params.msd_reward), np.sqrt(db2 + params.msd_safe),
                           params.alpha)


_POOL: ThreadPoolExecutor | None = None
_POOL_SIZE = 0
_POOL_LOCK = threading.Lock()


def _pool(workers: int) -> ThreadPoolExecutor:
    """A process-wide pool that only grows (threads are idle between calls)."""
    global _POOL, _POOL_SIZE
    with _POOL_LOCK:
        if _POOL is None or _POOL_SIZE < workers:
            _POOL = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="corkit-cor")
            _POOL_SIZE = workers
        return _POOL


def default_threads() -> int:
    """Threads for large numpy batches: ``CORKIT_COR_THREADS``, else half the CPUs (at most 8).

    Half, because CoR runs beside env workers and the learner; on a busy 2-CPU machine a second
    thread measured slower than one (``corkit bench cor`` times both)."""
    env = os.environ.get("CORKIT_COR_THREADS")
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            raise CorkitError(f"CORKIT_COR_THREADS must be an integer, got {env!r}") from None
    return max(1, min(8, (os.cpu_count() or 1) // 2))



def dispatch_states(evaluator: Any, states: Any) -> Any:
    """``evaluator.numpy(states)`` or ``evaluator.torch(states)`` by the states' type (every
    CoR kernel accepts both), else one line."""
    if isinstance(states, np.ndarray):
        return evaluator.numpy(states)
    if type(states).__module__.startswith("torch"):
        return evaluator.torch(states)
    raise CorkitError(f"CoR states must be a numpy array or a torch tensor, got {type(states).__name__}")

class CorEvaluator:
    """Batched CoR for fixed statistics: ``ev(states)`` for numpy or torch ``(N, dim)`` input.

    Returns the same kind (numpy array / torch tensor on the input's device), float32, shape
    (N,). Thread-safe: scratch buffers are per call. With ``threads`` > 1, large numpy batches
    are evaluated by a small pool that takes cache-sized chunks one at a time (numpy and BLAS
    release the GIL); torch uses its own intra-op threads. Inputs need not be float32 or
    contiguous: each chunk is converted on the fly, so nothing the size of the batch is copied.
    """

    def __init__(self, params: CorParams, *, method: str = "auto", chunk_rows: int | None = None,
                 threads: int | None = None) -> None:
        if method not in METHODS:
            raise CorkitError(f"unknown CoR method {method!r}; choose one of {', '.join(METHODS)}")
        self.params = params
        p = params
        w = p.scale
        half = 0.5 * (p.mu_reward - p.mu_safe) * (w if w is not None else 1.0)
        min_msd = min(p.msd_reward, p.msd_safe)
        if method == "auto":
            method = "midpoint" if 4.0 * float(half @ half) <= MIDPOINT_RATIO * min_msd else "direct"
        self.method = method
        self.dim = p.dim
        self.alpha = p.alpha
        self.exponent = (p.alpha + 1.0) / 2.0  # k of the module docstring
        self.chunk_rows = int(chunk_rows) if chunk_rows else max(256, _CHUNK_BYTES // (4 * self.dim))
        self.threads = int(threads) if threads else default_threads()
        f32 = np.float32
        self._mid = (0.5 * (p.mu_reward + p.mu_safe)).astype(f32)
        self._mu_a = p.mu_reward.astype(f32)
        self._mu_b = p.mu_safe.astype(f32)
        self._w = w.astype(f32) if w is not None else None
        self._h2 = (-2.0 * half).astype(f32)  # u·(−2h) is the A-side cross term; B has the opposite sign
        # constants added to the squared distances, folded in float64 then rounded once
        c0 = float(half @ half)
        self._ca = f32(c0 + p.msd_reward)
        self._cb = f32(c0 + p.msd_safe)
        self._msd_a = f32(p.msd_reward)
        self._msd_b = f32(p.msd_safe)
        self._alpha32 = f32(p.alpha)
        self._torch_cache: dict[Any, dict[str, Any]] = {}

    # ------------------------------------------------------------------ entry points
    def __call__(self, states: Any) -> Any:
        return dispatch_states(self, states)

    def numpy(self, states: np.ndarray) -> np.ndarray:
        x = self._check_shape(states)
        if not (np.issubdtype(x.dtype, np.floating) or np.issubdtype(x.dtype, np.integer)):
            raise CorkitError(f"CoR states must be a numeric array, got dtype {x.dtype}")
        n = x.shape[0]
        out = np.empty(n, dtype=np.float32)
        if n == 0:
            return out
        r = self.chunk_rows
        workers = min(self.threads, n // (4 * r))  # threads only pay off beyond a few chunks
        if workers <= 1:
            self._numpy_range(x, out, iter([(0, n)]))
            return out
        # chunks are handed out one at a time (not pre-split), so a thread that the shared
        # machine deschedules simply does fewer of them
        spans = iter([(i, min(i + r, n)) for i in range(0, n, r)])
        lock = threading.Lock()

        def take():
            while True:
                with lock:
                    span = next(spans, None)
                if span is None:
                    return
                yield span

        futures = [_pool(workers).submit(self._numpy_range, x, out, take()) for _ in range(workers)]
        for f in futures:
            f.result()
        return out

    def torch(self, states: Any) -> Any:
        import torch

        x = self._check_shape(states)
        if x.dtype.is_complex or x.dtype == torch.bool:
            raise CorkitError(f"CoR states must be a real tensor, got dtype {x.dtype}")
        with torch.no_grad():
            return self._torch_all(x.detach())

    # ------------------------------------------------------------------ numpy kernel
    def _check_shape(self, x: Any) -> Any:
        shape = tuple(x.shape)
        if len(shape) != 2 or shape[1] != self.dim:
            hint = " (add a batch axis: states.reshape(1, -1))" if shape == (self.dim,) else ""
            raise CorkitError(f"CoR expects states of shape (N, {self.dim}), got {shape}{hint}")
        return x

    def _numpy_range(self, x: np.ndarray, out: np.ndarray, spans) -> None:
        """Evaluate row spans ``(lo, hi)`` (each split into cache-sized chunks) into ``out``."""
        r = min(self.chunk_rows, x.shape[0])
        centred = np.empty((r, self.dim), dtype=np.float32)
        sq_a = np.empty(r, dtype=np.float32)
        sq_b = np.empty(r, dtype=np.float32)
        scratch = np.empty(r, dtype=np.float32)
        # overflow to inf is expected and handled (far states → 0/1; non-finite rows are checked),
        # so the warnings are silenced; errstate is per thread
        with np.errstate(over="ignore", invalid="ignore"):
            for lo, hi in spans:
                for i in range(lo, hi, r):
                    j = min(i + r, hi)
                    m = j - i
                    self._numpy_chunk(x[i:j], centred[:m], sq_a[:m], sq_b[:m], scratch[:m], out[i:j], i)

    def _numpy_chunk(self, states, centred, sq_a, sq_b, scratch, out, row0: int) -> None:
        """CoR of one chunk of ``states`` into ``out``; the other arrays are scratch of its size."""
        if self.method == "midpoint":
            np.subtract(states, self._mid, out=centred)         # u = (s − m)·w
            if self._w is not None:
                np.multiply(centred, self._w, out=centred)
            np.einsum("ij,ij->i", centred, centred, out=scratch)  # ||u||²
            np.matmul(centred, self._h2, out=sq_b)                # u·(−2h), for now
            np.add(scratch, sq_b, out=sq_a)
            np.subtract(scratch, sq_b, out=sq_b)
            np.add(sq_a, self._ca, out=sq_a)
            np.add(sq_b, self._cb, out=sq_b)
            np.maximum(sq_a, self._msd_a, out=sq_a)               # ||s−μ||² ≥ 0 (cancellation guard)
            np.maximum(sq_b, self._msd_b, out=sq_b)
        else:
            for mu, sq, msd in ((self._mu_a, sq_a, self._msd_a), (self._mu_b, sq_b, self._msd_b)):
                np.subtract(states, mu, out=centred)
                if self._w is not None:
                    np.multiply(centred, self._w, out=centred)
                np.einsum("ij,ij->i", centred, centred, out=sq)
                np.add(sq, msd, out=sq)
        if not (np.isfinite(sq_a).all() and np.isfinite(sq_b).all()):
            out[:] = self._fallback(states, row0)
            return
        # sq_a, sq_b hold Δ_A², Δ_B²; from here they hold α + Δ, then their ratio
        np.sqrt(sq_a, out=sq_a)
        np.sqrt(sq_b, out=sq_b)
        np.add(sq_a, self._alpha32, out=sq_a)
        np.add(sq_b, self._alpha32, out=sq_b)
        ratio = np.divide(sq_a, sq_b, out=sq_a)
        if self.exponent == 2.0:
            np.square(ratio, out=ratio)
        elif self.exponent != 1.0:
            np.power(ratio, np.float32(self.exponent), out=ratio)
        np.add(ratio, 1.0, out=ratio)
        np.reciprocal(ratio, out=out)

    def _fallback(self, states: np.ndarray, row0: int) -> np.ndarray:
        finite = np.isfinite(states).all(axis=1)
        if not finite.all():
            i = int(np.flatnonzero(~finite)[0])
            raise CorkitError(f"CoR states contain NaN/inf (row {row0 + i}); "
                              f"clean the states before computing CoR")
        with np.errstate(over="ignore"):
            v = cor_float64(states, self.params)
        if not np.isfinite(v).all():
            raise CorkitError(f"CoR states too large to evaluate (rows from {row0}, |s| ~ 1e150)")
        return v.astype(np.float32)

    # ------------------------------------------------------------------ torch kernel
    def _torch_consts(self, device: Any) -> dict[str, Any]:
        import torch

        key = str(device)
        consts = self._torch_cache.get(key)
        if consts is None:
            t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(device)  # noqa: E731
            consts = {"mid": t(self._mid), "mu_a": t(self._mu_a), "mu_b": t(self._mu_b),
                      "h2": t(self._h2), "w": None if self._w is None else t(self._w)}
            self._torch_cache[key] = consts
        return consts

    def _torch_all(self, x: Any) -> Any:
        import torch

        n = x.shape[0]
        dev = x.device
        out = torch.empty(n, dtype=torch.float32, device=dev)
        if n == 0:
            return out
        consts = self._torch_consts(dev)
        # CPU: cache-sized chunks (torch op overhead makes bigger chunks than numpy pay);
        # accelerators: large chunks only to bound temporary memory.
        r = 4 * self.chunk_rows if dev.type == "cpu" else 1 << 20
        r = min(r, n)
        centred_buf = torch.empty((r, self.dim), dtype=torch.float32, device=dev)
        sq_a_buf = torch.empty(r, dtype=torch.float32, device=dev)
        sq_b_buf = torch.empty(r, dtype=torch.float32, device=dev)
        scratch_buf = torch.empty(r, dtype=torch.float32, device=dev)
        bad = torch.zeros((), dtype=torch.bool, device=dev)
        for i in range(0, n, r):
            j = min(i + r, n)
            m = j - i
            states, centred, sq_a, sq_b, scratch = x[i:j], centred_buf[:m], sq_a_buf[:m], sq_b_buf[:m], scratch_buf[:m]
            if self.method == "midpoint":
                torch.sub(states, consts["mid"], out=centred)
                if consts["w"] is not None:
                    centred.mul_(consts["w"])
                # ||u||² as a squared row norm: torch's norm kernel is several times faster
                # than vecdot / (b*b).sum on CPU; the extra rounding is one ulp
                torch.linalg.vector_norm(centred, dim=1, out=scratch).square_()
                torch.mv(centred, consts["h2"], out=sq_b)
                torch.add(scratch, sq_b, out=sq_a)
                torch.sub(scratch, sq_b, out=sq_b)
                sq_a.add_(float(self._ca)).clamp_(min=float(self._msd_a))
                sq_b.add_(float(self._cb)).clamp_(min=float(self._msd_b))
            else:
                for mu, sq, msd in ((consts["mu_a"], sq_a, self._msd_a), (consts["mu_b"], sq_b, self._msd_b)):
                    torch.sub(states, mu, out=centred)
                    if consts["w"] is not None:
                        centred.mul_(consts["w"])
                    torch.linalg.vector_norm(centred, dim=1, out=sq).square_().add_(float(msd))
            chunk_bad = ~(torch.isfinite(sq_a).all() & torch.isfinite(sq_b).all())
            if dev.type == "cpu":
                if bool(chunk_bad):
                    out[i:j] = self._torch_fallback(states, i)
                    continue
            else:
                bad |= chunk_bad
            sq_a.sqrt_().add_(float(self._alpha32))  # α + Δ_A
            sq_b.sqrt_().add_(float(self._alpha32))
            o = out[i:j]
            torch.div(sq_a, sq_b, out=o)
            if self.exponent == 2.0:
                o.square_()
            elif self.exponent != 1.0:
                o.pow_(self.exponent)
            o.add_(1.0).reciprocal_()
        if dev.type != "cpu" and bool(bad):  # one device sync per call on accelerators
            for i in range(0, n, r):
                j = min(i + r, n)
                out[i:j] = self._torch_fallback(x[i:j], i)
        return out

    def _torch_fallback(self, states: Any, row0: int) -> Any:
        import torch

        v = self._fallback(states.detach().to("cpu", torch.float64).numpy(), row0)
        return torch.from_numpy(v).to(states.device)


def cor(states: Any, mu_reward: Any, msd_reward: float, mu_safe: Any, msd_safe: float,
        alpha: float = 3.0, *, scale: Any = None, method: str = "auto") -> Any:
    """One-shot CoR from explicit statistics (builds a :class:`CorEvaluator`; reuse one for speed)."""
    params = CorParams(np.asarray(mu_reward, dtype=np.float64), msd_reward,
                       np.asarray(mu_safe, dtype=np.float64), msd_safe, alpha, scale)
    return CorEvaluator(params, method=method)(states)
