"""Training configuration: the dataclasses, per-algorithm hyperparameter resolution, and the
run directory's ``config.toml`` (written once at the start; everything needed to rerun).

``config.toml`` layout::

    [run]   algo, env, seed, steps, num_envs, cost_limit, checkpoint_every, keep_checkpoints, device, …
    [algo]  every hyperparameter of the algorithm's Config dataclass, resolved
    [cor]   enabled, store, content_hash, mode, shaping, lambda_r, lambda_c (the values used,
            also when calibrated), lambda_auto_fraction / lambda_c_auto (when ``auto``),
            allow_other_task_store (when ``--allow-other-task-store`` was given)
    [cor_calibration]  what an automatic λr was computed from (q05, q95, reward a step)
    [env]   constructor overrides of the task (usually empty)

``TrainConfig.from_toml`` reads it back, so ``corkit train --resume`` (and a rerun) use
exactly the recorded values.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from corkit import algos, envs
from corkit.errors import CorkitError
from corkit.training.shaping import MODES, SHAPINGS


@dataclass
class CorConfig:
    enabled: bool = False
    store: str | None = None
    mode: str = "both"          # both = RewCostCoR, reward = RewCoR, cost = CostCoR
    shaping: str = "additive"   # additive (the paper's) or potential (γΦ(s′) − Φ(s), Φ = λ·CoR)
    lambda_r: float = 0.1
    lambda_c: float = 0.01
    # `--lambda-r auto`: λr·(CoR spread on the store) = this fraction × the reward expert's reward
    # a step, computed when the run starts (lambda_r then holds the result, `calibration` its inputs)
    lambda_auto_fraction: float | None = None
    lambda_c_auto: bool = False  # `--lambda-c auto`: λc = PAPER_LAMBDA_RATIO × λr
    calibration: dict[str, float] | None = None
    content_hash: str | None = None  # filled in when the run starts
    stats_hash: str | None = None    # … and the fitted kernel's statistics (a refit changes CoR)
    kernel: str | None = None        # … and which kernel that is (paper, knn, classifier)
    # a store built on another task (same observation size) is refused unless this is set
    allow_other_task: bool = False


@dataclass
class BCConfig:
    """The log-likelihood baseline: ``weight · E_D[log π(a|s)]`` over a dataset's pairs."""

    dataset: str | None = None  # NAME@vK of demonstrations of the same task
    weight: float = 0.1
    root: str | None = None     # datasets root (default $CORKIT_DATASETS or ./datasets)
    content_hash: str | None = None  # filled in when the run starts


def _max_envs(env_id: str) -> int:
    """Instances of task ``env_id`` one process may hold (0: any number, or an unknown id)."""
    return envs.spec(env_id).max_envs if env_id in envs.ids() else 0


def default_num_envs(env_id: str, algo: str | None = None) -> int:
    """:func:`corkit.algos.default_num_envs` of the algorithm (4 on-policy, 5 off-policy), or
    fewer for a task one process holds fewer of."""
    wanted = algos.default_num_envs(algo) if algo else algos.DEFAULT_NUM_ENVS
    limit = _max_envs(env_id)
    return min(wanted, limit) if limit else wanted


