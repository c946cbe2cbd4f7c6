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

from corkit.pipeline.commands import CORKIT_OUTPUTS, Artefact, CommandTable
from corkit.pipeline.runner import STATUSES, StageResult, plan, run
from corkit.pipeline.spec import load
from corkit.pipeline.stage import Pipeline, Stage
from corkit.pipeline.state import STATE_FILE, State, fingerprint, stage_key

__all__ = ["CORKIT_OUTPUTS", "STATE_FILE", "STATUSES", "Artefact", "CommandTable", "Pipeline", "Stage",
           "StageResult", "State", "fingerprint", "load", "plan", "run", "stage_key"]
