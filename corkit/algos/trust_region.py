"""Trust-region machinery shared by TRPO, CPO and TRC.

All three take one step per iteration in the space of flat policy parameters θ:

1. gradients of the surrogate objective ``g`` and of the cost surrogate ``b`` (flat vectors);
2. ``H⁻¹g`` and ``H⁻¹b`` by :func:`conjugate_gradient` (10 iterations), where H is the Hessian
   of the mean KL between the old and the new policy, applied as a Fisher-vector product
   (:func:`fisher_vector_product`, a double backward pass, plus ``damping·v``);
3. a step from the closed-form dual of the linearised problem (:func:`constrained_step`);
4. a backtracking line search (:func:`line_search`, ×0.8) that accepts the first fraction of
   the step whose exact KL ≤ max_kl and whose surrogates behave.

The linearised problem (Achiam et al. 2017, CPO §6): maximise gᵀx subject to
½ xᵀHx ≤ δ and c + bᵀx ≤ 0, where c = J_C(θ) − limit and b = ∇J_C. With q = gᵀH⁻¹g,
r = gᵀH⁻¹b, s = bᵀH⁻¹b its dual is

    min_{λ>0, ν≥0}  (q − 2νr + ν²s) / (2λ) + λδ − νc,     x* = H⁻¹(g − νb) / λ.

Minimising over ν gives ν(λ) = max(0, λc + r)/s and splits λ ≥ 0 into Λa (λc + r > 0, there
the dual is ½(A/λ + Bλ) − rc/s with A = q − r²/s, B = 2δ − c²/s) and Λb (the dual is
½(q/λ + 2δλ)); each is convex in λ, so the projected unconstrained minimisers of the two
pieces are compared. (b is the gradient of the cost itself; the CPO paper's ``(λc − r)`` reads
with the opposite sign convention for b.) The cases, numbered as in the TRC code:

* 3 ``FEASIBLE_INACTIVE`` — c < 0 and B < 0 (or no cost gradient): the whole trust region is
  feasible, so the step is TRPO's ``sqrt(2δ/q)·H⁻¹g``;
* 2 ``FEASIBLE_ACTIVE`` — c < 0, B ≥ 0: the constraint cuts the trust region;
* 1 ``INFEASIBLE`` — c ≥ 0, B ≥ 0: currently infeasible, but feasible points lie in the region;
* 0 ``RECOVERY`` — c ≥ 0, B < 0: no feasible point in the region; step purely down the cost,
  ``−sqrt(2δ/s)·H⁻¹b``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

import torch

from corkit.algos.nets import PolicyChange
from corkit.errors import CorkitError

RECOVERY, INFEASIBLE, FEASIBLE_ACTIVE, FEASIBLE_INACTIVE = 0, 1, 2, 3
CASE_NAMES = {RECOVERY: "recovery", INFEASIBLE: "infeasible", FEASIBLE_ACTIVE: "feasible-active",
              FEASIBLE_INACTIVE: "feasible-inactive"}
_EPS = 1e-8


def flat_params(params: Iterable[torch.nn.Parameter]) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in params])


def set_flat_params(params: Sequence[torch.nn.Parameter], flat: torch.Tensor) -> None:
    offset = 0
    with torch.no_grad():
        for p in params:
            n = p.numel()
            p.copy_(flat[offset:offset + n].view_as(p))
            offset += n
    if offset != flat.numel():
        raise ValueError(f"flat vector has {flat.numel()} entries, parameters need {offset}")


def flat_grad(y: torch.Tensor, params: Sequence[torch.nn.Parameter], retain_graph: bool = False,
              create_graph: bool = False) -> torch.Tensor:
    grads = torch.autograd.grad(y, params, retain_graph=retain_graph or create_graph,
                                create_graph=create_graph, allow_unused=True)
    return torch.cat([(torch.zeros_like(p) if g is None else g).reshape(-1)
                      for g, p in zip(grads, params)])


def conjugate_gradient(matvec: Callable[[torch.Tensor], torch.Tensor], b: torch.Tensor,
                       iters: int = 10, residual_tol: float = 1e-12) -> torch.Tensor:
    """Approximate A⁻¹b for a symmetric positive-definite A given only ``v ↦ Av``.

    It stops early when the residual has shrunk by ``residual_tol`` relative to ‖b‖², so the
    result scales with b: a tiny cost gradient still gives its direction H⁻¹b (an absolute
    tolerance returned exactly 0 for ‖b‖² ≤ 1e-12, and the dual then took the reward step
    while the cost was over the limit instead of the recovery step −sqrt(2δ/s)·H⁻¹b)."""
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rr = torch.dot(r, r)
    tol = residual_tol * float(rr)
    for _ in range(iters):
        if rr <= tol:
            break
        Ap = matvec(p)
        pAp = torch.dot(p, Ap)
        if pAp <= 0:  # not positive definite along p (numerically): keep what we have
            break
        alpha = rr / pAp
        x += alpha * p
        r -= alpha * Ap
        rr_new = torch.dot(r, r)
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


def fisher_vector_product(kl: torch.Tensor, params: Sequence[torch.nn.Parameter],
                          damping: float = 0.01) -> Callable[[torch.Tensor], torch.Tensor]:
    """``v ↦ (∇²KL) v + damping·v`` at the current parameters (KL is 0 there, its Hessian is
    the Fisher information). The KL gradient graph is built once and reused per product."""
    grad_kl = flat_grad(kl, params, create_graph=True)

    def matvec(v: torch.Tensor) -> torch.Tensor:
        hv = flat_grad(torch.dot(grad_kl, v), params, retain_graph=True)
        return hv + damping * v

    return matvec


@dataclass(frozen=True)
class DualSolution:
    case: int
    lam: float  # λ: the trust-region multiplier (0 in recovery)
    nu: float   # ν: the cost-constraint multiplier

    @property
    def case_name(self) -> str:
        return CASE_NAMES[self.case]


def solve_dual(q: float, r: float, s: float, c: float, max_kl: float) -> DualSolution:
    """Closed-form (λ, ν) of the linearised CPO problem; see the module docstring."""
    q, r, s, c, delta = float(q), float(r), float(s), float(c), float(max_kl)
    if not all(math.isfinite(v) for v in (q, r, s, c)):  # a blown-up critic or policy upstream
        raise CorkitError(f"non-finite trust-region quantities (q={q}, r={r}, s={s}, c={c}); training "
                          f"stopped — lower the learning rates or the initial policy std")
    if s <= 0.0 or (s <= _EPS and c < 0):
        # No cost gradient at all (nothing lowers the cost to first order), or a tiny one while
        # feasible (the constraint plane lies far outside the region): take the reward step.
        # A tiny s while infeasible still defines the recovery step −sqrt(2δ/s)·H⁻¹b (its KL is
        # δ whatever the gradient's scale), so that case goes on to the general solution below.
        return DualSolution(FEASIBLE_INACTIVE, math.sqrt(max(q, 0.0) / (2 * delta)), 0.0)
    B = 2 * delta - c * c / s
    if c < 0 and B < 0:
        return DualSolution(FEASIBLE_INACTIVE, math.sqrt(max(q, 0.0) / (2 * delta)), 0.0)
    if c >= 0 and B < 0:
        return DualSolution(RECOVERY, 0.0, math.sqrt(2 * delta / s))
    A = max(q - r * r / s, 0.0)
    case = FEASIBLE_ACTIVE if c < 0 else INFEASIBLE

    # Λa = {λ ≥ 0: λc + r > 0}, Λb its complement in [0, ∞).
    if c > 0:
        edge = max(0.0, -r / c)
        interval_a, interval_b = (edge, math.inf), (0.0, edge)
    elif c < 0:
        edge = -r / c
        interval_a = (0.0, edge) if r > 0 else None
        interval_b = (max(0.0, edge), math.inf)
    else:  # c == 0
        interval_a, interval_b = ((0.0, math.inf), None) if r > 0 else (None, (0.0, math.inf))

    def dual_a(lam: float) -> float:
        return 0.5 * (A / lam + B * lam) - r * c / s

    def dual_b(lam: float) -> float:
        return 0.5 * (q / lam + 2 * delta * lam)

    def clip(x: float, interval: tuple[float, float]) -> float:
        return min(max(x, interval[0], _EPS), max(interval[1], _EPS))

    candidates = []
    if interval_a is not None:
        lam_a = clip(math.sqrt(A / max(B, _EPS)), interval_a)
        candidates.append((dual_a(lam_a), lam_a))
    if interval_b is not None:
        lam_b = clip(math.sqrt(max(q, 0.0) / (2 * delta)), interval_b)
        candidates.append((dual_b(lam_b), lam_b))
    _, lam = min(candidates)
    nu = max(0.0, lam * c + r) / s
    return DualSolution(case, lam, nu)


def constrained_step(x_g: torch.Tensor, x_b: torch.Tensor, q: float, r: float, s: float, c: float,
                     max_kl: float) -> tuple[torch.Tensor, DualSolution]:
    """The full step x* from H⁻¹g (``x_g``) and H⁻¹b (``x_b``), and the dual solution."""
    sol = solve_dual(q, r, s, c, max_kl)
    if sol.case == RECOVERY:
        return -sol.nu * x_b, sol
    return (x_g - sol.nu * x_b) / max(sol.lam, _EPS), sol


def trpo_step(x_g: torch.Tensor, q: float, max_kl: float) -> torch.Tensor:
    """The unconstrained natural-gradient step scaled to the trust-region boundary."""
    return math.sqrt(2 * max_kl / max(float(q), _EPS)) * x_g


def line_search(params: Sequence[torch.nn.Parameter], start: torch.Tensor, step: torch.Tensor,
                accept: Callable[[], bool], decay: float = 0.8, max_backtracks: int = 15) -> tuple[bool, float]:
    """Try θ = start + β·step for β = 1, decay, decay², …; keep the first that ``accept()``s.

    ``accept`` is evaluated with the candidate parameters already in place. If none is
    accepted the parameters are restored to ``start``. Returns (accepted, β).
    """
    beta = 1.0
    for _ in range(max_backtracks):
        set_flat_params(params, start + beta * step)
        if accept():
            return True, beta
        beta *= decay
    set_flat_params(params, start)
    return False, 0.0


@dataclass(frozen=True)
class StepSettings:
    max_kl: float = 0.001
    cg_iters: int = 10
    cg_damping: float = 0.01
    line_decay: float = 0.8
    max_backtracks: int = 15
    fisher_subsample: int = 1  # Fisher-vector products on every k-th state (1: all)


def policy_step(change: PolicyChange, adv: torch.Tensor, limit: float, settings: StepSettings,
                cost_surrogate: Callable[[torch.Tensor], torch.Tensor] | None = None) -> dict:
    """One TRPO (``cost_surrogate`` None) or CPO/TRC step of ``change.policy``, in place.

    The reward surrogate is mean(ratio · adv); ``cost_surrogate(ratio)`` maps the probability
    ratios π/π_old to the scalar cost estimate the constraint ``≤ limit`` is written on (linear
    in the ratio for CPO, mean + σ·std for TRC). Natural gradients x_g = H⁻¹g, x_b = H⁻¹b by
    conjugate gradient on the Fisher–vector product of the KL (on every ``fisher_subsample``-th
    state: the OpenAI-baselines TRPO shortcut, which uses every 5th); the step from the closed-form
    dual (:func:`constrained_step`, or :func:`trpo_step`); then a backtracking line search that
    keeps KL ≤ max_kl, improves the objective when the constraint is active-feasible, and lets
    the cost surrogate rise no more than the slack. Returns the step's statistics.
    """
    params = list(change.policy.parameters())
    s = settings

    def surrogates():
        ratio, kl = change()
        cost = cost_surrogate(ratio) if cost_surrogate is not None else None
        return (ratio * adv).mean(), cost, kl

    objective, cost, kl = surrogates()
    g = flat_grad(objective, params, retain_graph=True)
    fisher_kl = kl if s.fisher_subsample <= 1 else change.kl_every(s.fisher_subsample)
    fvp = fisher_vector_product(fisher_kl, params, s.cg_damping)
    x_g = conjugate_gradient(fvp, g, s.cg_iters)
    q = float(torch.dot(g, x_g))  # g, x_g carry no graph
    stats = {"nu": math.nan, "case": math.nan, "cost_surrogate": math.nan}
    if cost is None:
        step, case, c_value = trpo_step(x_g, q, s.max_kl), FEASIBLE_INACTIVE, -math.inf
    else:
        b = flat_grad(cost, params, retain_graph=True)
        x_b = conjugate_gradient(fvp, b, s.cg_iters)
        c_value = float(cost.detach()) - limit
        step, sol = constrained_step(x_g, x_b, q, float(torch.dot(g, x_b)), float(torch.dot(b, x_b)),
                                     c_value, s.max_kl)
        case = sol.case
        stats.update(nu=sol.nu, case=float(case), cost_surrogate=float(cost.detach()))
    start = flat_params(params)
    objective0 = float(objective.detach())
    cost0 = float(cost.detach()) if cost is not None else 0.0

    def accept() -> bool:
        with torch.no_grad():
            obj, cst, kl_new = surrogates()
        if not float(kl_new) <= s.max_kl:  # also rejects NaN
            return False
        if case >= FEASIBLE_ACTIVE and not float(obj) > objective0:
            return False
        return cst is None or float(cst) - cost0 <= max(-c_value, 0.0)

    accepted, beta = line_search(params, start, step, accept, s.line_decay, s.max_backtracks)
    kl_final, entropy = change.kl_and_entropy()
    stats.update(kl=kl_final, entropy=entropy, line_search_beta=beta, step_accepted=float(accepted),
                 objective=objective0)
    return stats
