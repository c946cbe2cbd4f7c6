"""The package's import graph: imports point down the layers, no circles, one atomic writer.

Layers, top to bottom (a module may import its own package and anything on a lower rank):

    cli → {pipeline, benchmarks} → reporting → {evaluate, export} → training → store
        → {algos, datasets} → {cor, envs} → {fsio, hashing, intervals} → errors

The issue that set the layers up groups {training, evaluate, reporting} and {algos, store,
datasets}; inside those groups the data flow orders them (a report reads evaluations, an
evaluation loads a trained policy, a store is built from datasets), so they get ranks of their
own. Packages that share a rank may not import each other (sideways). Every import counts:
module-level, function-local and ``TYPE_CHECKING`` blocks alike.
"""

from __future__ import annotations

import ast
import re
from collections import defaultdict
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "corkit"

RANKS = {
    "errors": 0,
    "fsio": 1, "hashing": 1, "intervals": 1,
    "cor": 2, "envs": 2,
    "algos": 3, "datasets": 3,
    "store": 4,
    "training": 5,
    "evaluate": 6, "export": 6,
    "reporting": 7,
    "pipeline": 8, "benchmarks": 8,
    "cli": 9,
}
# The package's own __init__ (the version string) may be imported from anywhere.
ROOT_MODULE = "corkit"


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_module(name: str) -> bool:
    rel = Path(*name.split("."))
    return (PACKAGE.parent / rel).with_suffix(".py").is_file() or (PACKAGE.parent / rel / "__init__.py").is_file()


def imports(path: Path) -> list[tuple[str, int]]:
    """(imported corkit module, line) for every import statement in the file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    me = module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names if a.name.split(".")[0] == ROOT_MODULE]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != ROOT_MODULE:
                continue
            # `from corkit.x import y` imports the module corkit.x.y when y is one
            subs = [f"{target}.{a.name}" for a in node.names if is_module(f"{target}.{a.name}")]
            found += [(m, node.lineno) for m in subs] or [(target, node.lineno)]
    return found


def top_package(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def layer_violations(root: Path = PACKAGE) -> list[str]:
    problems = []
    for path in sorted(root.rglob("*.py")):
        me = module_name(path)
        mine = top_package(me)
        if mine is None:
            continue
        if mine not in RANKS:
            problems.append(f"{path.relative_to(root.parent)}: package '{mine}' has no layer in RANKS")
            continue
        for target, line in imports(path):
            theirs = top_package(target)
            if theirs is None or theirs == mine:
                continue
            where = f"{path.relative_to(root.parent)}:{line} imports {target}"
            if theirs not in RANKS:
                problems.append(f"{where}: package '{theirs}' has no layer")
            elif RANKS[theirs] > RANKS[mine]:
                problems.append(f"{where}: up from {mine} (rank {RANKS[mine]}) to {theirs} (rank {RANKS[theirs]})")
            elif RANKS[theirs] == RANKS[mine]:
                problems.append(f"{where}: sideways between {mine} and {theirs} (rank {RANKS[mine]})")
    return problems


def cycles(root: Path = PACKAGE) -> list[list[str]]:
    """Strongly connected components (> 1 module) of the module graph (Tarjan)."""
    graph: dict[str, set[str]] = defaultdict(set)
    for path in root.rglob("*.py"):
        me = module_name(path)
        for target, _ in imports(path):
            if target != me and target != ROOT_MODULE and is_module(target):
                graph[me].add(target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_imports_point_down_the_layers():
    problems = layer_violations()
    assert not problems, "imports that point up or sideways:\n" + "\n".join(problems)


def test_no_import_cycles():
    found = cycles()
    assert not found, "import cycles:\n" + "\n".join(" ↔ ".join(c) for c in found)


def test_the_checker_catches_an_upward_and_a_function_local_import(tmp_path):
    pkg = tmp_path / "corkit"
    for sub in ("envs", "training", "cli"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "envs" / "bad.py").write_text("import numpy\n\n\ndef f():\n    from corkit.training import loop\n")
    (pkg / "training" / "loop.py").write_text("from corkit.envs import bad\nimport corkit.cli\n")
    global PACKAGE
    saved, PACKAGE = PACKAGE, pkg
    try:
        problems = layer_violations(pkg)
        circle = cycles(pkg)
    finally:
        PACKAGE = saved
    assert any(re.match(r"corkit/envs/bad.py:5 imports corkit.training.loop: up from envs", p) for p in problems)
    assert any(p.startswith("corkit/training/loop.py:2 imports corkit.cli: up from training") for p in problems)
    assert circle == [["corkit.envs.bad", "corkit.training.loop"]]


# ------------------------------------------------------------------ one atomic writer
RENAMES = re.compile(r"\bos\.(replace|rename|renames)\(|(?<!fsio)\.(rename|replace)\((tmp|temp|partial)|shutil\.move\(")


def test_every_rename_goes_through_fsio():
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name == "fsio.py" and path.parent == PACKAGE:
            continue
        for n, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#", 1)[0]
            if RENAMES.search(code) and "``" not in code:
                offenders.append(f"{path.relative_to(PACKAGE.parent)}:{n}: {line.strip()}")
    assert not offenders, "renames outside corkit.fsio:\n" + "\n".join(offenders)


@pytest.mark.parametrize("name", ["corkit.cli.main", "corkit.pipeline", "corkit.evaluate", "corkit.datasets",
                                  "corkit.store", "corkit.algos.sdac"])
def test_layers_hold_for_real_imports(name):
    """Importing a module in a fresh interpreter works (no cycle breaks it at import time) and
    loads no corkit module of a higher layer than its own: what runs agrees with what the
    source says."""
    import json
    import subprocess
    import sys

    code = (f"import json, sys, {name}; "
            "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] == 'corkit')))")
    loaded = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                       check=True).stdout)
    assert name in loaded
    top = RANKS[name.split(".")[1]]
    above = [m for m in loaded if m != ROOT_MODULE and RANKS[m.split(".")[1]] > top]
    assert not above, f"importing {name} (rank {top}) loaded higher layers: {above}"
