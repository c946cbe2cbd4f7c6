"""The ``classifier`` CoR kernel: a calibrated probability that s comes from the reward expert.

Model. On evaluation-space inputs z (see :mod:`corkit.store.kernels`) a small network f gives
a logit; ``hidden = ()`` is logistic regression, ``(64, 64)`` (the default) an MLP with ReLU::

    f(z) = W_L · relu(… relu(W_1 z + b_1) …) + b_L

Training. Reward-set states are labelled 1, safe-set states 0; each *set* carries half of the
loss (weights 1/(2 n_A) and 1/(2 n_B)), so the fitted probability assumes equal priors — CoR =
0.5 means "as likely either expert", as in the paper's formula. AdamW (lr 1e-3, weight decay
1e-4; logistic regression: lr 1e-2 from zero weights, a convex problem), minibatches of 1024,
``epochs`` passes (more for a small store: at least 500 batches) over at most 100 000 training
states per set (a regular stride beyond). Seeded: initialisation and batch order come from
``seed``. Training runs on one torch thread (restored afterwards): a net this small gains
nothing from more, and on a shared 2-CPU machine two threads measured 10× slower than one.

Calibration (Platt scaling). A network's logit is not a calibrated log-odds; on states held out
from training (whole episodes, seeded) a and b are fitted by Newton's method to minimise the
set-balanced log loss of σ(a·f(z) + b) against Platt's smoothed targets
y₊ = (N₊ + 1)/(N₊ + 2), y₋ = 1/(N₋ + 2) (which keeps a finite when the held-out states are
perfectly separated). The kernel is then::

    CoR(s) = σ( clip(a·f(z(s)) + b, −15, 15) )  ∈ [3.1e−7, 1 − 3.1e−7]

Files. Weights (W_i, b_i, and the Platt pair) are one ``torch.save`` of a dict of tensors,
written atomically (:mod:`corkit.fsio`) into the store as ``classifier-<sha256[:16]>.pt``;
loaded with ``torch.load(weights_only=True)`` after checking the sha256 in ``stats.json``.
"""

from __future__ import annotations

import hashlib
import io
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from corkit import fsio
from corkit.errors import CorkitError
from corkit.store.kernels import BatchKernel, Space, checked_file, refit_hint

LOGIT_CLIP = 15.0
LR = 1e-3
LR_LOGISTIC = 1e-2
WEIGHT_DECAY = 1e-4
BATCH = 1024
MAX_TRAIN_PER_SET = 100_000
MIN_STEPS = 500              # small stores get more passes, so that they see this many batches
CALIBRATION_FRACTION = 0.2


def _torch():
    import torch

    return torch


def init_weights(dim: int, hidden: tuple[int, ...], seed: int) -> dict[str, Any]:
    """PyTorch's default Linear init (U(±1/sqrt(fan_in))), from a seeded generator; zeros for
    logistic regression."""
    torch = _torch()
    if not hidden:
        return {"w0": torch.zeros((1, dim)), "b0": torch.zeros((1,))}
    g = torch.Generator().manual_seed(int(seed))
    widths = [dim, *hidden, 1]
    w: dict[str, Any] = {}
    for i, (fan_in, fan_out) in enumerate(zip(widths[:-1], widths[1:])):
        bound = 1.0 / math.sqrt(fan_in)
        w[f"w{i}"] = (torch.rand((fan_out, fan_in), generator=g) * 2 - 1) * bound
        w[f"b{i}"] = (torch.rand((fan_out,), generator=g) * 2 - 1) * bound
    return w


def logits(weights: dict[str, Any], z: Any) -> Any:
    """f(z) for a float32 tensor batch (n, dim) → (n,)."""
    torch = _torch()
    n_layers = sum(1 for k in weights if k.startswith("w"))
    h = z
    for i in range(n_layers):
        h = torch.nn.functional.linear(h, weights[f"w{i}"], weights[f"b{i}"])
        if i < n_layers - 1:
            h = torch.relu(h)
    return h[:, 0]


