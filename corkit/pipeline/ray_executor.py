"""``corkit pipeline run FILE --executor ray``: the stages as Ray tasks, many at once.

The driver (the ``corkit pipeline run`` process) does everything it does locally — resolves
inputs, checks the cache, decides resume or fresh, moves stale outputs aside, records
``started`` — and then, instead of running the stage's command itself, submits it as a Ray
task (``num_cpus = --cpus-per-cell``, 1 by default). Every stage whose upstream stages have
finished is submitted at once, so the cells of a matrix (seeds × algorithms) run side by side
on as many CPUs as the cluster has. When a task ends the driver, and only the driver, records
the result in ``ROOT/.pipeline/state.json``: the stage key, the output and its fingerprint are
exactly those of a local run, so a pipeline run under one executor is cached under the other.

Failure and interruption:

* a stage whose command fails (non-zero exit, an exception) is reported with its stage name
  and error; the stages not downstream of it keep running and are recorded (cached), the
  ones downstream are skipped; the run then fails naming every failed stage;
* a worker process that dies (``kill -9``, a lost node) is retried by Ray (``max_retries``);
  the retry runs :func:`corkit.pipeline.runner.worker_argv`, which resumes from the
  checkpoints the dead attempt left (``train --resume``), as a rerun of the pipeline would;
* a killed driver leaves its running stages marked ``started``; running the pipeline again
  resumes them.

Order: the driver keeps at most as many cells in flight as the cluster has room for (CPUs ÷
``--cpus-per-cell`` at the start) and fills a free slot with the next prepared stage in
:func:`submission_order` — every stage that is not a ``train`` first (evaluations,
collections, fits, reports: minutes at most), then trains in file order. Ray itself runs
queued tasks first come, first served, so submitting every ready stage at once left a cell's
evaluation behind every training queued before it finished: in a long sweep no run was
evaluated (and published) until all had trained.

Workers need the same corkit installation and see the same files at the same paths (one
machine, or a shared file system on a cluster); each task runs in the driver's working
directory with the driver's ``CORKIT_*`` environment variables. What a stage prints (progress,
its tables, an error line) is kept in ``ROOT/.pipeline/logs/STAGE.log`` instead of the
driver's terminal, where the output of many cells would interleave; the driver prints one
line per stage as it starts and ends, and a failed stage's error line.
"""

from __future__ import annotations

import contextlib
import io
import os
import shlex
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from corkit import fsio
from corkit.errors import CorkitError
from corkit.pipeline.runner import Job, _Execution, worker_argv

EXTRA_HINT = "pip install 'corkit[ray]' (or pip install 'ray>=2.9')"
# A worker that dies is retried this many times, each retry resuming from the last checkpoint.
MAX_RETRIES = 3


def import_ray():
    """The ``ray`` module, or a one-line error naming the extra that installs it."""
    try:
        import ray
    except ImportError:
        raise CorkitError(f"--executor ray needs Ray, which is not installed: {EXTRA_HINT}; "
                          "or run without --executor (the local executor needs nothing)") from None
    return ray


@dataclass
class CellResult:
    """What a task reports back to the driver."""

    code: int
    seconds: float
    argv: list[str]
    error: str = ""   # the command's last error line, or the exception
    note: str = ""    # e.g. "resumed the attempt of a worker that died"


