"""A pipeline as parsed: its stages and their dependency order (plain data, no behaviour)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable


def as_list(v: Any) -> list:
    return list(v) if isinstance(v, (list, tuple)) else [v]


def walk(values: list) -> Iterable[Any]:
    for v in values:
        if isinstance(v, list):
            yield from walk(v)
        else:
            yield v


@dataclass
class Stage:
    name: str
    command: str  # e.g. "collect", "store build", "train"
    options: dict[str, Any]
    args: list[Any] = field(default_factory=list)
    needs: list[str] = field(default_factory=list)  # every upstream stage, refs and explicit

    def refs(self) -> list[str]:
        return [v[1:] for v in walk(list(self.options.values()) + self.args)
                if isinstance(v, str) and v.startswith("@")]


@dataclass
class Pipeline:
    name: str
    path: Path
    root: Path
    stages: dict[str, Stage]  # in file order
    order: list[str]  # dependency order
    results: Path | None = None  # where finished runs publish their small files (corkit.pipeline.published)

    def expand(self, name: str) -> list[str]:
        """A stage name, or a matrix stage's name for all its expansions (``agent`` →
        ``agent[seed=0]``, ``agent[seed=1]``, …); [] when it names none."""
        if name in self.stages:
            return [name]
        return [s for s in self.order if s.startswith(f"{name}[")]

    def upstream(self, names: list[str]) -> list[str]:
        """``names`` and every stage they depend on (transitively), in run order."""
        hit = set(names)
        for s in reversed(self.order):
            if s in hit:
                hit.update(self.stages[s].needs)
        return [s for s in self.order if s in hit]

    def downstream(self, name: str) -> list[str]:
        """``name`` and every stage that depends on it, in run order."""
        hit = {name}
        for s in self.order:
            if any(n in hit for n in self.stages[s].needs):
                hit.add(s)
        return [s for s in self.order if s in hit]
