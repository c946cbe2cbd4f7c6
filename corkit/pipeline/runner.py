"""Running a pipeline: dependency order, caching by content, resume, and stage results.

A run is an :class:`_Execution`: for each stage in dependency order it resolves the inputs,
checks the cache, and — when the stage must run — records that it *started* and hands a
:class:`Job` (the stage, its resolved options and its command line) to an executor. The
default executor runs each job here, in-process, one after the other; another executor (Ray,
:mod:`corkit.pipeline.ray_executor`) runs every job whose inputs are ready at the same time,
elsewhere. Either way only this process writes the state file: an executor reports each job's
exit code back, and :meth:`_Execution.finish` records the output and its fingerprint.
"""

from __future__ import annotations

import shlex
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol

from corkit.errors import CorkitError
from corkit.pipeline.commands import CommandTable
from corkit.pipeline.spec import Pipeline
from corkit.pipeline.stage import Stage
from corkit.pipeline.published import Published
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


@dataclass
class Job:
    """One stage to run: everything an executor (here or on another machine) needs."""

    name: str
    stage: Stage
    opts: dict[str, Any]       # resolved: ``@STAGE`` replaced by upstream outputs
    args: list[Any]
    key: str                   # the stage key recorded as ``started`` and, on success, as ``key``
    argv: list[str]            # the command line chosen now (fresh, or a resume of an earlier attempt)
    root: str                  # the pipeline's root (where outputs are moved aside)
    needs: list[str] = field(default_factory=list)


class Executor(Protocol):
    """Runs an execution's jobs: ``drive`` calls ``execution.prepare(name)`` for stages whose
    upstream stages have finished and ``execution.finish(job, code, seconds, error)`` for each
    job that ran; it raises :meth:`_Execution.failure` when a job failed."""

    name: str

    def connect(self) -> None: ...

    def drive(self, execution: "_Execution") -> None: ...


class LocalExecutor:
    """The default: every job in this process, one after the other, in dependency order."""

    name = "local"

    def connect(self) -> None:
        pass

    def drive(self, execution: "_Execution") -> None:
        for name in execution.pipe.order:
            job = execution.prepare(name)
            if job is None:
                continue
            t0 = time.perf_counter()
            try:
                code = execution.table.run(job.argv)
            except CorkitError:
                code = 2
            execution.finish(job, code, time.perf_counter() - t0)
            if execution.failed:
                raise execution.failure()


def plan(pipe: Pipeline, *, commands: CommandTable, only: str | None = None,
         start: str | None = None, force: bool = False, targets: list[str] | None = None) -> list[StageResult]:
    """What a run would do now: each stage marked cached or pending (nothing runs)."""
    return _Execution(pipe, commands, only, start, force, True, None, targets).all()


def run(pipe: Pipeline, *, commands: CommandTable, only: str | None = None,
        start: str | None = None, force: bool = False,
        on_update: Callable[[list[StageResult]], None] | None = None,
        executor: Executor | None = None, targets: list[str] | None = None) -> list[StageResult]:
    """Run the pipeline; returns one result per stage. Raises CorkitError naming a failed stage.

    ``targets``: run only these stages (a matrix stage's name: all its cells) and what they need.
    ``executor``: where the stages run (default :class:`LocalExecutor`: here, in order). It
    connects before any stage starts, so an unreachable cluster fails before anything runs."""
    executor = executor or LocalExecutor()
    execution = _Execution(pipe, commands, only, start, force, False, on_update, targets)
    executor.connect()
    executor.drive(execution)
    return list(execution.results.values())