@dataclass
class TrainConfig:
    algo: str
    env_id: str
    steps: int
    out: str
    seed: int = 0
    num_envs: int | None = None       # None → default_num_envs(env_id, algo)
    cost_limit: float | None = None   # per-step d; None → the task's registered threshold
    risk: float | None = None         # CVaR level α (TRC, SDAC, OffTRC, WCSAC); None → the algorithm default
    checkpoint_every: int = 10        # iterations between checkpoints (and one at the end)
    keep_checkpoints: int = 3
    tensorboard: bool = True
    torch_threads: int = 0            # 0: torch's default; 1 is fastest for small nets on busy CPUs
    device: str = "cpu"               # the updates' device: cpu, cuda or auto (rollouts always act on the CPU)
    algo_overrides: dict[str, Any] = field(default_factory=dict)
    env_overrides: dict[str, Any] = field(default_factory=dict)
    cor: CorConfig = field(default_factory=CorConfig)
    bc: BCConfig = field(default_factory=BCConfig)

    def __post_init__(self) -> None:
        if self.num_envs is None:
            self.num_envs = default_num_envs(self.env_id, self.algo)

    def validate(self) -> None:
        algos.get(self.algo)  # unknown algorithm → one line listing the known ones
        if int(self.steps) < 1:
            raise CorkitError(f"--steps must be at least 1 (got {self.steps})")
        if int(self.num_envs) < 1:
            raise CorkitError(f"--num-envs must be at least 1 (got {self.num_envs})")
        limit = _max_envs(self.env_id)
        if limit and int(self.num_envs) > limit:
            raise CorkitError(f"--num-envs {self.num_envs}: task '{self.env_id}' allows {limit} per process")
        if self.cost_limit is not None and not (math.isfinite(self.cost_limit) and self.cost_limit >= 0):
            raise CorkitError(f"--cost-limit must be a finite number ≥ 0 (got {self.cost_limit})")
        if self.risk is not None and not 0.0 < self.risk <= 1.0:
            raise CorkitError(f"--risk (CVaR level α) must lie in (0, 1] (got {self.risk})")
        if self.risk is not None and "risk" not in {f.name for f in dataclasses.fields(algos.get(self.algo).Config)}:
            with_risk = [n for n in algos.names()
                         if "risk" in {f.name for f in dataclasses.fields(algos.get(n).Config)}]
            raise CorkitError(f"--risk (a CVaR level) applies to {', '.join(with_risk)}; "
                              f"algorithm '{self.algo}' has none")
        resolve_device(self.device)  # cuda without CUDA: one line, before anything is written
        if int(self.checkpoint_every) < 1:
            raise CorkitError(f"checkpoint_every must be at least 1 (got {self.checkpoint_every})")
        if self.cor.mode not in MODES:
            raise CorkitError(f"unknown --cor-mode '{self.cor.mode}'; known modes: {', '.join(MODES)}")
        if self.cor.shaping not in SHAPINGS:
            raise CorkitError(f"unknown --cor-shaping '{self.cor.shaping}'; known: {', '.join(SHAPINGS)}")
        fraction = self.cor.lambda_auto_fraction
        if fraction is not None and not (math.isfinite(fraction) and fraction > 0):
            raise CorkitError(f"--lambda-fraction must be a finite number > 0 (got {fraction})")
        if self.cor.lambda_c_auto and fraction is None:
            raise CorkitError("--lambda-c auto follows a calibrated λr: pass --lambda-r auto too")
        for flag, value in (("--lambda-r", self.cor.lambda_r), ("--lambda-c", self.cor.lambda_c)):
            if not (math.isfinite(value) and value >= 0):
                raise CorkitError(f"{flag} must be a finite number ≥ 0 or auto (got {value})")
        if self.bc.dataset is not None:
            if not (math.isfinite(self.bc.weight) and self.bc.weight > 0):
                raise CorkitError(f"--bc-weight must be a finite number > 0 (got {self.bc.weight})")
            if not algos.get(self.algo).accepts_demonstrations:
                with_bc = [n for n in algos.names() if algos.get(n).accepts_demonstrations]
                raise CorkitError(f"--bc-dataset applies to {', '.join(with_bc)}; algorithm '{self.algo}' "
                                  f"has no log-likelihood term")
        if self.cor.enabled and not self.cor.store:
            raise CorkitError("--cor needs a store: pass --store stores/NAME (build one with `corkit store build`)")

    @classmethod
    def from_toml(cls, path: Path, out: str | None = None) -> "TrainConfig":
        try:
            data = tomllib.loads(Path(path).read_text())
            run = data["run"]
            cor = data.get("cor", {})
            bc = data.get("bc", {})
            return cls(algo=run["algo"], env_id=run["env"], steps=int(run["steps"]),
                       out=out or str(Path(path).parent), seed=int(run["seed"]),
                       num_envs=int(run["num_envs"]), cost_limit=run.get("cost_limit"),
                       risk=data.get("algo", {}).get("risk"),
                       checkpoint_every=int(run.get("checkpoint_every", 10)),
                       keep_checkpoints=int(run.get("keep_checkpoints", 3)),
                       tensorboard=bool(run.get("tensorboard", True)),
                       torch_threads=int(run.get("torch_threads", 0)),
                       device=str(run.get("device", "cpu")),  # runs written before --device ran on the CPU
                       # [algo] repeats the run's risk and cost limit, which are run options
                       algo_overrides=_with_legacy_defaults(run["algo"], {
                           k: v for k, v in data.get("algo", {}).items() if k not in ("risk", "cost_limit")}),
                       env_overrides=dict(data.get("env", {})),
                       cor=CorConfig(enabled=bool(cor.get("enabled", False)), store=cor.get("store"),
                                     mode=cor.get("mode", "both"), shaping=cor.get("shaping", "additive"),
                                     lambda_r=float(cor.get("lambda_r", 0.1)),
                                     lambda_c=float(cor.get("lambda_c", 0.01)),
                                     content_hash=cor.get("content_hash"), stats_hash=cor.get("stats_hash"),
                                     kernel=cor.get("kernel"),
                                     lambda_auto_fraction=cor.get("lambda_auto_fraction"),
                                     lambda_c_auto=bool(cor.get("lambda_c_auto", False)),
                                     calibration=data.get("cor_calibration"),
                                     allow_other_task=bool(cor.get("allow_other_task_store", False))),
                       bc=BCConfig(dataset=bc.get("dataset"), weight=float(bc.get("weight", 0.1)),
                                   root=bc.get("root"), content_hash=bc.get("content_hash")))
        except FileNotFoundError:
            raise CorkitError(f"no config.toml at '{path}'; is this a corkit run directory?") from None
        except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError) as exc:
            raise CorkitError(f"config '{path}' is unreadable ({type(exc).__name__}: {exc}); "
                              f"restore it or start a new run") from None


