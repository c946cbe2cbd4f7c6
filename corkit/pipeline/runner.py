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


class _Execution:
    """One pass over a pipeline's stages (a plan when ``dry``); each step is a method."""

    def __init__(self, pipe: Pipeline, commands: CommandTable, only, start, force, dry, on_update):
        for sel in (only, start):
            if sel is not None and sel not in pipe.stages:
                raise CorkitError(f"unknown stage '{sel}'; known: {', '.join(pipe.order)}")
        self.pipe, self.table, self.dry, self.on_update = pipe, commands, dry, on_update
        self.selected = [only] if only else pipe.order
        if only and force:
            self.forced = {only}
        else:
            self.forced = set(pipe.order) if force else set(pipe.downstream(start)) if start else set()
        self.state = State(pipe.root)
        self.results = {n: StageResult(n, pipe.stages[n].command) for n in pipe.order}
        self.outputs: dict[str, str | None] = {n: e.get("output") for n, e in self.state.stages.items()}
        self.prints: dict[str, str | None] = {n: e.get("fingerprint") for n, e in self.state.stages.items()}

    def notify(self) -> None:
        if self.on_update:
            self.on_update(list(self.results.values()))

    def all(self) -> list[StageResult]:
        for name in self.pipe.order:
            self.stage(name)
        return list(self.results.values())

    def stage(self, name: str) -> None:
        res, st = self.results[name], self.pipe.stages[name]
        if name not in self.selected:
            res.status = "skipped"
            return
        inputs = self.resolve_inputs(name)
        if inputs is None:
            return
        opts, args = inputs
        key = stage_key(st, opts, args, {d: self.prints.get(d) for d in st.needs})
        prev = self.state.stages.get(name)
        if name not in self.forced and prev and prev.get("key") == key and self.table.still_valid(st, opts, prev):
            res.status, res.output, res.seconds, res.message = "cached", prev.get("output"), 0.0, "inputs unchanged"
            self.notify()
        elif self.dry:
            res.status = "pending"
            res.message = "forced" if name in self.forced else ("changed" if prev else "never run")
            self.prints[name] = f"pending:{key}"  # downstream keys would change: upstream unknown
        else:
            self.launch(name, opts, args, key, prev)

    def resolve_inputs(self, name: str) -> tuple[dict, list] | None:
        """The stage's options and arguments with ``@STAGE`` replaced by upstream outputs."""
        st = self.pipe.stages[name]
        try:
            return {k: resolve(v, self.outputs, name) for k, v in st.options.items()}, \
                resolve(st.args, self.outputs, name)
        except CorkitError:
            if self.dry:  # upstream will run first in a real run
                self.results[name].status, self.results[name].message = "pending", "waits for upstream"
                return None
            raise

    def command_line(self, name: str, opts: dict, args: list, key: str, prev: dict | None) -> list[str]:
        """argv for the stage: a resume of an interrupted attempt, else a fresh run (an earlier
        output it would refuse to overwrite is moved aside first)."""
        st, res = self.pipe.stages[name], self.results[name]
        art = self.table.artefact(st)
        resumed = art.resume(opts) if art and prev and prev.get("started") == key else None
        if resumed:
            res.message = "resuming the interrupted attempt"
            return resumed
        created = art.creates(opts) if art else None
        if created and Path(str(created)).exists():
            res.message = f"earlier output moved to {move_aside(self.pipe.root, name, Path(str(created)))}"
        return self.table.argv(st, opts, args)

    def launch(self, name: str, opts: dict, args: list, key: str, prev: dict | None) -> None:
        st, res = self.pipe.stages[name], self.results[name]
        res.status = "running"
        argv = self.command_line(name, opts, args, key, prev)
        self.notify()
        # until it finishes, a re-running stage has no valid output, only a started attempt
        self.state.record(name, {"started": key})
        t0 = time.perf_counter()
        try:
            code = self.table.run(argv)
        except CorkitError:
            code = 2
        res.seconds = time.perf_counter() - t0
        if code != 0:
            res.status, res.message = "failed", f"`corkit {shlex.join(argv)}` exited {code}"
            self.notify()
            raise CorkitError(f"stage '{name}' failed: {res.message}; fix it and rerun — "
                              "finished stages stay cached", exit_code=1)
        out = self.table.output(st, opts, args)
        res.status, res.output = "done", out
        self.outputs[name], self.prints[name] = out, self.table.fingerprint(st, opts, out)
        self.state.record(name, {"key": key, "output": out, "fingerprint": self.prints[name],
                                 "command": shlex.join(argv), "seconds": round(res.seconds, 3),
                                 "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
        self.notify()


def _execute(pipe, *, only, start, force, commands, dry=False, on_update=None) -> list[StageResult]:
    return _Execution(pipe, commands, only, start, force, dry, on_update).all()
