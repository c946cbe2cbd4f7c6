"""Pipeline files: parsing, variables, matrices, overrides, validation and run order."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any, Iterable

from corkit.errors import CorkitError
from corkit.pipeline.commands import CommandTable
from corkit.pipeline.stage import Pipeline, Stage, as_list

_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_-]*)\}")
_RESERVED = {"command", "needs", "args", "matrix"}


def load(path: str | Path, *, commands: CommandTable, scale: float = 1.0,
         overrides: Iterable[str] = (), variables: dict[str, str] | None = None) -> Pipeline:
    """Parse, substitute, validate and order a pipeline file. Raises CorkitError on any problem.

    ``variables``: ``--var NAME=VALUE`` values replacing entries of the file's ``[vars]``."""
    path = Path(path)
    if not path.is_file():
        raise CorkitError(f"pipeline file '{path}' not found")
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise CorkitError(f"{path}: invalid TOML: {exc}") from None
    head = _head(doc.get("pipeline", {}), path)
    name = str(head.get("name", path.stem))
    raw_stages = doc.get("stages")
    if not isinstance(raw_stages, dict) or not raw_stages:
        raise CorkitError(f"{path}: no [stages.NAME] tables")
    raw_vars = doc.get("vars", {})
    if not isinstance(raw_vars, dict):
        raise CorkitError(f"{path}: 'vars' must be a table ([vars] with NAME = value lines)")
    given = dict(variables or {})
    for k in given:
        if k not in raw_vars:
            raise CorkitError(f"--var {k}: {path} has no such variable; known: {', '.join(sorted(raw_vars)) or 'none'}")
    variables = {"name": name, **{k: str(v) for k, v in raw_vars.items()}, **{k: str(v) for k, v in given.items()}}
    variables["root"] = _substitute(str(head.get("root", f".corkit/{name}")), variables, f"{path}: root")
    unknown_top = set(doc) - {"pipeline", "stages", "vars"}
    if unknown_top:
        raise CorkitError(f"{path}: unknown table(s) {sorted(unknown_top)}; expected pipeline, vars, stages")

    stages: dict[str, Stage] = {}
    for sname, combo, body in _expand_matrices(_resolve_extends(raw_stages, path), path):
        if not isinstance(body, dict) or "command" not in body:
            raise CorkitError(f"{path}: stage '{sname}' needs a 'command' (e.g. command = \"collect\")")
        local = {**variables, **{k: str(v) for k, v in combo.items()}}
        opts = {k: _substitute(v, local, f"stage '{sname}' option '{k}'")
                for k, v in body.items() if k not in _RESERVED}
        args = [_substitute(v, local, f"stage '{sname}' args") for v in as_list(body.get("args", []))]
        stages[sname] = Stage(sname, str(body["command"]), opts, args, list(as_list(body.get("needs", []))))

    _apply_scale(stages, float(scale), [str(k) for k in head.get("scale", [])])
    _apply_overrides(stages, overrides)
    _refuse_shared_outputs(stages, path)
    for st in stages.values():
        for dep in st.refs() + st.needs:
            if dep not in stages:
                raise CorkitError(f"stage '{st.name}' refers to unknown stage '{dep}'; "
                                  f"known: {', '.join(stages)}")
        st.needs = list(dict.fromkeys(st.needs + st.refs()))
    order = _toposort(stages)
    table = commands
    for st in stages.values():
        table.validate(st)
    results = _substitute(str(head["results"]), variables, f"{path}: results") if "results" in head else None
    return Pipeline(name, path, Path(variables["root"]), stages, order, Path(results) if results else None)


# the [pipeline] table: key → (what it holds, check)
_HEAD_KEYS = {
    "name": ("a string", lambda v: isinstance(v, str) and v != ""),
    "root": ("a string (a folder)", lambda v: isinstance(v, str) and v != ""),
    "scale": ("a list of option names, e.g. [\"steps\", \"episodes\"]",
              lambda v: isinstance(v, list) and all(isinstance(k, str) for k in v)),
    "results": ("a string (a folder to publish finished runs' small files to)",
                lambda v: isinstance(v, str) and v != ""),
}