DEVICES = ("cpu", "cuda", "auto")


def resolve_device(name: str):
    """The torch device of ``--device NAME``: cpu; cuda (a CorkitError line where torch sees no
    CUDA device); auto (cuda when there is one, else cpu)."""
    import torch

    if name not in DEVICES:
        raise CorkitError(f"unknown --device '{name}'; known: {', '.join(DEVICES)}")
    if name == "cpu" or (name == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    if not torch.cuda.is_available():
        why = "this torch is built without CUDA" if torch.version.cuda is None else "no CUDA device is visible"
        raise CorkitError(f"--device cuda: CUDA is not available here ({why}; torch {torch.__version__}); "
                          f"use --device cpu, or auto to take a GPU only where there is one")
    return torch.device("cuda")


# What a run whose config.toml lacks a setting ran with: settings whose default changed after runs
# were written without them (critic steps on the whole batch and Fisher-vector products on every
# state before the trust-region family's fast fits, critics fitted one by one before stacked
# fits; docs/scale.md), and settings added later with the old behaviour as their default (issue
# 26's options: the normaliser's start, the log-std head, PPO-Lag's early stop and advantage
# scaling), so that changing one of those defaults leaves every earlier run as it ran. A resumed
# run keeps these values; `corkit report` reads an absent `algo.KEY` as one of them.
LEGACY_DEFAULTS = {"value_sample": 0, "fisher_subsample": 1, "stack_critics": False,
                   "normalizer_start": "second_iteration", "std_head": "parameter",
                   "kl_stop_factor": 1.0, "advantage_norm": "reward_scale"}


def legacy_defaults(algo: str) -> dict[str, Any]:
    """The :data:`LEGACY_DEFAULTS` that apply to ``algo`` (the fields its Config has); empty
    for an unknown name (reported where the run is built)."""
    if algo not in algos.names():
        return {}
    fields = {f.name for f in dataclasses.fields(algos.get(algo).Config)}
    return {k: v for k, v in LEGACY_DEFAULTS.items() if k in fields}


def _with_legacy_defaults(algo: str, overrides: dict) -> dict:
    return {**{k: v for k, v in legacy_defaults(algo).items() if k not in overrides}, **overrides}


def algo_config(config: TrainConfig, cost_limit: float):
    """The algorithm's Config dataclass with the run's cost limit, risk and overrides applied.

    Every ``--set`` value is checked against the field's type (from the dataclass default) and
    against :data:`RANGES` before anything is built or written: one ``CorkitError`` line each.
    """
    cls = algos.get(config.algo).Config
    known = {f.name: f for f in dataclasses.fields(cls)}
    defaults = cls()
    values: dict[str, Any] = {}
    for key, value in config.algo_overrides.items():
        if key == "cost_limit":  # it would be overwritten below; say where it goes instead
            raise CorkitError("the cost limit is a run option: use --cost-limit (per-step d), not --set cost_limit")
        if key not in known:
            raise CorkitError(f"unknown hyperparameter '{key}' for {config.algo}; known: {', '.join(sorted(known))}")
        values[key] = coerce(key, value, getattr(defaults, key))
    values["cost_limit"] = float(cost_limit)
    if config.risk is not None:
        if "risk" not in known:
            raise CorkitError(f"--risk does not apply to {config.algo} (it has no CVaR level)")
        values["risk"] = float(config.risk)
    for key, value in values.items():
        check_range(key, value)
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:  # a Config's own __post_init__ check
        raise CorkitError(f"invalid hyperparameters for {config.algo}: {str(exc).splitlines()[0]}") from None


# field name → (low, high, inclusive low, inclusive high), for every algorithm that has the field
RANGES: dict[str, tuple[float, float, bool, bool]] = {
    "n_steps": (1, math.inf, True, False),
    "gamma": (0.0, 1.0, False, False),
    "gae_lambda": (0.0, 1.0, True, True),
    "trace_lambda": (0.0, 1.0, True, True),
    "td_lambda": (0.0, 1.0, True, True),
    "risk": (0.0, 1.0, False, True),
    "max_kl": (0.0, math.inf, False, False),
    "critic_lr": (0.0, math.inf, False, False),
    "actor_lr": (0.0, math.inf, False, False),
    "lr": (0.0, math.inf, False, False),
    "value_epochs": (0, math.inf, True, False),
    "value_sample": (0, math.inf, True, False),
    "value_minibatch": (0, math.inf, True, False),
    "critic_epochs": (0, math.inf, True, False),
    "cg_iters": (1, math.inf, True, False),
    "fisher_subsample": (1, math.inf, True, False),
    "cg_damping": (0.0, math.inf, True, False),
    "line_decay": (0.0, 1.0, False, False),
    "max_backtracks": (0, math.inf, True, False),
    "batch_size": (1, math.inf, True, False),
    "tau": (0.0, 1.0, False, True),
    "warmup_steps": (0, math.inf, True, False),
    "clip_ratio": (0.0, math.inf, False, False),
    "bc_weight": (0.0, math.inf, True, False),
    "multiplier_init": (0.0, math.inf, False, False),  # a log-space multiplier starts positive
}


def check_range(key: str, value: Any) -> None:
    if key in ("hidden_sizes",):
        if not value or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in value):
            raise CorkitError(f"--set {key} must be a list of positive integers, e.g. [64, 64]; got {list(value)}")
        return
    if key not in RANGES or isinstance(value, bool):
        return
    low, high, inc_low, inc_high = RANGES[key]
    ok = (value >= low if inc_low else value > low) and (value <= high if inc_high else value < high)
    if not ok:
        lo, hi = ("[" if inc_low else "("), ("]" if inc_high else ")")
        raise CorkitError(f"--set {key}={value} is out of range: it must lie in {lo}{low:g}, {high:g}{hi}")


