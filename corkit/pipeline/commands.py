"""How a stage runs: the real corkit command behind it, and the artefact it leaves."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from corkit.errors import CorkitError
from corkit.pipeline.stage import Stage, as_list, walk
from corkit.pipeline.state import fingerprint


class CommandTable:
    """Maps a stage's command to the Typer/click command that runs it and to its output."""

    def __init__(self, app: Any, artefacts: dict[str, Artefact]):
        """``app``: the Typer app (or its click group) whose commands the stages name. The CLI
        hands in its own (the pipeline sits below the CLI and never imports it)."""
        import typer
        import typer.main

        self.root = typer.main.get_command(app) if isinstance(app, typer.Typer) else app
        self.artefacts = artefacts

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
            for v in as_list(value):
                argv += [opt, str(v)]
        argv += [str(a) for a in walk(resolved_args)]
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
    from corkit.datasets import load as load_dataset

    return load_dataset(str(opts["dataset"]), root=opts.get("root")).ref


def _dataset_hash(opts: dict[str, Any], ref: str) -> str | None:
    from corkit.datasets import load as load_dataset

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
    if opts.get("out"):
        return str(opts["out"])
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