def _head(head: Any, path: Path) -> dict[str, Any]:
    """The checked ``[pipeline]`` table: an unknown key (a typo such as ``scales``) or a value
    of the wrong kind is refused rather than ignored."""
    if not isinstance(head, dict):
        raise CorkitError(f"{path}: 'pipeline' must be a table ([pipeline] with name, root, scale)")
    unknown = sorted(set(head) - set(_HEAD_KEYS))
    if unknown:
        raise CorkitError(f"{path}: unknown key(s) {', '.join(unknown)} in the pipeline table; "
                          f"known: {', '.join(_HEAD_KEYS)}")
    for key, (what, ok) in _HEAD_KEYS.items():
        if key in head and not ok(head[key]):
            raise CorkitError(f"{path}: pipeline key '{key}' must be {what}, got {head[key]!r}")
    return head


def _resolve_extends(raw: dict[str, Any], path: Path) -> dict[str, Any]:
    """``extends = "OTHER"``: the stage is OTHER's table (its command, options, matrix, needs,
    … and what OTHER itself extends) with the stage's own keys on top; a key the stage sets
    replaces OTHER's whole value (``needs`` and lists are not merged). Resolved before anything
    else, so a stage reads exactly as if its table were written out in full, and ``--set
    OTHER.OPTION`` changes OTHER alone."""
    resolved: dict[str, Any] = {}

    def resolve(name: str, trail: list[str]) -> Any:
        if name in resolved:
            return resolved[name]
        body = raw[name]
        if not isinstance(body, dict) or "extends" not in body:
            resolved[name] = body
            return body
        base = body["extends"]
        if not isinstance(base, str):
            raise CorkitError(f"{path}: stage '{name}': extends must be a stage name (a string), got {base!r}")
        if base not in raw:
            known = ", ".join(n for n in raw if n != name)
            raise CorkitError(f"{path}: stage '{name}' extends unknown stage {base!r}; known: {known}")
        chain = trail + [name]
        if base in chain:
            cycle = chain[chain.index(base):] + [base]
            raise CorkitError(f"{path}: stages extend each other in a cycle: {' -> '.join(cycle)}")
        parent = resolve(base, chain)
        if not isinstance(parent, dict):
            raise CorkitError(f"{path}: stage '{name}' extends '{base}', which is not a stage table")
        resolved[name] = {**parent, **{k: v for k, v in body.items() if k != "extends"}}
        return resolved[name]

    return {name: resolve(name, []) for name in raw}


def _expand_matrices(raw: dict[str, Any], path: Path) -> list[tuple[str, dict[str, Any], dict[str, Any]]]:
    """Expand ``matrix = {seed = [0, 1]}`` stages into ``NAME[seed=0]``, ``NAME[seed=1]``.

    Matrix values become ``${seed}`` variables of that expansion. A reference ``@NAME`` to a
    matrix stage (in options, args or needs) means the expansion with the same values of the
    matrix keys both stages share, or the list of all expansions when they share none.
    """
    import itertools

    combos: dict[str, list[tuple[str, dict[str, Any]]]] = {}
    for sname, body in raw.items():
        matrix = body.get("matrix") if isinstance(body, dict) else None
        if matrix is None:
            combos[sname] = [(sname, {})]
            continue
        if not isinstance(matrix, dict) or not matrix or not all(isinstance(v, list) and v for v in matrix.values()):
            raise CorkitError(f"{path}: stage '{sname}': matrix must map names to non-empty lists, "
                              "e.g. matrix = {seed = [0, 1, 2]}")
        keys = list(matrix)
        combos[sname] = [(f"{sname}[{','.join(f'{k}={v}' for k, v in zip(keys, values))}]", dict(zip(keys, values)))
                         for values in itertools.product(*matrix.values())]

    def pick(ref: str, combo: dict[str, Any]) -> Any:
        target = ref[1:]
        if target not in combos or combos[target] == [(target, {})]:
            return ref
        shared = [k for k in combo if k in combos[target][0][1]]
        hits = [f"@{n}" for n, c in combos[target] if all(c[k] == combo[k] for k in shared)]
        return hits[0] if shared and len(hits) == 1 else hits

    def rewrite(value: Any, combo: dict[str, Any]) -> Any:
        if isinstance(value, list):
            out: list = []
            for v in value:
                r = rewrite(v, combo)
                out.extend(r if isinstance(r, list) and not isinstance(v, list) else [r])
            return out
        return pick(value, combo) if isinstance(value, str) and value.startswith("@") else value

    expanded = []
    for sname, body in raw.items():
        for name, combo in combos[sname]:
            if not isinstance(body, dict):
                expanded.append((name, combo, body))
                continue
            new = {k: rewrite(v, combo) for k, v in body.items() if k != "matrix"}
            if "needs" in new:
                new["needs"] = [n[1:] for n in rewrite([f"@{x}" for x in as_list(body["needs"])], combo)]
            expanded.append((name, combo, new))
    return expanded


