"""Published results: a pipeline's small, committable outputs, and sweeps that resume from them.

A long sweep (tens of 1 M-step runs) outlives a session and a machine, while its cache
(``ROOT/.pipeline/state.json`` and the checkpoints it fingerprints) stays on the machine that ran
it. With ``results = "results/NAME"`` in its ``[pipeline]`` table, every finished ``train`` stage
copies its run's ``config.toml`` and ``metrics.csv``, and every finished ``eval`` stage its JSON,
into that folder (the same relative paths as under the root; checkpoints stay behind), and
``published.json`` there records each stage's *portable key* and the sha256 of its files. Commit
the folder and a clone elsewhere continues the sweep: a stage whose portable key and files match
is restored from the folder instead of run, and ``corkit report`` reads the restored run folders
(or the results folder itself) directly.

The portable key of a stage hashes its command, options and arguments as written (references
``@STAGE`` by name, the root replaced by a placeholder) and the portable keys of the stages it
needs: it identifies a stage by *configuration*, where the local cache identifies it by content.
Each run's config.toml records the content hash of the store it trained with, so a store rebuilt
differently on another machine is visible in the restored runs.

A restored run has no checkpoints, so a stage is restored only when nothing that runs needs
more of it: :func:`restorable` keeps a stage when its record matches, every stage that consumes
it is restorable too or a ``report``, and (for an ``eval``) the run it evaluates is restored
with it. Everything else runs as before: an expert whose demonstrations must be collected again
is retrained, and so is a cell that was never published.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

from corkit import fsio
from corkit.errors import CorkitError
from corkit.pipeline.stage import Pipeline, Stage

RECORD = "published.json"
LOCK = ".published.lock"  # held while the record is rewritten (not committed)
RUN_FILES = ("config.toml", "metrics.csv")  # what a train stage publishes from its run folder
PUBLISHED_COMMANDS = ("train", "eval")
CONSUMERS_WITHOUT_FILES = ("report",)  # reads only what is published


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def portable(value: Any, root: str) -> Any:
    """``value`` (a stage's options or arguments) with the pipeline root replaced by a placeholder."""
    if isinstance(value, dict):
        return {k: portable(v, root) for k, v in value.items()}
    if isinstance(value, list):
        return [portable(v, root) for v in value]
    if isinstance(value, str):
        return value.replace(root, "<root>")
    return value


def portable_keys(pipe: Pipeline) -> dict[str, str]:
    """Every stage's configuration key (see the module docstring), in run order."""
    root = str(pipe.root)
    keys: dict[str, str] = {}
    for name in pipe.order:
        st = pipe.stages[name]
        blob = json.dumps({"command": st.command, "options": portable(st.options, root),
                           "args": portable(st.args, root),
                           "upstream": {d: keys[d] for d in sorted(st.needs)}}, sort_keys=True, default=str)
        keys[name] = hashlib.sha256(blob.encode()).hexdigest()[:16]
    return keys


class Published:
    """The results folder of a pipeline: what was published, and copying files in and out."""

    def __init__(self, pipe: Pipeline):
        assert pipe.results is not None
        self.pipe, self.dir = pipe, Path(pipe.results)
        self.keys = portable_keys(pipe)
        self.path = self.dir / RECORD
        self.stages: dict[str, dict[str, Any]] = self._read()

    def _read(self) -> dict[str, dict[str, Any]]:
        if not self.path.exists():
            return {}
        try:
            stages = json.loads(self.path.read_text())["stages"]
            if not isinstance(stages, dict):
                raise ValueError("'stages' is not a table")
            return stages
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CorkitError(f"unreadable results record '{self.path}' ({type(exc).__name__}); restore it "
                              f"from git (git checkout -- {self.path}) or delete it to publish anew") from None

    def files(self, stage: Stage, output: str | None) -> dict[str, Path] | None:
        """relative path → local file of what ``stage`` publishes; None when it publishes nothing
        (another command, or an output outside the pipeline's root)."""
        if stage.command not in PUBLISHED_COMMANDS or not output:
            return None
        out = Path(output)
        try:
            rel = out.resolve().relative_to(Path(self.pipe.root).resolve())
        except ValueError:
            return None
        if stage.command == "train":
            return {str(rel / f): out / f for f in RUN_FILES}
        return {str(rel): out}

    def publish(self, name: str, output: str | None) -> bool:
        """Copy a finished stage's files into the results folder (each atomically) and record
        them; False when the stage publishes nothing or its record is already current."""
        files = self.files(self.pipe.stages[name], output)
        if not files or not all(p.is_file() for p in files.values()):
            return False
        hashes = {rel: _sha256(p) for rel, p in files.items()}
        entry = {"key": self.keys[name], "output": str(Path(output).resolve().relative_to(
            Path(self.pipe.root).resolve())), "files": hashes}
        if self.stages.get(name) == entry and self.intact(entry):
            return False
        for rel, src in files.items():
            dest = self.dir / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            fsio.write_bytes(dest, src.read_bytes())
        self.update({name: entry})
        return True

    def update(self, entries: dict[str, dict[str, Any]]) -> None:
        """Write ``entries`` (stage → record) into published.json, keeping every other record."""
        # Two pipelines may publish into one folder at once (two targets of a sweep, side by
        # side): each rewrites the record from what is on disk now, under a lock, so neither
        # drops the entries the other wrote since it started.
        self.dir.mkdir(parents=True, exist_ok=True)
        with open(self.dir / LOCK, "a+") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                self.stages = {**self._read(), **entries}
                fsio.write_json(self.path, {"stages": self.stages}, indent=1, sort_keys=True)
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)

    def intact(self, entry: dict[str, Any]) -> bool:
        return all((self.dir / rel).is_file() and _sha256(self.dir / rel) == sha
                   for rel, sha in entry.get("files", {}).items())

    def matches(self, name: str) -> bool:
        """The stage was published with this configuration and its files are there unchanged."""
        entry = self.stages.get(name)
        return bool(entry) and entry.get("key") == self.keys.get(name) and bool(entry.get("files")) \
            and self.intact(entry)

    def fingerprint(self, name: str) -> str:
        """A restored stage's fingerprint: its portable key and published files (stable across
        restores, so the stages after it keep their keys)."""
        entry = self.stages[name]
        blob = json.dumps({"published": entry["key"], "files": entry["files"]}, sort_keys=True)
        return "published:" + hashlib.sha256(blob.encode()).hexdigest()

    def only_published(self, folder: Path) -> bool:
        """True when ``folder`` (under the root) is absent or holds only published files (an
        earlier restore), False when it holds anything else (a local attempt's checkpoints)."""
        if not folder.exists():
            return True
        root = Path(self.pipe.root).resolve()
        known = {rel for entry in self.stages.values() for rel in entry.get("files", {})}
        files = [folder] if folder.is_file() else [p for p in folder.rglob("*") if p.is_file()]
        return all(str(p.resolve().relative_to(root)) in known for p in files)

    def restore(self, name: str) -> str:
        """Copy a published stage's files back under the root; returns its output path."""
        entry = self.stages[name]
        root = Path(self.pipe.root)
        for rel in entry["files"]:
            dest = root / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            with fsio.atomic_path(dest) as tmp:
                shutil.copyfile(self.dir / rel, tmp)
        return str(root / entry["output"])

    def restorable(self, selected: list[str]) -> set[str]:
        """The selected stages to restore instead of run (the greatest set that keeps the rules
        of the module docstring: a matching record, consumers restorable or file-free, an eval's
        run restored with it)."""
        chosen = {n for n in selected if self.matches(n)}
        consumers: dict[str, list[str]] = {n: [] for n in self.pipe.order}
        for n in selected:
            for dep in self.pipe.stages[n].needs:
                consumers.setdefault(dep, []).append(n)
        changed = True
        while changed:
            changed = False
            for n in sorted(chosen):
                st = self.pipe.stages[n]
                ok = all(c in chosen or self.pipe.stages[c].command in CONSUMERS_WITHOUT_FILES
                         for c in consumers.get(n, []))
                if ok and st.command == "eval":
                    ok = all(d in chosen for d in st.needs if self.pipe.stages[d].command == "train")
                if not ok:
                    chosen.discard(n)
                    changed = True
        return chosen
