"""Running a pipeline: dependency order, caching by content, resume, and stage results."""

from __future__ import annotations

import shlex
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from corkit.errors import CorkitError
from corkit.pipeline.commands import CommandTable
from corkit.pipeline.spec import Pipeline
from corkit.pipeline.state import State, move_aside, resolve, stage_key


STATUSES = ("pending", "cached", "running", "done", "failed", "skipped")


@dataclass
class StageResult:
    name: str
    command: str
    status: str = "pending"
    seconds: float = 0.0
    output: str | None = None
    message: str = ""


def plan(pipe: Pipeline, *, commands: CommandTable, only: str | None = None,
         start: str | None = None, force: bool = False) -> list[StageResult]:
    """What a run would do now: each stage marked cached or pending (nothing runs)."""
    return _execute(pipe, only=only, start=start, force=force, commands=commands, dry=True)


def run(pipe: Pipeline, *, commands: CommandTable, only: str | None = None,
        start: str | None = None, force: bool = False,
        on_update: Callable[[list[StageResult]], None] | None = None) -> list[StageResult]:
    """Run the pipeline; returns one result per stage. Raises CorkitError naming a failed stage."""
    return _execute(pipe, only=only, start=start, force=force, commands=commands, on_update=on_update)


def _execute(pipe, *, only, start, force, commands, dry=False, on_update=None) -> list[StageResult]:
    table = commands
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
            opts = {k: resolve(v, outputs, name) for k, v in st.options.items()}
            args = resolve(st.args, outputs, name)
        except CorkitError:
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
            res.message = f"earlier output moved to {move_aside(pipe.root, name, Path(str(art.creates(opts))))}"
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
