"""Checkpoints: tensors and plain numbers only, written atomically, loaded with ``weights_only``.

A checkpoint file ``checkpoints/iter-000012.pt`` is one ``torch.save`` of a dict holding the
algorithm's ``state_dict`` (networks, normaliser, optimisers, multiplier), the trainer's
counters, the RNG states (torch, numpy's global MT19937, Python's ``random``), the run's
``config.toml`` text and what ``load_policy`` needs to rebuild the policy alone. It is
written to a temporary file in the same directory, fsynced and renamed, so a ``kill -9``
leaves either the old or the new file, never half of one; the newest ``keep`` are kept.

Integrity: the dict carries ``digest``, the sha256 of its own content (every tensor's dtype,
shape and bytes, every number and string, in key order; the wall-clock ``trainer.time_s``
left out so that identical seeded runs have identical digests; :func:`digest`), checked on
loading.
A flipped or truncated byte therefore gives a one-line :class:`CorkitError`, never a policy
with silently different weights — whether or not torch's zip reader notices the damage.
Checkpoints written before the digest existed load unchecked.
"""

from __future__ import annotations

import hashlib
import random
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from corkit import fsio
from corkit.errors import CorkitError

FORMAT = "corkit-run-checkpoint"
VERSION = 1
_NAME = re.compile(r"^iter-(\d{6,})\.pt$")


def checkpoint_path(run_dir: Path, iteration: int) -> Path:
    return Path(run_dir) / "checkpoints" / f"iter-{iteration:06d}.pt"


def list_checkpoints(run_dir: Path) -> list[tuple[int, Path]]:
    """(iteration, path) of every finished checkpoint, oldest first."""
    folder = Path(run_dir) / "checkpoints"
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _NAME.match(p.name))]
    return sorted(found)


def capture_rng() -> dict[str, Any]:
    _, keys, pos, has_gauss, cached = np.random.get_state()
    py_version, py_state, _ = random.getstate()
    return {"torch": torch.get_rng_state(),
            "numpy": {"keys": torch.from_numpy(np.asarray(keys, np.int64)), "pos": int(pos),
                      "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
            "python": {"version": int(py_version), "state": torch.tensor(py_state, dtype=torch.int64)}}


def restore_rng(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    p = state["python"]
    random.setstate((p["version"], tuple(int(v) for v in p["state"].tolist()), None))


# Left out of the digest: the wall-clock time, so that two identical seeded runs have identical
# digests (the pipeline fingerprints a run by its checkpoints' content without it).
_UNDIGESTED = (("trainer", "time_s"),)


def _feed(h: "hashlib._Hash", obj: Any, path: tuple = ()) -> None:
    """Hash ``obj`` (tensors, numbers, strings, None, lists, tuples, dicts) unambiguously."""
    if path in _UNDIGESTED:
        return
    if isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}:".encode())
        if t.numel():  # the buffer itself, not a bytes copy: a replay can be hundreds of MB
            h.update(t.reshape(-1).view(torch.uint8).numpy().data)
    elif isinstance(obj, dict):
        h.update(f"D{len(obj)}:".encode())
        for key in sorted(obj, key=repr):
            _feed(h, key)
            _feed(h, obj[key], path + (key,))
    elif isinstance(obj, (list, tuple)):
        h.update(f"{'L' if isinstance(obj, list) else 'U'}{len(obj)}:".encode())
        for v in obj:
            _feed(h, v, path + ("[]",))
    elif obj is None or isinstance(obj, (bool, int, float, str)):
        h.update(f"{type(obj).__name__}:{obj!r};".encode())
    else:
        raise TypeError(f"a checkpoint holds tensors and plain values, not {type(obj).__name__}")


def digest(payload: dict[str, Any]) -> str:
    """sha256 of a checkpoint dict's content, its ``digest`` entry left out."""
    h = hashlib.sha256()
    _feed(h, {k: v for k, v in payload.items() if k != "digest"})
    return h.hexdigest()


def to_cpu(obj: Any) -> Any:
    """``obj`` with every tensor on the CPU (containers rebuilt, CPU tensors kept as they are)."""
    if isinstance(obj, torch.Tensor):
        return obj if obj.device.type == "cpu" else obj.cpu()
    if isinstance(obj, dict):
        return {k: to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_cpu(v) for v in obj)
    return obj


def save(run_dir: Path, iteration: int, payload: dict[str, Any], keep: int = 3) -> Path:
    """Write a checkpoint of CPU tensors (whatever device the run trains on, so that it loads
    anywhere with ``weights_only=True``); keep the newest ``keep``."""
    path = checkpoint_path(run_dir, iteration)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"format": FORMAT, "version": VERSION, **to_cpu(payload)}
    data["digest"] = digest(data)
    try:
        with fsio.atomic_open(path, "wb") as fh:
            torch.save(data, fh)
    except RuntimeError as exc:
        # torch's zip writer reports a failed write (a full disk) as "unexpected pos …", the
        # OSError being what it was handling: raise that, so the CLI says it in one line
        if not isinstance(exc.__context__, OSError):
            raise
        raise fsio.naming(exc.__context__, path) from None
    for _, old in list_checkpoints(run_dir)[:-max(int(keep), 1)]:
        old.unlink(missing_ok=True)
    return path


def load(path: Path, mmap: bool = False) -> dict[str, Any]:
    """A checkpoint dict, or a one-line :class:`CorkitError` naming the file.

    ``mmap``: tensors map the file instead of being read into memory, so what the caller does
    not touch (a policy loader and an off-policy run's replay) costs no memory; the digest
    still reads every byte once."""
    path = Path(path)
    if not path.is_file():
        raise CorkitError(f"checkpoint '{path}' does not exist")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except Exception as exc:  # torch raises many types for truncated / foreign files
        # torch's messages run to paragraphs; the exception type says enough on one line
        raise CorkitError(f"checkpoint '{path}' is corrupt or not a corkit checkpoint "
                          f"({type(exc).__name__}); "
                          f"delete it to fall back to an earlier one") from None
    if not isinstance(data, dict) or not isinstance(data.get("format"), str) or data["format"] != FORMAT:
        raise CorkitError(f"'{path}' is not a corkit training checkpoint")
    if "digest" in data:
        try:
            ok = digest(data) == data["digest"]
        except TypeError:
            ok = False
        if not ok:
            raise CorkitError(f"checkpoint '{path}' is corrupt (its content does not match its digest); "
                              f"delete it to fall back to an earlier one")
    version = data.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version != VERSION:
        raise CorkitError(f"checkpoint '{path}' has format version {data.get('version')!r}; "
                          f"this corkit reads version {VERSION}")
    return data


def clean_partial(run_dir: Path) -> None:
    """Remove temporary files a killed save left behind."""
    folder = Path(run_dir) / "checkpoints"
    if folder.is_dir():
        for p in folder.glob(".*.tmp"):
            p.unlink(missing_ok=True)