def _substitute(value: Any, variables: dict[str, str], where: str) -> Any:
    if isinstance(value, list):
        return [_substitute(v, variables, where) for v in value]
    if not isinstance(value, str):
        return value

    def repl(m: re.Match) -> str:
        if m.group(1) not in variables:
            raise CorkitError(f"{where}: unknown variable '${{{m.group(1)}}}'; "
                              f"known: {', '.join(sorted(variables))}")
        return variables[m.group(1)]

    return _VAR.sub(repl, value)


def _apply_scale(stages: dict[str, Stage], scale: float, keys: list[str]) -> None:
    if scale <= 0:
        raise CorkitError(f"--scale must be positive, got {scale}")
    if scale == 1.0:
        return
    for st in stages.values():
        for k in keys:
            if isinstance(st.options.get(k), int) and not isinstance(st.options[k], bool):
                st.options[k] = max(1, int(round(st.options[k] * scale)))


def _apply_overrides(stages: dict[str, Stage], overrides: Iterable[str]) -> None:
    """``STAGE.OPTION=VALUE`` (VALUE in TOML syntax, or a bare word). STAGE may name a matrix
    stage as a whole (``agent``) or one expansion (``agent[algo=trc,seed=0]``)."""
    for item in overrides:
        sname, dot, rest = item.partition(".")
        key, eq, raw = rest.partition("=")
        if not eq or not dot or not key or not sname:
            raise CorkitError(f"override '{item}' must look like STAGE.OPTION=VALUE")
        targets = [sname] if sname in stages else [n for n in stages if n.startswith(f"{sname}[")]
        if not targets:
            raise CorkitError(f"override '{item}': unknown stage '{sname}'; known: {', '.join(stages)}")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw  # a bare word is a string
        for name in targets:
            stages[name].options[key] = value


def _refuse_shared_outputs(stages: dict[str, Stage], path: Path) -> None:
    """Two stages with one ``out`` would overwrite each other (a stage that ``extends`` another
    and forgets its own ``out`` is the easy way to get there): refused, naming both."""
    writers: dict[str, str] = {}
    for st in stages.values():
        out = st.options.get("out")
        if not isinstance(out, str):
            continue
        if out in writers:
            raise CorkitError(f"{path}: stages '{writers[out]}' and '{st.name}' both write '{out}'; "
                              f"give one of them its own out")
        writers[out] = st.name


def _toposort(stages: dict[str, Stage]) -> list[str]:
    order: list[str] = []
    state: dict[str, int] = {}  # 1 = visiting, 2 = done

    def visit(n: str, trail: list[str]) -> None:
        if state.get(n) == 2:
            return
        if state.get(n) == 1:
            cycle = trail[trail.index(n):] + [n]
            raise CorkitError(f"pipeline has a cycle: {' -> '.join(cycle)}")
        state[n] = 1
        for dep in stages[n].needs:
            visit(dep, trail + [n])
        state[n] = 2
        order.append(n)

    for n in stages:
        visit(n, [])
    return order
