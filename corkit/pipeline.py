"""Declarative, cached, resumable pipelines: the whole Safe CoR experiment in one TOML file.

A pipeline file names stages; each stage is one corkit command with its options::

    [pipeline]
    name = "quickstart"
    root = ".corkit/quickstart"          # where this pipeline's artefacts live
    scale = ["steps", "episodes"]         # options that `--scale X` multiplies

    [stages.reward-demos]
    command = "collect"
    expert = "reward"
    env = "point-goal1"
    controller = "greedy"
    episodes = 10
    dataset = "reward"
    root = "${root}/datasets"

    [stages.store]
    command = "store build"
    reward = "@reward-demos"              # the output of another stage
    ...

A value ``"@stage"`` is replaced by that stage's output (a dataset ref ``NAME@vK``, a store or
run directory, …) and makes the stage depend on it; ``needs = [...]`` adds order-only
dependencies. ``${root}``, ``${name}`` and keys of an optional ``[vars]`` table are substituted
in strings. ``args = [...]`` holds positional arguments.

Options are checked against the real command's parameters before anything runs, so a typo
fails at once with the list of known options. Stages run in dependency order, in-process,
through the same Typer commands a user types.

Caching: a stage's *key* hashes its command, its resolved options and the fingerprints
(content hashes) of the artefacts it reads. After a stage succeeds, its key and its output's
fingerprint are written atomically to ``ROOT/.pipeline/state.json``. A later run skips a stage
whose key is unchanged and whose output is still there with the same fingerprint; changing an
option therefore reruns exactly that stage and what depends on it. A stage is recorded only
when it finishes, so an interrupted pipeline resumes at the stage that was running.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shlex
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from corkit.errors import CorkitError

STATE_FILE = ".pipeline/state.json"
_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_-]*)\}")
_RESERVED = {"command", "needs", "args", "matrix"}


@dataclass
class Stage:
    name: str
    command: str  # e.g. "collect", "store build", "train"
    options: dict[str, Any]
    args: list[Any] = field(default_factory=list)
    needs: list[str] = field(default_factory=list)  # every upstream stage, refs and explicit

    def refs(self) -> list[str]:
        return [v[1:] for v in _walk(list(self.options.values()) + self.args)
                if isinstance(v, str) and v.startswith("@")]


@dataclass
class Pipeline:
    name: str
    path: Path
    root: Path
    stages: dict[str, Stage]  # in file order
    order: list[str]  # dependency order

    def downstream(self, name: str) -> list[str]:
        """``name`` and every stage that depends on it, in run order."""
        hit = {name}
        for s in self.order:
            if any(n in hit for n in self.stages[s].needs):
                hit.add(s)
        return [s for s in self.order if s in hit]


# ---------------------------------------------------------------------------- loading

def load(path: str | Path, *, scale: float = 1.0, overrides: Iterable[str] = (),
         commands: "CommandTable | None" = None) -> Pipeline:
    """Parse, substitute, validate and order a pipeline file. Raises CorkitError on any problem."""
    path = Path(path)
    if not path.is_file():
        raise CorkitError(f"pipeline file '{path}' not found")
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise CorkitError(f"{path}: invalid TOML: {exc}") from None
    head = doc.get("pipeline", {})
    name = str(head.get("name", path.stem))
    raw_stages = doc.get("stages")
    if not isinstance(raw_stages, dict) or not raw_stages:
        raise CorkitError(f"{path}: no [stages.NAME] tables")
    variables = {"name": name, **{k: str(v) for k, v in doc.get("vars", {}).items()}}
    variables["root"] = _substitute(str(head.get("root", f".corkit/{name}")), variables, f"{path}: root")
    unknown_top = set(doc) - {"pipeline", "stages", "vars"}
    if unknown_top:
        raise CorkitError(f"{path}: unknown table(s) {sorted(unknown_top)}; expected pipeline, vars, stages")

    stages: dict[str, Stage] = {}
    for sname, combo, body in _expand_matrices(raw_stages, path):
        if not isinstance(body, dict) or "command" not in body:
            raise CorkitError(f"{path}: stage '{sname}' needs a 'command' (e.g. command = \"collect\")")
        local = {**variables, **{k: str(v) for k, v in combo.items()}}
        opts = {k: _substitute(v, local, f"stage '{sname}' option '{k}'")
                for k, v in body.items() if k not in _RESERVED}
        args = [_substitute(v, local, f"stage '{sname}' args") for v in _as_list(body.get("args", []))]
        stages[sname] = Stage(sname, str(body["command"]), opts, args, list(_as_list(body.get("needs", []))))

    _apply_scale(stages, float(scale), [str(k) for k in head.get("scale", [])])
    _apply_overrides(stages, overrides)
    for st in stages.values():
        for dep in st.refs() + st.needs:
            if dep not in stages:
                raise CorkitError(f"stage '{st.name}' refers to unknown stage '{dep}'; "
                                  f"known: {', '.join(stages)}")
        st.needs = list(dict.fromkeys(st.needs + st.refs()))
    order = _toposort(stages)
    table = commands or CommandTable.corkit()
    for st in stages.values():
        table.validate(st)
    return Pipeline(name, path, Path(variables["root"]), stages, order)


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
                new["needs"] = [n[1:] for n in rewrite([f"@{x}" for x in _as_list(body["needs"])], combo)]
            expanded.append((name, combo, new))
    return expanded


def _as_list(v: Any) -> list:
    return list(v) if isinstance(v, (list, tuple)) else [v]


def _walk(values: list) -> Iterable[Any]:
    for v in values:
        if isinstance(v, list):
            yield from _walk(v)
        else:
            yield v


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
    for item in overrides:
        target, eq, raw = item.partition("=")
        sname, dot, key = target.partition(".")
        if not eq or not dot or not key:
            raise CorkitError(f"override '{item}' must look like STAGE.OPTION=VALUE")
        if sname not in stages:
            raise CorkitError(f"override '{item}': unknown stage '{sname}'; known: {', '.join(stages)}")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw  # a bare word is a string
        stages[sname].options[key] = value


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


# ---------------------------------------------------------------------------- commands

class CommandTable:
    """Maps a stage's command to the Typer/click command that runs it and to its output."""

    def __init__(self, app: Any, artefacts: dict[str, Artefact]):
        import typer.main

        self.root = typer.main.get_command(app)
        self.artefacts = artefacts

    @classmethod
    def corkit(cls) -> "CommandTable":
        from corkit.cli.main import app

        return cls(app, CORKIT_OUTPUTS)

    def command(self, name: str):
        cmd = self.root
        for part in name.split():
            sub = getattr(cmd, "commands", {}).get(part)
            if sub is None:
                known = ", ".join(sorted(getattr(cmd, "commands", {})))
                raise CorkitError(f"unknown command '{name}'; known at '{part}': {known}")
            cmd = sub
        if hasattr(cmd, "commands"):
            raise CorkitError(f"'{name}' is a group; name one of its commands: {', '.join(sorted(cmd.commands))}")
        return cmd

    def validate(self, stage: Stage) -> None:
        cmd = self.command(stage.command)
        known = self._option_names(cmd)
        for key in stage.options:
            if _flag(key) not in known:
                raise CorkitError(f"stage '{stage.name}': unknown option '{key}' for 'corkit {stage.command}'; "
                                  f"known: {', '.join(sorted(o[2:] for o in known))}")

    @staticmethod
    def _option_names(cmd) -> set[str]:
        names: set[str] = set()
        for p in cmd.params:
            names.update(o for o in list(p.opts) + list(getattr(p, "secondary_opts", [])) if o.startswith("--"))
        return names - {"--help"}

    def argv(self, stage: Stage, resolved_opts: dict[str, Any], resolved_args: list[Any]) -> list[str]:
        cmd = self.command(stage.command)
        flags = {}
        for p in cmd.params:
            for o in p.opts:
                flags[o] = p
        argv = stage.command.split()
        for key, value in resolved_opts.items():
            opt = _flag(key)
            param = flags.get(opt)
            if isinstance(value, bool) and param is not None and getattr(param, "is_flag", False):
                if value:
                    argv.append(opt)
                elif param.secondary_opts:
                    argv.append(param.secondary_opts[0])
                continue
            for v in _as_list(value):
                argv += [opt, str(v)]
        argv += [str(a) for a in _walk(resolved_args)]
        return argv

    def run(self, argv: list[str]) -> int:
        code = self.root.main(argv, prog_name="corkit", standalone_mode=False)
        return int(code or 0)

    def output(self, stage: Stage, opts: dict[str, Any], args: list[Any]) -> str | None:
        art = self.artefacts.get(stage.command)
        return art.output(opts, args) if art else None

    def still_valid(self, stage: Stage, opts: dict[str, Any], entry: dict[str, Any]) -> bool:
        """A recorded output is still valid if it is there unchanged (or the command leaves none)."""
        if stage.command not in self.artefacts:
            return True
        recorded = entry.get("fingerprint")
        return recorded is not None and recorded == self.fingerprint(stage, opts, entry.get("output"))

    def artefact(self, stage: Stage) -> Artefact | None:
        return self.artefacts.get(stage.command)

    def fingerprint(self, stage: Stage, opts: dict[str, Any], out: str | None) -> str | None:
        art = self.artefacts.get(stage.command)
        if out is None or art is None:
            return None
        return art.fingerprint(opts, out)


