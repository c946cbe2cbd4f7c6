"""Pipeline state and content fingerprints: what each stage was run with and produced."""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any

from corkit import fsio
from corkit.errors import CorkitError
from corkit.pipeline.stage import Stage

STATE_FILE = ".pipeline/state.json"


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
                stages = json.loads(self.path.read_bytes().decode("utf-8"))["stages"]
                if not isinstance(stages, dict) or not all(isinstance(e, dict) for e in stages.values()):
                    raise ValueError("'stages' is not a table of stage records")
                for name, e in stages.items():
                    for k in ("key", "started", "output", "fingerprint"):
                        if e.get(k) is not None and not isinstance(e[k], str):
                            raise ValueError(f"stage '{name}': {k} is not a string")
            except (ValueError, UnicodeDecodeError, KeyError, TypeError) as exc:
                raise CorkitError(f"corrupt pipeline state '{self.path}' ({type(exc).__name__}: "
                                  f"{str(exc).splitlines()[0] if str(exc) else exc!r}); delete it to start "
                                  f"over (every stage reruns)") from None
            self.stages = stages

    def record(self, name: str, entry: dict[str, Any]) -> None:
        self.stages[name] = entry
        self._write()

    def forget(self, name: str) -> None:
        if self.stages.pop(name, None) is not None:
            self._write()

    def _write(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fsio.write_text(self.path, json.dumps({"stages": self.stages}, indent=2, sort_keys=True))


def resolve(value: Any, outputs: dict[str, str | None], stage: str) -> Any:
    if isinstance(value, list):
        return [resolve(v, outputs, stage) for v in value]
    if isinstance(value, str) and value.startswith("@"):
        out = outputs.get(value[1:])
        if out is None:
            raise CorkitError(f"stage '{stage}' needs the output of '{value[1:]}', which has not run; "
                              "run the pipeline without --only first")
        return out
    return value


def move_aside(root: Path, stage: str, path: Path) -> Path:
    """Keep a stale output (never delete what a user may want) under ROOT/.pipeline/replaced/."""
    dest = root / ".pipeline" / "replaced" / f"{stage}-{time.strftime('%Y%m%d-%H%M%S')}-{path.name}"
    dest.parent.mkdir(parents=True, exist_ok=True)
    fsio.replace(path, dest)
    return dest


def stage_key(stage: Stage, opts: dict[str, Any], args: list[Any], upstream_prints: dict[str, Any]) -> str:
    blob = json.dumps({"command": stage.command, "options": opts, "args": args,
                       "upstream": upstream_prints}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