class _Execution:
    """One pass over a pipeline's stages (a plan when ``dry``); each step is a method."""

    def __init__(self, pipe: Pipeline, commands: CommandTable, only, start, force, dry, on_update,
                 targets: list[str] | None = None):
        for sel in (only, start):
            if sel is not None and sel not in pipe.stages:
                raise CorkitError(f"unknown stage '{sel}'; known: {', '.join(pipe.order)}")
        if only and targets:
            raise CorkitError("--only runs one stage, --target a stage and what it needs: use one of them")
        self.pipe, self.table, self.dry, self.on_update = pipe, commands, dry, on_update
        self.selected = [only] if only else pipe.order
        if targets:
            named = []
            for t in targets:
                hits = pipe.expand(t)
                if not hits:
                    groups = sorted({s.split("[")[0] for s in pipe.order})
                    raise CorkitError(f"unknown --target '{t}'; known: {', '.join(groups)}")
                named += hits
            self.selected = pipe.upstream(named)
        if only and force:
            self.forced = {only}
        else:
            self.forced = set(pipe.order) if force else set(pipe.downstream(start)) if start else set()
        if targets:
            self.forced &= set(self.selected)
        self.state = State(pipe.root)
        self.results = {n: StageResult(n, pipe.stages[n].command) for n in pipe.order}
        self.outputs: dict[str, str | None] = {n: e.get("output") for n, e in self.state.stages.items()}
        self.prints: dict[str, str | None] = {n: e.get("fingerprint") for n, e in self.state.stages.items()}
        self.failed: list[str] = []  # stages whose job failed, in the order they failed
        # results = "…": finished runs publish their small files; a sweep resumes from them
        self.published = Published(pipe) if pipe.results is not None else None
        self.restorable = self.published.restorable(self.selected) if self.published else set()

    def notify(self) -> None:
        if self.on_update:
            self.on_update(list(self.results.values()))

    def all(self) -> list[StageResult]:
        """The plan (``dry``): each stage cached or pending, nothing runs."""
        for name in self.pipe.order:
            self.prepare(name)
        return list(self.results.values())

    def prepare(self, name: str) -> Job | None:
        """Resolve the stage, check the cache; a :class:`Job` when it must run now (not in a plan)."""
        res, st = self.results[name], self.pipe.stages[name]
        if name not in self.selected:
            res.status = "skipped"
            return None
        inputs = self.resolve_inputs(name)
        if inputs is None:
            return None
        opts, args = inputs
        key = stage_key(st, opts, args, {d: self.prints.get(d) for d in st.needs})
        prev = self.state.stages.get(name)
        if name not in self.forced and prev and prev.get("key") == key and self.table.still_valid(st, opts, prev):
            res.status, res.output, res.seconds, res.message = "cached", prev.get("output"), 0.0, "inputs unchanged"
            if self.published is not None and not self.dry:
                self.published.publish(name, prev.get("output"))  # a run finished before publishing
            self.notify()
            return None
        if name not in self.forced and name in self.restorable:
            res.status, res.seconds, res.message = "cached", 0.0, f"from {self.pipe.results}"
            if self.dry:  # what restore() would record, so the plan reads the stages after it too
                res.output = self.outputs[name] = str(self.pipe.root / self.published.stages[name]["output"])
                self.prints[name] = self.published.fingerprint(name)
            else:
                self.restore(name, key, opts)
            self.notify()
            return None
        if self.dry:
            res.status = "pending"
            res.message = "forced" if name in self.forced else ("changed" if prev else "never run")
            self.prints[name] = f"pending:{key}"  # downstream keys would change: upstream unknown
            return None
        return self.begin(name, opts, args, key, prev)

    def restore(self, name: str, key: str, opts: dict) -> None:
        """Take a published stage's files instead of running it (a local output in the way is
        moved aside first, never overwritten) and record it as done."""
        st = self.pipe.stages[name]
        art = self.table.artefact(st)
        created = Path(str(art.creates(opts))) if art and art.creates(opts) else None
        if created is not None and not self.published.only_published(created):
            move_aside(self.pipe.root, name, created)  # a local attempt (checkpoints): kept, not mixed in
        out = self.published.restore(name)
        self.results[name].output = self.outputs[name] = out
        self.prints[name] = self.published.fingerprint(name)
        self.state.record(name, {"key": key, "output": out, "fingerprint": self.prints[name],
                                 "restored_from": str(self.pipe.results),
                                 "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})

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

    def begin(self, name: str, opts: dict, args: list, key: str, prev: dict | None) -> Job:
        """Mark the stage running and record that it started; the job an executor runs."""
        st, res = self.pipe.stages[name], self.results[name]
        res.status = "running"
        argv = self.command_line(name, opts, args, key, prev)
        self.notify()
        # until it finishes, a re-running stage has no valid output, only a started attempt
        self.state.record(name, {"started": key})
        return Job(name, st, opts, args, key, argv, str(self.pipe.root), list(st.needs))

    def finish(self, job: Job, code: int, seconds: float, error: str = "", argv: list[str] | None = None) -> None:
        """Record what a job did: on success its output and fingerprint (the stage is then cached),
        on failure the stage stays 'started' (a rerun resumes it) and is marked failed.
        ``argv``: the command line the job really ran, when its executor chose another (a resume)."""
        st, res, name = job.stage, self.results[job.name], job.name
        argv = argv or job.argv
        res.seconds = seconds
        if code != 0:
            res.status = "failed"
            res.message = f"`corkit {shlex.join(argv)}` exited {code}" + (f": {error}" if error else "")
            self.failed.append(name)
            self.notify()
            return
        out = self.table.output(st, job.opts, job.args)
        res.status, res.output = "done", out
        self.outputs[name], self.prints[name] = out, self.table.fingerprint(st, job.opts, out)
        self.state.record(name, {"key": job.key, "output": out, "fingerprint": self.prints[name],
                                 "command": shlex.join(argv), "seconds": round(res.seconds, 3),
                                 "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
        if self.published is not None:
            self.published.publish(name, out)
        self.notify()

    def failure(self) -> CorkitError:
        """The error a run raises after a job failed (every failed stage, with its message)."""
        if len(self.failed) == 1:
            name = self.failed[0]
            return CorkitError(f"stage '{name}' failed: {self.results[name].message}; fix it and rerun — "
                               "finished stages stay cached", exit_code=1)
        lines = "; ".join(f"'{n}': {self.results[n].message}" for n in self.failed)
        return CorkitError(f"{len(self.failed)} stages failed: {lines}; fix them and rerun — "
                           "finished stages stay cached", exit_code=1)


def worker_argv(table: CommandTable, job: Job) -> tuple[list[str], str]:
    """The command line a job runs where it lands (another process, maybe a retry after its
    worker died): a resume when the stage's artefact can continue what an earlier attempt left,
    else the job's own command line, with an output it would refuse to overwrite moved aside.

    The driver has already moved a stale output aside before the first attempt, so a first
    attempt finds nothing to resume and runs ``job.argv``; a retry finds the checkpoints of the
    attempt that died and continues from them, exactly as a rerun of the pipeline would."""
    art = table.artefact(job.stage)
    resumed = art.resume(job.opts) if art else None
    if resumed:
        return resumed, "resumed the attempt of a worker that died" if resumed != job.argv else ""
    created = art.creates(job.opts) if art else None
    if created and Path(str(created)).exists():  # a died attempt's output without a checkpoint
        moved = move_aside(Path(job.root), job.name, Path(str(created)))
        return job.argv, f"output of a worker that died moved to {moved}"
    return job.argv, ""