def _flag(key: str) -> str:
    return "--" + key.replace("_", "-")


@dataclass(frozen=True)
class Artefact:
    """What a command leaves behind: its name (passed to downstream stages) and its content id."""

    output: Callable[[dict[str, Any], list[Any]], str | None]
    fingerprint: Callable[[dict[str, Any], str], str | None] = lambda opts, out: fingerprint(out)
    # the directory the command creates (and refuses to overwrite): moved aside before a rerun
    creates: Callable[[dict[str, Any]], str | None] = lambda opts: None
    # argv that continues an interrupted attempt from what it left, or None to start over
    resume: Callable[[dict[str, Any]], list[str] | None] = lambda opts: None


def _dataset_ref(opts: dict[str, Any], args: list[Any]) -> str:
    from corkit.demos import load as load_dataset

    return load_dataset(str(opts["dataset"]), root=opts.get("root")).ref


def _dataset_hash(opts: dict[str, Any], ref: str) -> str | None:
    from corkit.demos import load as load_dataset

    try:
        return load_dataset(ref, root=opts.get("root")).content_hash
    except CorkitError:
        return None


def _store_hash(opts: dict[str, Any], path: str) -> str | None:
    import corkit.store

    try:
        return corkit.store.open(path).content_hash  # the expert states, not the fitted statistics
    except CorkitError:
        return None