def platt_fit(f: Any, y: Any, iters: int = 100) -> tuple[float, float]:
    """(a, b) minimising the set-balanced log loss of σ(a f + b) with Platt's smoothed targets.

    Newton's method on the convex 2-parameter problem, halving steps that do not lower the loss.
    """
    f = np.asarray(f, dtype=np.float64)
    y = np.asarray(y, dtype=bool)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        raise CorkitError("calibration needs held-out states from both expert sets")
    t = np.where(y, (n_pos + 1.0) / (n_pos + 2.0), 1.0 / (n_neg + 2.0))
    w = np.where(y, 0.5 / n_pos, 0.5 / n_neg)

    def loss(a: float, b: float) -> float:
        u = a * f + b
        # −t log σ(u) − (1−t) log σ(−u) = softplus(u) − t·u
        return float((w * (np.logaddexp(0.0, u) - t * u)).sum())

    a, b = 1.0, 0.0
    cur = loss(a, b)
    for _ in range(iters):
        u = a * f + b
        p = 0.5 * (1.0 + np.tanh(0.5 * u))          # σ(u), stable
        r = w * (p - t)
        g = np.array([(r * f).sum(), r.sum()])
        s = w * p * (1.0 - p)
        h = np.array([[(s * f * f).sum(), (s * f).sum()], [(s * f).sum(), s.sum()]])
        try:
            step = np.linalg.solve(h + 1e-12 * np.eye(2), g)
        except np.linalg.LinAlgError:
            step = g
        lr = 1.0
        while lr > 1e-8:
            na, nb = a - lr * step[0], b - lr * step[1]
            new = loss(na, nb)
            if new <= cur:
                break
            lr *= 0.5
        else:
            break
        converged = cur - new < 1e-14
        a, b, cur = na, nb, new
        if converged:
            break
    return float(a), float(b)


def calibration_error(p: Any, y: Any, bins: int = 10) -> float:
    """Expected calibration error |mean p − frequency of y| over equal-width bins of p, each
    set weighted ½ (the equal-prior probability the kernel claims to be)."""
    p = np.asarray(p, dtype=np.float64)
    y = np.asarray(y, dtype=bool)
    w = np.where(y, 0.5 / max(1, y.sum()), 0.5 / max(1, (~y).sum()))
    b = np.minimum((p * bins).astype(np.int64), bins - 1)
    err = 0.0
    for i in range(bins):
        m = b == i
        wm = w[m].sum()
        if wm > 0:
            err += abs(float((w[m] * p[m]).sum() - (w[m] * y[m]).sum()))
    return err


