"""Reading run directories for reports: ``config.toml``, ``metrics.csv``, ``eval.json`` and
``eval-sampled.json``.

A run's final numbers (:meth:`RunRecord.final`) come from ``eval.json`` when the run was
evaluated on its own task (mean over the evaluation episodes, source ``eval``), otherwise from
the training log: the mean of ``ep_reward`` / ``ep_cost`` / ``ep_violations`` over the final
10 % of iterations (at least one row; source ``train``). Whatever the source, ``Train cost`` is
the mean ``ep_cost`` of that final window and ``Total CV (training)`` the last
``total_violations`` of the training log (the violations summed over all training steps).
``eval-sampled.json`` (an evaluation with sampled actions, the schema of ``eval.json``) adds
``Reward (sampled)`` and ``Cost (sampled)``.

``checkpoints/`` is optional: a results copy of a run (config.toml, metrics.csv, eval*.json)
reports like the run itself; the stale-evaluation check only runs where checkpoints exist.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import pandas as pd

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

from corkit.errors import CorkitError

FINAL_WINDOW = 0.10  # share of the last training iterations averaged when a run has no eval.json
TRAIN_COLUMNS = {"reward": "ep_reward", "cost": "ep_cost", "violations": "ep_violations"}
EVAL_ONLY = ("score", "success_rate", "crash", "out_of_road")

ALGO_LABELS = {
    "ppo-lag": "PPO-Lag", "ppo": "PPO", "trpo": "TRPO", "trpo-lag": "TRPO-Lag", "trc": "TRC",
    "cpo": "CPO", "offtrc": "OffTRC", "sdac": "SDAC", "wcsac": "WCSAC", "sac": "SAC",
    "bc-sac": "BC-SAC",
}
COR_LABELS = {"both": "+CoR", "reward": "+RewCoR", "cost": "+CostCoR"}
EVAL_FILE, SAMPLED_FILE = "eval.json", "eval-sampled.json"
# [cor] settings: a run without CoR has none of them (its value is None); a CoR run that does
# not record one (written before it existed, or TOML leaving out a None) gets its default
# (shaping: additive) or None (kernel: recorded since kernels could be chosen)
COR_SETTINGS = ("mode", "shaping", "kernel", "lambda_r", "lambda_c", "store", "content_hash",
                "stats_hash", "lambda_auto_fraction", "lambda_c_auto", "allow_other_task_store")
COR_DEFAULTS: dict[str, Any] = {"shaping": "additive"}
# settings config.toml leaves out when they are None (TOML has no null): absent reads as None,
# so runs without demonstrations group together; an absent `algo.KEY` of LEGACY_DEFAULTS reads as
# what the run ran with (it predates the setting); any other absent key is an error (a typo)
NONE_WHEN_ABSENT = ("bc.dataset", "bc.root", "bc.content_hash")
# how a --group-by key reads in a row label: a format for its value, "" for the value alone
KEY_LABELS = {"cost_limit": "d={}", "cor.lambda_r": "λr={}", "cor.lambda_c": "λc={}",
              "cor.kernel": "", "cor.shaping": "", "bc.dataset": "BC {}"}


@dataclass
class RunRecord:
    path: Path
    config: dict[str, Any]
    metrics: pd.DataFrame
    eval: dict[str, Any] | None
    eval_sampled: dict[str, Any] | None = None

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def run_table(self) -> dict[str, Any]:
        """The run's scalar settings: the ``[run]`` table of corkit's layout, else the top level."""
        run = self.config.get("run")
        return run if isinstance(run, dict) else self.config

    @property
    def env(self) -> str:
        return str(self.run_table.get("env", "?"))

    @property
    def algo(self) -> str:
        return str(self.run_table.get("algo", "?"))

    @property
    def seed(self) -> Any:
        return self.run_table.get("seed")

    @property
    def cost_limit(self) -> float | None:
        value = self.run_table.get("cost_limit")
        return None if value is None else float(value)

    @property
    def cor(self) -> tuple[bool, str]:
        table = self.config.get("cor") or {}
        return bool(table.get("enabled", False)), str(table.get("mode", "both"))

    def value(self, key: str) -> Any:
        """A ``--group-by`` key: ``cor`` → (enabled, mode); run settings by name (``seed``,
        ``cost_limit``); anything else as a dotted path into config.toml (``cor.mode``).

        A CoR setting (``cor.kernel``, ``cor.lambda_r``, …) is None for a run without CoR (it
        does not apply, whatever the file recorded), so runs without CoR form one group; a CoR
        run that predates a setting gets its default (``cor.shaping`` → additive)."""
        if key == "cor":
            return self.cor
        if key in self.run_table and not isinstance(self.run_table[key], dict):
            return self.run_table[key]
        table = self.config.get("cor")
        table = table if isinstance(table, dict) else {}
        sub = key[4:] if key.startswith("cor.") else None
        if sub is not None and sub != "enabled" and (sub in COR_SETTINGS or sub in table):
            if not self.cor[0]:
                return None
            if sub not in table:
                return COR_DEFAULTS.get(sub)
        node: Any = self.config
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                return self._absent(key)
            node = node[part]
        return node

    def _absent(self, key: str) -> Any:
        """What a key config.toml does not hold reads as: None for a setting TOML leaves out when
        it is None, the value the run ran with for an ``algo.`` setting it predates
        (``LEGACY_DEFAULTS``); otherwise ``KeyError`` (a typo)."""
        table, _, name = key.partition(".")
        if not isinstance(self.config.get(table), dict):
            raise KeyError(key)
        if key in NONE_WHEN_ABSENT:
            return None
        if table == "algo":
            from corkit.training.config import legacy_defaults  # it imports torch: only on this path

            legacy = legacy_defaults(self.algo)
            if name in legacy:
                return legacy[name]
        raise KeyError(key)

    def known_keys(self) -> list[str]:
        scalars = [k for k, v in self.run_table.items() if not isinstance(v, dict)]
        tables = [f"{k}.…" for k, v in self.config.items() if isinstance(v, dict) and k != "run"]
        return sorted({"cor", *scalars}) + sorted(tables)

    def final_window(self) -> dict[str, float | None]:
        """Means of ``ep_reward`` / ``ep_cost`` / ``ep_violations`` over the training log's last
        FINAL_WINDOW share of rows (at least one); None where no episode ended in the window."""
        n = len(self.metrics)
        tail = self.metrics.iloc[n - max(1, math.ceil(FINAL_WINDOW * n)):]
        out: dict[str, float | None] = {}
        for key, col in TRAIN_COLUMNS.items():
            value = float(tail[col].mean()) if col in tail.columns and n else math.nan
            out[key] = None if math.isnan(value) else value
        return out

    def final(self, source: str) -> dict[str, float | None]:
        """Final reward, cost, violations (+ eval-only metrics), the sampled evaluation's
        reward and cost, the training window's cost and the total training CV."""
        out: dict[str, float | None] = {}
        window = self.final_window()
        if source == "eval":
            assert self.eval is not None
            for key in ("reward", "cost", "violations", *EVAL_ONLY):
                out[key] = (self.eval.get(key) or {}).get("mean")
        else:
            out.update(window)
            for key in EVAL_ONLY:
                out[key] = None
        sampled = self.eval_sampled or {}
        out["reward_sampled"] = (sampled.get("reward") or {}).get("mean")
        out["cost_sampled"] = (sampled.get("cost") or {}).get("mean")
        out["train_cost"] = window["cost"]
        col = self.metrics.get("total_violations")
        col = col.dropna() if col is not None else None
        out["total_cv"] = float(col.iloc[-1]) if col is not None and len(col) else None
        return out