def _run_hash(opts: dict[str, Any], run: str) -> str | None:
    # checkpoints and config only: eval.json and reports written into the run later don't count
    parts = [fingerprint(str(Path(run) / "checkpoints")), fingerprint(str(Path(run) / "config.toml"))]
    return None if None in parts else hashlib.sha256("".join(parts).encode()).hexdigest()


def _train_resume(opts: dict[str, Any]) -> list[str] | None:
    run = Path(str(opts.get("out", "")))
    if not opts.get("out") or not any(run.glob("checkpoints/*")):
        return None
    argv = ["train", "--resume", str(run)]
    return argv + (["--steps", str(opts["steps"])] if "steps" in opts else [])


def _eval_output(opts: dict[str, Any], args: list[Any]) -> str | None:
    if opts.get("json"):
        return str(opts["json"])
    return str(Path(opts["run"]) / "eval.json") if opts.get("run") else None


# What each corkit command leaves behind, so that downstream stages can read it.
CORKIT_OUTPUTS: dict[str, Artefact] = {
    "collect": Artefact(_dataset_ref, _dataset_hash),
    "store build": Artefact(lambda o, a: str(o["out"]), _store_hash, creates=lambda o: o.get("out")),
    "fit": Artefact(lambda o, a: str(o["store"])),
    "train": Artefact(lambda o, a: str(o.get("out") or o.get("resume")), _run_hash,
                      creates=lambda o: o.get("out"), resume=_train_resume),
    "eval": Artefact(_eval_output),
    "report": Artefact(lambda o, a: str(o.get("out", "report"))),
}


# ---------------------------------------------------------------------------- state & caching

def fingerprint(output: str | None) -> str | None:
    """Content hash of a file or a directory tree (hidden files skipped); None if it is gone."""
    if output is None:
        return None
    p = Path(output)
    if not p.exists():
        return None
    h = hashlib.sha256()
    files = [p] if p.is_file() else sorted(f for f in p.rglob("*") if f.is_file()
                                          and not any(part.startswith(".") for part in f.relative_to(p).parts))
    for f in files:
        h.update(str(f.relative_to(p) if p.is_dir() else f.name).encode())
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


class State:
    """ROOT/.pipeline/state.json: what each finished stage was run with and produced."""

    def __init__(self, root: Path):
        self.path = root / STATE_FILE
        self.stages: dict[str, dict[str, Any]] = {}
        if self.path.exists():
            try:
                self.stages = json.loads(self.path.read_text())["stages"]
            except (json.JSONDecodeError, KeyError) as exc:
                raise CorkitError(f"corrupt pipeline state '{self.path}' ({exc}); delete it to start over") from None

    def record(self, name: str, entry: dict[str, Any]) -> None:
        self.stages[name] = entry
        self._write()

    def forget(self, name: str) -> None:
        if self.stages.pop(name, None) is not None:
            self._write()

    def _write(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps({"stages": self.stages}, indent=2, sort_keys=True))
        os.replace(tmp, self.path)


def _resolve(value: Any, outputs: dict[str, str | None], stage: str) -> Any:
    if isinstance(value, list):
        return [_resolve(v, outputs, stage) for v in value]
    if isinstance(value, str) and value.startswith("@"):
        out = outputs.get(value[1:])
        if out is None:
            raise CorkitError(f"stage '{stage}' needs the output of '{value[1:]}', which has not run; "
                              "run the pipeline without --only first")
        return out
    return value