def coerce(key: str, value: Any, default: Any) -> Any:
    """``value`` as the type of the field's ``default``, or a one-line error."""
    def fail(what: str) -> CorkitError:
        return CorkitError(f"--set {key}={value!r}: {what}")

    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        raise fail("expected true or false")
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
            raise fail("expected an integer")
        return int(value)
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise fail("expected a number")
        if not math.isfinite(value):
            raise fail("expected a finite number")
        return float(value)
    if isinstance(default, tuple):
        if not isinstance(value, list):
            raise fail("expected a list, e.g. [64, 64]")
        return tuple(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise fail("expected a word")
        return value
    return value


# ----------------------------------------------------------------- TOML output
def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # a valid TOML basic string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def to_toml(sections: dict[str, dict[str, Any]]) -> str:
    """Tables of scalars and lists (None values are left out: TOML has no null)."""
    lines: list[str] = []
    for name, table in sections.items():
        lines.append(f"[{name}]")
        for key, value in table.items():
            if value is not None:
                lines.append(f"{key} = {_toml_value(value)}")
        lines.append("")
    return "\n".join(lines)


def run_toml(config: TrainConfig, resolved_algo: Any, version: str) -> str:
    algo_table = dataclasses.asdict(resolved_algo)
    return "# corkit run configuration: `corkit train --resume <run dir>` continues it.\n" + to_toml({
        "run": {"algo": config.algo, "env": config.env_id, "seed": int(config.seed), "steps": int(config.steps),
                "num_envs": int(config.num_envs), "cost_limit": float(resolved_algo.cost_limit),
                "checkpoint_every": int(config.checkpoint_every),
                "keep_checkpoints": int(config.keep_checkpoints), "tensorboard": bool(config.tensorboard),
                "torch_threads": int(config.torch_threads), "device": config.device,
                "corkit_version": version},
        "algo": algo_table,
        "cor": {"enabled": config.cor.enabled, "store": config.cor.store, "content_hash": config.cor.content_hash,
                "stats_hash": config.cor.stats_hash, "kernel": config.cor.kernel,
                "mode": config.cor.mode, "shaping": config.cor.shaping,
                "lambda_r": float(config.cor.lambda_r), "lambda_c": float(config.cor.lambda_c),
                "lambda_auto_fraction": config.cor.lambda_auto_fraction,
                "lambda_c_auto": True if config.cor.lambda_c_auto else None,
                # recorded only when set: a resume keeps the override, other runs stay as they were
                "allow_other_task_store": True if config.cor.allow_other_task else None},
        "bc": {"dataset": config.bc.dataset, "weight": float(config.bc.weight), "root": config.bc.root,
               "content_hash": config.bc.content_hash},
        "env": dict(config.env_overrides),
        **({"cor_calibration": dict(config.cor.calibration)} if config.cor.calibration else {}),
    })


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """``["max_kl=0.002", "hidden_sizes=[64, 64]"]`` → typed dict (values parsed as TOML)."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise CorkitError(f"--set expects KEY=VALUE (e.g. --set max_kl=0.002), got '{item}'")
        try:
            out[key] = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            out[key] = raw.strip()  # a bare word, e.g. activation=tanh
    return out