def value_text(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def key_text(key: str, value: Any) -> str:
    """One --group-by key in a label: ``d=0.0204``, ``λr=0.1``, ``classifier``, ``seed=3``;
    "" for a setting that does not apply (None: a CoR setting of a run without CoR)."""
    if value is None:
        return ""
    form = KEY_LABELS.get(key, key + "={}")
    return form.format(value_text(value)) if form else value_text(value)


def group_label(record: RunRecord, keys: Iterable[str]) -> str:
    """Row label of a group: ``PPO-Lag+CoR``, ``TRC seed=3``,
    ``TRC+CoR classifier potential λr=0.1``, ``TRC d=0.0204``, …"""
    head, rest = "", []
    for key in keys:
        if key == "algo":
            head = ALGO_LABELS.get(record.algo, record.algo) + head
        elif key == "cor":
            enabled, mode = record.cor
            head = head + (COR_LABELS.get(mode, f"+CoR({mode})") if enabled else "")
        elif key != "env":  # tables and figures are per task already
            rest.append(key_text(key, record.value(key)))
    return " ".join(p for p in [head, *rest] if p) or "all runs"


def discover(paths: Iterable[Path]) -> list[Path]:
    """Run directories among ``paths``; a folder without config.toml contributes its children."""
    found: list[Path] = []
    for p in map(Path, paths):
        if not p.exists():
            raise CorkitError(f"run directory '{p}' does not exist")
        if (p / "config.toml").is_file():
            found.append(p)
            continue
        children = sorted(c for c in p.iterdir() if (c / "config.toml").is_file()) if p.is_dir() else []
        if not children:
            raise CorkitError(f"'{p}' is not a run directory (no config.toml) and holds none")
        found.extend(children)
    unique: dict[Path, Path] = {}
    for p in found:  # the same run given twice (a folder and one of its runs) counts once
        unique.setdefault(p.resolve(), p)
    return list(unique.values())


def _read_config(path: Path) -> dict[str, Any]:
    file = path / "config.toml"
    try:
        return tomllib.loads(file.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise CorkitError(f"cannot read {file}: {exc}") from None


def _read_metrics(path: Path) -> pd.DataFrame:
    file = path / "metrics.csv"
    if not file.is_file():
        raise CorkitError(f"run '{path}' has no metrics.csv; was it trained with corkit train?")
    try:
        frame = pd.read_csv(file)
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise CorkitError(f"cannot read {file}: {str(exc).splitlines()[0]}") from None
    if "env_steps" not in frame.columns:
        raise CorkitError(f"{file} has no env_steps column; it is not a corkit training log")
    if frame.empty:
        raise CorkitError(f"{file} has no rows yet; train the run for at least one iteration")
    for col in frame.columns:  # every training metric is a number ('nan' where there is none)
        try:
            frame[col] = pd.to_numeric(frame[col], errors="raise")
        except (ValueError, TypeError):
            raise CorkitError(f"{file} is damaged: column {str(col)[:40]!r} holds values that are not "
                              f"numbers; restore it or retrain the run") from None
    return frame.sort_values("env_steps", kind="stable").reset_index(drop=True)


def _read_eval(path: Path, env: str, name: str = EVAL_FILE) -> dict[str, Any] | None:
    file = path / name
    if not file.is_file():
        return None
    again = (f"corkit eval --run {path}" if name == EVAL_FILE else
             f"corkit eval --run {path} --stochastic --no-save --out {file}")
    try:
        payload = json.loads(file.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:  # UnicodeDecodeError is a ValueError
        raise CorkitError(f"cannot read {file}: {str(exc).splitlines()[0]}; re-run {again}") from None
    if not isinstance(payload, dict) or any(
            not isinstance(payload.get(k, {}), dict) or not _number_or_none(payload.get(k, {}).get("mean"))
            for k in ("reward", "cost", "violations", *EVAL_ONLY)):
        raise CorkitError(f"{file} is damaged (not an eval payload of per-metric means); re-run {again}")
    if payload.get("env") != env:
        raise CorkitError(f"{file} evaluates task '{payload.get('env')}' but the run trained on "
                          f"'{env}'; re-run {again}")
    return payload


def _number_or_none(value: Any) -> bool:
    return value is None or (isinstance(value, (int, float)) and not isinstance(value, bool))


def load_run(path: Path) -> RunRecord:
    path = Path(path)
    config = _read_config(path)
    record = RunRecord(path, config, pd.DataFrame(), None)
    run = record.run_table
    if not isinstance(run.get("env"), str) or not isinstance(run.get("algo"), str):
        raise CorkitError(f"{path / 'config.toml'} names no env or algo in its [run] table; "
                          f"not a corkit run")
    record.metrics = _read_metrics(path)
    record.eval = _read_eval(path, record.env)
    record.eval_sampled = _read_eval(path, record.env, SAMPLED_FILE)
    return record


def stale_eval(record: RunRecord) -> list[str]:
    """Warnings for eval.json / eval-sampled.json evaluating an older checkpoint than the run's
    newest one. A run without checkpoints/ (a results copy: config.toml, metrics.csv, eval*.json)
    has nothing to compare with and gets none: the evaluation is all there is of its policy."""
    folder = record.path / "checkpoints"
    newest = sorted(p.name for p in folder.glob("*.pt")) if folder.is_dir() else []
    if not newest:
        return []
    out = []
    for name, payload in ((EVAL_FILE, record.eval), (SAMPLED_FILE, record.eval_sampled)):
        if payload is None or not isinstance(payload.get("checkpoint"), str) or not payload["checkpoint"]:
            continue
        evaluated = Path(payload["checkpoint"]).name
        if evaluated.endswith(".pt") and evaluated != newest[-1]:
            again = "" if name == EVAL_FILE else " --stochastic --no-save --out " + str(record.path / name)
            out.append(f"{record.path / name} evaluates {evaluated} but the newest checkpoint is "
                       f"{newest[-1]}; re-run corkit eval --run {record.path}{again}")
    return out
