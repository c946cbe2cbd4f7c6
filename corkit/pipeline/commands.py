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

    def __init__(self, app: Any, artefacts: dict[str, Artefact], factory: Callable[[], "CommandTable"] | None = None):
        """``app``: the Typer app (or its click group) whose commands the stages name. The CLI
        hands in its own (the pipeline sits below the CLI and never imports it).
        ``factory``: a module-level function that builds this same table in another process
        (a Ray worker rebuilds it from the function's name); without one the stages can run
        only here."""
        import typer
        import typer.main

        self.root = typer.main.get_command(app) if isinstance(app, typer.Typer) else app
        self.artefacts = artefacts
        self.factory = factory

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
        """A recorded output is still valid if it is there unchanged (or the command leaves none).
        A fingerprint recorded by an earlier corkit (``Artefact.legacy``) still counts."""
        if stage.command not in self.artefacts:
            return True
        recorded, out = entry.get("fingerprint"), entry.get("output")
        if recorded is None:
            return False
        if recorded == self.fingerprint(stage, opts, out):
            return True
        art = self.artefacts[stage.command]
        return out is not None and any(recorded == old(opts, out) for old in art.legacy)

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
    # fingerprints earlier corkit versions recorded: a cached stage recorded with one stays cached
    legacy: tuple[Callable[[dict[str, Any], str], str | None], ...] = ()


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


def _run_hash_files(opts: dict[str, Any], run: str) -> str | None:
    """The fingerprint corkit ≤ 0.x recorded: the bytes of checkpoints/ and config.toml (they
    hold the run's wall-clock time, so two identical runs never shared it)."""
    parts = [fingerprint(str(Path(run) / "checkpoints")), fingerprint(str(Path(run) / "config.toml"))]
    return None if None in parts else hashlib.sha256("".join(parts).encode()).hexdigest()


# Wall-clock values inside artefacts: they differ between otherwise identical runs (e.g. the
# same cell run here and on a Ray worker), so fingerprints leave them out.
RUN_TIMING_KEYS = (("trainer", "time_s"),)
# eval.json: its throughput, and the byte hash of the checkpoint file it read (which holds the
# run's wall-clock time; the train stage's own fingerprint already identifies the policy).
EVAL_TIMING_KEYS = ("steps_per_s", "content_hash")


def _digest(h, value: Any, path: tuple = ()) -> None:
    """Feed a checkpoint payload into ``h`` canonically (tensors by dtype, shape and bytes)."""
    import torch

    if path in RUN_TIMING_KEYS:
        return
    if isinstance(value, dict):
        h.update(b"{")
        for k in sorted(value, key=str):
            h.update(repr(k).encode())
            _digest(h, value[k], path + (k,))
        h.update(b"}")
    elif isinstance(value, (list, tuple)):
        h.update(b"[")
        for v in value:
            _digest(h, v, path + ("[]",))
        h.update(b"]")
    elif isinstance(value, torch.Tensor):
        t = value.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    else:
        h.update(f"{type(value).__name__}:{value!r}".encode())


def _run_hash(opts: dict[str, Any], run: str) -> str | None:
    """What the run *computed*: config.toml and every checkpoint's content — networks,
    optimisers, RNG states, counters — without the wall-clock time it took. The same seeded
    run, here or on a Ray worker, has the same fingerprint. eval.json and reports written into
    the run later don't count."""
    import torch

    config, ckpts = Path(run) / "config.toml", Path(run) / "checkpoints"
    if not config.is_file() or not ckpts.is_dir():
        return None
    h = hashlib.sha256(config.read_bytes())
    for f in sorted(p for p in ckpts.iterdir() if p.is_file() and not p.name.startswith(".")):
        h.update(f.name.encode())
        try:
            payload = torch.load(f, map_location="cpu", weights_only=True, mmap=True)
        except Exception:  # not a torch checkpoint (or a damaged one): its bytes
            h.update(f.read_bytes())
            continue
        _digest(h, payload)
    return h.hexdigest()


def _fit_hash(opts: dict[str, Any], path: str) -> str | None:
    """The fitted store: every file, with the manifest's creation time left out (two fits of
    the same demonstrations have the same fingerprint)."""
    import json

    root = Path(path)
    if not root.is_dir():
        return None
    h = hashlib.sha256()
    for f in sorted(f for f in root.rglob("*") if f.is_file()
                    and not any(part.startswith(".") for part in f.relative_to(root).parts)):
        rel = f.relative_to(root)
        h.update(str(rel).encode())
        data = f.read_bytes()
        if str(rel) == "manifest.json":
            try:
                manifest = json.loads(data)
                manifest.pop("created", None)
                data = json.dumps(manifest, sort_keys=True).encode()
            except ValueError:
                pass
        h.update(data)
    return h.hexdigest()


def _eval_hash(opts: dict[str, Any], path: str) -> str | None:
    """eval.json without its wall-clock fields (:data:`EVAL_TIMING_KEYS`)."""
    import json

    p = Path(path)
    if not p.is_file():
        return None
    try:
        payload = json.loads(p.read_text())
    except (OSError, ValueError):
        return fingerprint(path)
    if isinstance(payload, dict):
        payload = {k: v for k, v in payload.items() if k not in EVAL_TIMING_KEYS}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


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
    "fit": Artefact(lambda o, a: str(o["store"]), _fit_hash, legacy=(lambda o, out: fingerprint(out),)),
    "train": Artefact(lambda o, a: str(o.get("out") or o.get("resume")), _run_hash,
                      creates=lambda o: o.get("out"), resume=_train_resume, legacy=(_run_hash_files,)),
    "eval": Artefact(_eval_output, _eval_hash, legacy=(lambda o, out: fingerprint(out),)),
    "report": Artefact(lambda o, a: str(o.get("out", "report"))),
}