def _last_error(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    return (errors or lines or [""])[-1]


def log_path(root: str, stage: str) -> Path:
    """Where a stage's output (progress, tables, errors) is kept when it ran on a worker."""
    return Path(root) / ".pipeline" / "logs" / f"{stage}.log"


def run_cell(factory: Callable[[], Any], job: Job, cwd: str, env: dict[str, str]) -> CellResult:
    """Run one job in this process (a Ray worker): the command table comes from ``factory``
    (a module-level function of the CLI, so it travels by name), the command line from
    :func:`worker_argv` (a resume after a dead attempt). The command's output goes to
    :func:`log_path`, not to the driver's terminal, where many cells would interleave."""
    os.chdir(cwd)
    os.environ.update(env)
    table = factory()
    argv, note = worker_argv(table, job)
    captured = io.StringIO()
    start = time.perf_counter()
    try:
        with contextlib.redirect_stdout(captured), contextlib.redirect_stderr(captured):
            code = table.run(argv)
        error = _last_error(captured.getvalue()) if code else ""
    except CorkitError as exc:
        code, error = 2, str(exc)
    except SystemExit as exc:  # a command that calls sys.exit
        code = exc.code if isinstance(exc.code, int) else 1
        error = "" if code == 0 else str(exc.code or "")
    finally:
        log = log_path(job.root, job.name)
        with contextlib.suppress(OSError):
            log.parent.mkdir(parents=True, exist_ok=True)
            fsio.write_text(log, f"$ corkit {shlex.join(argv)}\n{captured.getvalue()}")
    return CellResult(int(code or 0), time.perf_counter() - start, argv, error, note)


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """A ``HOST:PORT`` (or ``ray://HOST:PORT``) that accepts no connection fails here, in one
    line, instead of inside Ray's connection retries."""
    target = address.split("://", 1)[-1]
    host, sep, port = target.rpartition(":")
    if not sep or not port.isdigit() or not host:
        return  # "auto", "local" and other forms: ray.init decides
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as exc:
        raise CorkitError(f"cannot reach the Ray cluster at --address {address} ({exc.strerror or exc}); "
                          "start it with `ray start --head` on that machine, check the address, or drop "
                          "--address to run on a local Ray") from None


class RayExecutor:
    """Runs the stages as Ray tasks (see the module docstring)."""

    name = "ray"

    def __init__(self, address: str | None = None, cpus_per_cell: float = 1.0,
                 max_retries: int = MAX_RETRIES, poll_s: float = 1.0):
        if not cpus_per_cell > 0:
            raise CorkitError(f"--cpus-per-cell must be positive, got {cpus_per_cell}")
        self.address, self.cpus, self.max_retries, self.poll_s = address, float(cpus_per_cell), max_retries, poll_s
        self.ray = None
        self.started_here = False

    def connect(self) -> None:
        """Join the cluster (``--address``, else ``RAY_ADDRESS``, else a running ``ray start``,
        else a local Ray started now); a Ray already initialised in this process is used as is."""
        ray = import_ray()
        self.ray = ray
        address = self.address or os.environ.get("RAY_ADDRESS") or None
        if address:
            _check_reachable(address)
        if ray.is_initialized():
            return
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True}
        try:
            with contextlib.redirect_stderr(io.StringIO()):  # Ray's start-up banner and warnings
                ray.init(address=address, **kwargs)
        except (ConnectionError, RuntimeError, ValueError, TimeoutError) as exc:
            where = f"at {address}" if address else "(local)"
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise CorkitError(f"cannot connect to the Ray cluster {where}: {first}; start one with "
                              "`ray start --head`, or drop --address for a local Ray") from None
        self.started_here = True

    def resources(self) -> dict[str, float]:
        return dict(self.ray.cluster_resources()) if self.ray else {}

    def drive(self, execution: _Execution) -> None:
        ray = self.ray
        if ray is None:
            raise RuntimeError("RayExecutor.drive before connect()")
        factory = execution.table.factory
        if factory is None:
            raise CorkitError("this command table cannot run on Ray (it has no factory a worker can rebuild it "
                              "from); run with the local executor")
        total = float(ray.cluster_resources().get("CPU", 0.0))
        if total and self.cpus > total:
            raise CorkitError(f"--cpus-per-cell {self.cpus:g} is more than the cluster's {total:g} CPUs")
        remote = ray.remote(run_cell).options(num_cpus=self.cpus, max_retries=self.max_retries,
                                              retry_exceptions=False)
        cwd, env = os.getcwd(), {k: v for k, v in os.environ.items() if k.startswith("CORKIT_")}
        pipe = execution.pipe
        waiting = list(pipe.order)
        running: dict[Any, Job] = {}
        blocked: set[str] = set()
        slots = max(1, int(total // self.cpus)) if total else None  # None: no bound known
        queued: list[Job] = []  # prepared (recorded as started), waiting for a free slot

        try:
            while waiting or running or queued:
                busy = {j.name for j in running.values()} | {j.name for j in queued}
                for name in list(waiting):
                    needs = pipe.stages[name].needs
                    if any(n in blocked or n in execution.failed for n in needs):
                        waiting.remove(name)
                        blocked.add(name)
                        res = execution.results[name]
                        up = next(n for n in needs if n in blocked or n in execution.failed)
                        res.status, res.message = "skipped", f"not run: upstream '{up}' failed"
                        execution.notify()
                        continue
                    if any(n in waiting or n in busy for n in needs):
                        continue
                    waiting.remove(name)
                    job = execution.prepare(name)
                    if job is not None:
                        queued.append(job)
                        busy.add(name)
                queued = submission_order(queued)
                while queued and (slots is None or len(running) < slots):
                    job = queued.pop(0)
                    running[remote.remote(factory, job, cwd, env)] = job
                if not running:
                    continue
                ready, _ = ray.wait(list(running), num_returns=1, timeout=self.poll_s)
                for ref in ready:
                    job = running.pop(ref)
                    self._collect(execution, job, ref)
        except BaseException:
            for ref in running:  # Ctrl-C or an error here: stop the cells (they resume on a rerun)
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            raise
        if execution.failed:
            raise execution.failure()

    def _collect(self, execution: _Execution, job: Job, ref) -> None:
        ray = self.ray
        try:
            result: CellResult = ray.get(ref)
        except ray.exceptions.RayTaskError as exc:
            cause = getattr(exc, "cause", None) or exc
            text = str(cause).strip().splitlines()
            message = f"{type(cause).__name__}: {text[-1] if text else ''}".strip(": ")
            execution.finish(job, 1, 0.0, f"on a Ray worker: {message}")
            return
        except (ray.exceptions.WorkerCrashedError, ray.exceptions.TaskCancelledError,
                ray.exceptions.RayError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            execution.finish(job, 1, 0.0, f"the Ray worker was lost after {self.max_retries} retries ({first}); "
                                          "rerun the pipeline to resume it")
            return
        if result.note:
            execution.results[job.name].message = result.note
        error = result.error
        if result.code:
            error = f"{error} (log: {log_path(job.root, job.name)})".strip()
        execution.finish(job, result.code, result.seconds, error, argv=result.argv)

    def shutdown(self) -> None:
        if self.ray is not None and self.started_here:
            with contextlib.suppress(Exception):
                self.ray.shutdown()


def submission_order(jobs: list[Job]) -> list[Job]:
    """``jobs`` with every stage whose command is not ``train`` first, each group in its order."""
    return sorted(jobs, key=lambda job: job.stage.command == "train")