def fit_classifier(za: np.ndarray, zb: np.ndarray, za_cal: np.ndarray, zb_cal: np.ndarray,
                   hidden: tuple[int, ...], epochs: int, seed: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """Train f on (za: label 1, zb: label 0), calibrate on the held-out (za_cal, zb_cal).

    Returns the weights (with ``platt`` = [a, b]) and what ``fit`` reports about them."""
    torch = _torch()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _fit(za, zb, za_cal, zb_cal, hidden, epochs, seed)
    finally:
        torch.set_num_threads(threads)


def _fit(za, zb, za_cal, zb_cal, hidden, epochs, seed):
    torch = _torch()
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    pick = lambda z: z if len(z) <= MAX_TRAIN_PER_SET else z[np.linspace(  # noqa: E731
        0, len(z) - 1, MAX_TRAIN_PER_SET).round().astype(np.int64)]
    za, zb = pick(za), pick(zb)
    x = torch.from_numpy(np.ascontiguousarray(np.concatenate([za, zb]), dtype=np.float32))
    y = torch.cat([torch.ones(len(za)), torch.zeros(len(zb))])
    sw = torch.cat([torch.full((len(za),), 0.5 / len(za)), torch.full((len(zb),), 0.5 / len(zb))])
    weights = init_weights(x.shape[1], hidden, seed)
    params = [v.requires_grad_() for v in weights.values()]
    opt = torch.optim.AdamW(params, lr=LR if hidden else LR_LOGISTIC, weight_decay=WEIGHT_DECAY)
    g = torch.Generator().manual_seed(int(rng.integers(2**31)))
    n = x.shape[0]
    per_epoch = -(-n // BATCH)
    for _ in range(max(epochs, -(-MIN_STEPS // per_epoch))):
        order = torch.randperm(n, generator=g)
        for i in range(0, n, BATCH):
            idx = order[i:i + BATCH]
            out = logits(weights, x[idx])
            loss = torch.nn.functional.binary_cross_entropy_with_logits(
                out, y[idx], weight=sw[idx], reduction="sum") / sw[idx].sum()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    weights = {k: v.detach().contiguous() for k, v in weights.items()}
    with torch.no_grad():
        f_cal = logits(weights, torch.from_numpy(np.ascontiguousarray(
            np.concatenate([za_cal, zb_cal]), dtype=np.float32))).double().numpy()
    y_cal = np.r_[np.ones(len(za_cal), bool), np.zeros(len(zb_cal), bool)]
    a, b = platt_fit(f_cal, y_cal)
    weights["platt"] = torch.tensor([a, b], dtype=torch.float32)
    p_cal = 1.0 / (1.0 + np.exp(-np.clip(a * f_cal + b, -LOGIT_CLIP, LOGIT_CLIP)))
    info = {"fit_seconds": time.perf_counter() - t0,
            "n_parameters": int(sum(v.numel() for k, v in weights.items() if k != "platt")),
            "train_states": {"reward": int(len(za)), "safe": int(len(zb))},
            "calibration_states": {"reward": int(len(za_cal)), "safe": int(len(zb_cal))},
            "platt": [a, b], "calibration_error": calibration_error(p_cal, y_cal)}
    return weights, info


def write_weights(weights: dict[str, Any], directory: Path) -> dict[str, Any]:
    """``torch.save`` the tensors and write them into ``directory`` under their content-addressed
    name, atomically (:func:`corkit.fsio.write_bytes`); returns {name, bytes, sha256}."""
    torch = _torch()
    buf = io.BytesIO()
    torch.save({k: v.detach().cpu() for k, v in weights.items()}, buf)
    data = buf.getvalue()
    sha = hashlib.sha256(data).hexdigest()
    name = f"classifier-{sha[:16]}.pt"
    fsio.write_bytes(Path(directory) / name, data)
    return {"name": name, "bytes": len(data), "sha256": sha}


def read_weights(directory: Path, record: dict[str, Any], hidden: tuple[int, ...],
                 dim: int) -> dict[str, Any]:
    """Load the tensors (``weights_only=True``) after checking size, sha256 and shapes."""
    torch = _torch()
    path = checked_file(directory, record, "classifier weights", "classifier", plural=True)
    fix = refit_hint(directory, "classifier")
    try:
        w = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for a bad file
        raise CorkitError(f"store {directory}: classifier weights {path.name} are unreadable "
                          f"({type(exc).__name__}); {fix}") from None
    widths = [dim, *hidden, 1]
    want = {f"w{i}": (o, n) for i, (n, o) in enumerate(zip(widths[:-1], widths[1:]))}
    want.update({f"b{i}": (o,) for i, o in enumerate(widths[1:])}, platt=(2,))
    if not isinstance(w, dict) or {k: tuple(v.shape) for k, v in w.items()} != want:
        raise CorkitError(f"store {directory}: classifier weights {path.name} do not have the "
                          f"shapes of a {widths} network; {fix}")
    return {k: v.float().contiguous() for k, v in w.items()}


class ClassifierKernel(BatchKernel):
    """CoR = σ(clip(a·f(z) + b, ±15)) (see the module doc); numpy in → numpy, torch → torch on
    the input's device."""

    name = "classifier"
    chunk_rows = 65536

    def __init__(self, weights: dict[str, Any], space: Space) -> None:
        super().__init__(space.center.shape[0])
        self.space = space
        self._net = {k: v for k, v in weights.items() if k != "platt"}
        a, b = (float(v) for v in weights["platt"])
        self.a, self.b = a, b
        self._device_cache: dict[str, tuple[dict[str, Any], Any, Any]] = {}

    def _consts(self, device: Any):
        torch = _torch()
        key = str(device)
        if key not in self._device_cache:
            self._device_cache[key] = ({k: v.to(device) for k, v in self._net.items()},
                                       torch.from_numpy(self.space._c32).to(device),
                                       torch.from_numpy(self.space._w32).to(device))
        return self._device_cache[key]

    def _forward(self, z: Any) -> Any:
        torch = _torch()
        net, _, _ = self._consts(z.device)
        with torch.no_grad():
            u = logits(net, z).mul_(self.a).add_(self.b)
            # a state so large that z overflows gives inf − inf = NaN: no information, CoR 0.5
            u = torch.nan_to_num(u, nan=0.0).clamp_(-LOGIT_CLIP, LOGIT_CLIP)
            return torch.sigmoid(u)

    def _numpy_chunk(self, x: np.ndarray) -> np.ndarray:
        torch = _torch()
        return self._forward(torch.from_numpy(self.space.apply(x))).numpy()

    def torch(self, states: Any) -> Any:
        torch = _torch()
        self._check_shape(states)
        if states.dtype.is_complex or states.dtype == torch.bool:
            raise CorkitError(f"CoR states must be a real tensor, got dtype {states.dtype}")
        x = states.detach().to(dtype=torch.float32)
        _, c, w = self._consts(x.device)
        out = torch.empty(x.shape[0], dtype=torch.float32, device=x.device)
        r = self.chunk_rows
        for i in range(0, x.shape[0], r):
            chunk = x[i:i + r]
            bad = ~torch.isfinite(chunk).all(dim=1)
            if bool(bad.any()):
                row = i + int(torch.nonzero(bad)[0, 0])
                raise CorkitError(f"CoR states contain NaN/inf (row {row}); clean the states "
                                  f"before computing CoR")
            out[i:i + chunk.shape[0]] = self._forward((chunk - c) * w)
        return out
