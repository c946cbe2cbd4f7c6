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
in strings. ``args = [...]`` holds positional arguments. ``extends = "OTHER"`` starts a stage
from OTHER's table (command, options, matrix, needs) and replaces what the stage sets itself
(a list such as ``needs`` is replaced, not merged): a cell that differs from another in one
option is written as that option, plus its own ``out`` (two stages with one ``out`` are refused).

Options are checked against the real command's parameters before anything runs, so a typo
fails at once with the list of known options. Stages run in dependency order, in-process,
through the same Typer commands a user types.

Caching: a stage's *key* hashes its command, its resolved options and the fingerprints
(content hashes) of the artefacts it reads. After a stage succeeds, its key and its output's
fingerprint are written atomically to ``ROOT/.pipeline/state.json``. A later run skips a stage
whose key is unchanged and whose output is still there with the same fingerprint; changing an
option therefore reruns exactly that stage and what depends on it. A stage is recorded only
when it finishes, so an interrupted pipeline resumes at the stage that was running.

Executors: by default the stages run here, one after the other (``--executor local``). With
``--executor ray`` every stage whose inputs are ready runs at once as a Ray task — the cells of
a matrix side by side over a cluster's CPUs — while this process alone decides what runs and
writes the state file, so caching, fingerprints and resume are those of a local run (see
:mod:`corkit.pipeline.ray_executor`; Ray is the optional extra ``corkit[ray]``).
"""

from corkit.pipeline.commands import CORKIT_OUTPUTS, Artefact, CommandTable
from corkit.pipeline.runner import STATUSES, Job, LocalExecutor, StageResult, plan, run
from corkit.pipeline.spec import load
from corkit.pipeline.stage import Pipeline, Stage
from corkit.pipeline.state import STATE_FILE, State, fingerprint, stage_key

__all__ = ["CORKIT_OUTPUTS", "STATE_FILE", "STATUSES", "Artefact", "CommandTable", "Job", "LocalExecutor",
           "Pipeline", "Stage", "StageResult", "State", "executor", "fingerprint", "load", "plan", "run", "stage_key"]


def executor(name: str = "local", *, address: str | None = None, cpus_per_cell: float = 1.0):
    """The executor named by ``--executor``: ``local`` (here, one stage after the other) or
    ``ray`` (:class:`corkit.pipeline.ray_executor.RayExecutor`; Ray is imported only then)."""
    from corkit.errors import CorkitError

    if name == "local":
        if address is not None:
            raise CorkitError("--address names a Ray cluster; use it with --executor ray")
        return LocalExecutor()
    if name == "ray":
        from corkit.pipeline.ray_executor import RayExecutor

        return RayExecutor(address=address, cpus_per_cell=cpus_per_cell)
    raise CorkitError(f"unknown --executor '{name}'; known: local, ray")