def _move_aside(root: Path, stage: str, path: Path) -> Path:
    """Keep a stale output (never delete what a user may want) under ROOT/.pipeline/replaced/."""
    dest = root / ".pipeline" / "replaced" / f"{stage}-{time.strftime('%Y%m%d-%H%M%S')}-{path.name}"
    dest.parent.mkdir(parents=True, exist_ok=True)
    os.replace(path, dest)
    return dest


def stage_key(stage: Stage, opts: dict[str, Any], args: list[Any], upstream_prints: dict[str, Any]) -> str:
    blob = json.dumps({"command": stage.command, "options": opts, "args": args,
                       "upstream": upstream_prints}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# ---------------------------------------------------------------------------- running

STATUSES = ("pending", "cached", "running", "done", "failed", "skipped")


@dataclass
class StageResult:
    name: str
    command: str
    status: str = "pending"
    seconds: float = 0.0
    output: str | None = None
    message: str = ""


def plan(pipe: Pipeline, *, only: str | None = None, start: str | None = None,
         force: bool = False, commands: CommandTable | None = None) -> list[StageResult]:
    """What a run would do now: each stage marked cached or pending (nothing runs)."""
    return _execute(pipe, only=only, start=start, force=force, commands=commands, dry=True)


def run(pipe: Pipeline, *, only: str | None = None, start: str | None = None, force: bool = False,
        commands: CommandTable | None = None,
        on_update: Callable[[list[StageResult]], None] | None = None) -> list[StageResult]:
    """Run the pipeline; returns one result per stage. Raises CorkitError naming a failed stage."""
    return _execute(pipe, only=only, start=start, force=force, commands=commands, on_update=on_update)


def _execute(pipe, *, only, start, force, commands, dry=False, on_update=None) -> list[StageResult]:
    table = commands or CommandTable.corkit()
    for sel in (only, start):
        if sel is not None and sel not in pipe.stages:
            raise CorkitError(f"unknown stage '{sel}'; known: {', '.join(pipe.order)}")
    selected = [only] if only else pipe.order
    forced = set(pipe.order) if force else set(pipe.downstream(start)) if start else set()
    if only and force:
        forced = {only}
    state = State(pipe.root)
    results = {n: StageResult(n, pipe.stages[n].command) for n in pipe.order}
    outputs: dict[str, str | None] = {n: e.get("output") for n, e in state.stages.items()}
    prints: dict[str, str | None] = {n: e.get("fingerprint") for n, e in state.stages.items()}
    notify = (lambda: on_update(list(results.values()))) if on_update else (lambda: None)

    for name in pipe.order:
        res = results[name]
        st = pipe.stages[name]
        if name not in selected:
            res.status = "skipped"
            continue
        try:
            opts = {k: _resolve(v, outputs, name) for k, v in st.options.items()}
            args = _resolve(st.args, outputs, name)
        except CorkitError as exc:
            if dry:  # upstream will run first in a real run
                res.status, res.message = "pending", "waits for upstream"
                continue
            raise
        key = stage_key(st, opts, args, {d: prints.get(d) for d in st.needs})
        prev = state.stages.get(name)
        if name not in forced and prev and prev.get("key") == key and table.still_valid(st, opts, prev):
            res.status, res.output, res.seconds = "cached", prev.get("output"), 0.0
            res.message = "inputs unchanged"
            notify()
            continue
        if dry:
            res.status = "pending"
            res.message = "forced" if name in forced else ("changed" if prev else "never run")
            # downstream keys would change: mark their upstream fingerprint unknown
            prints[name] = f"pending:{key}"
            continue
        res.status = "running"
        argv = table.argv(st, opts, args)
        art = table.artefact(st)
        resumed = art.resume(opts) if art and prev and prev.get("started") == key else None
        if resumed:
            argv, res.message = resumed, "resuming the interrupted attempt"
        elif art and art.creates(opts) and Path(str(art.creates(opts))).exists():
            res.message = f"earlier output moved to {_move_aside(pipe.root, name, Path(str(art.creates(opts))))}"
        notify()
        # until it finishes, a re-running stage has no valid output, only a started attempt
        state.record(name, {"started": key})
        t0 = time.perf_counter()
        try:
            code = table.run(argv)
        except CorkitError:
            code = 2
        res.seconds = time.perf_counter() - t0
        if code != 0:
            res.status, res.message = "failed", f"`corkit {shlex.join(argv)}` exited {code}"
            notify()
            raise CorkitError(f"stage '{name}' failed: {res.message}; fix it and rerun — "
                              "finished stages stay cached", exit_code=1)
        out = table.output(st, opts, args)
        res.status, res.output = "done", out
        outputs[name], prints[name] = out, table.fingerprint(st, opts, out)
        state.record(name, {"key": key, "output": out, "fingerprint": prints[name],
                            "command": shlex.join(argv), "seconds": round(res.seconds, 3),
                            "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
        notify()
    return list(results.values())
