"""``corkit export``: a trained policy into one ONNX or TorchScript file, verified before it lands.

The file holds the deterministic policy with its observation normaliser folded in, ending in
env actions (:mod:`corkit.export.graph`), and a metadata table naming what it came from and
what it expects (:func:`policy_metadata`). Before the file is renamed into place it is run by
its own runtime (onnxruntime, or torch.jit) on a batch of observations and compared with
``load_policy(...).act(obs, deterministic=True)``; a difference above :data:`TOLERANCE` keeps
the file from being written.

``--out`` into a folder that does not exist yet: the folder is created (as ``corkit eval
--out`` does), unless the nearest existing parent is not a writable folder, which is refused
with one line before anything is loaded; a failed export removes the folders it created.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from corkit import __version__, fsio
from corkit.errors import CorkitError, UnknownIdError
from corkit.export import formats
from corkit.export.graph import ExportModule, FoldedNormalizer, build_module
from corkit.hashing import sha256_file
from corkit.training.policy import LoadedPolicy, load_policy

FORMAT_NAME, FORMAT_VERSION = "corkit-policy", 1
TOLERANCE = 1e-5
_ZIP_MAGIC = b"PK\x03\x04"  # a TorchScript archive is a zip file; ONNX is a protobuf


def known_formats() -> list[str]:
    return sorted(formats.FORMATS)


@dataclass
class ExportConfig:
    """Options of ``corkit export`` (exactly one of ``run``, ``checkpoint``)."""

    run: Path | None = None
    checkpoint: Path | None = None
    format: str = "onnx"
    out: Path | None = None
    verify: bool = True
    verify_batch: int = 256  # observations the file is checked on before it is renamed into place


@dataclass
class ExportResult:
    out: Path
    format: str
    size_bytes: int
    sha256: str
    metadata: dict[str, str]
    stages: dict[str, object]
    max_abs_diff: float | None      # None: not verified
    verified_on: int                # observations compared
    created_dirs: list[Path] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"out": str(self.out), "format": self.format, "size_bytes": self.size_bytes, "sha256": self.sha256,
                "metadata": dict(self.metadata), "stages": dict(self.stages), "max_abs_diff": self.max_abs_diff,
                "verified_on": self.verified_on, "tolerance": TOLERANCE,
                "created_dirs": [str(p) for p in self.created_dirs]}


# ----------------------------------------------------------------------------- metadata
def policy_metadata(loaded: LoadedPolicy, built: ExportModule) -> dict[str, str]:
    """The file's metadata: every value a string (numbers and lists as JSON)."""
    low, high = built.low, built.high
    return {
        "format": FORMAT_NAME, "format_version": str(FORMAT_VERSION),
        "env_id": loaded.env_id,
        "obs_dim": str(loaded.obs_dim), "act_dim": str(loaded.act_dim),
        # float32 values written as the shortest float that reads back as the same float32
        "action_low": json.dumps([float(np.format_float_positional(v, unique=True)) for v in low]),
        "action_high": json.dumps([float(np.format_float_positional(v, unique=True)) for v in high]),
        "algo": loaded.algo, "policy_kind": loaded.kind, "policy_id": loaded.policy_id,
        "env_steps": str(loaded.env_steps),
        "checkpoint": loaded.checkpoint.name, "checkpoint_sha256": loaded.content_hash,
        "corkit_version": __version__,
        "input": f"{formats.INPUT}: float32 (batch, {loaded.obs_dim}) raw observations",
        "output": f"{formats.OUTPUT}: float32 (batch, {loaded.act_dim}) env actions in [action_low, action_high]",
        "observation_normalizer": str(built.stages["normalizer"]),
        "deterministic": "true",
    }


def detect_format(path: Path) -> str:
    with open(path, "rb") as fh:
        return "torchscript" if fh.read(4) == _ZIP_MAGIC else "onnx"


def read_metadata(path: str | os.PathLike, fmt: str | None = None) -> dict[str, str]:
    """The metadata table of an exported policy file (format detected from its bytes)."""
    path = Path(path)
    if not path.is_file():
        raise CorkitError(f"exported policy '{path}' does not exist")
    fmt = fmt or detect_format(path)
    try:
        meta = formats.FORMATS[fmt]["metadata"](path)
    except CorkitError:
        raise
    except Exception as exc:
        raise CorkitError(f"'{path}' is not a readable {fmt} file ({type(exc).__name__})") from None
    if meta.get("format") != FORMAT_NAME:
        raise CorkitError(f"'{path}' is not a policy exported by corkit (no '{FORMAT_NAME}' metadata)")
    return meta


# ----------------------------------------------------------------------------- the job
def _source(cfg: ExportConfig) -> Path:
    if (cfg.run is None) == (cfg.checkpoint is None):
        raise CorkitError("give exactly one of --run RUN_DIR or --checkpoint FILE")
    if cfg.run is not None:
        run = Path(cfg.run)
        if run.is_file():
            raise CorkitError(f"--run {run} is a file; give a run directory, or pass the file as --checkpoint")
        if not run.is_dir():
            raise CorkitError(f"--run {run} does not exist (give a run directory such as runs/NAME)")
        return run
    file = Path(cfg.checkpoint)
    if file.is_dir():
        raise CorkitError(f"--checkpoint {file} is a folder; give a checkpoint file, or pass the folder as --run")
    if not file.is_file():
        raise CorkitError(f"--checkpoint {file} does not exist")
    return file


def _format(cfg: ExportConfig) -> str:
    fmt = str(cfg.format).strip().lower()
    if fmt not in formats.FORMATS:
        raise UnknownIdError(f"unknown export format '{cfg.format}'; known formats: {', '.join(known_formats())}")
    return fmt


def probe_observations(module, obs_dim: int, n: int, seed: int = 0) -> np.ndarray:
    """Observations to compare the file with the policy on: zeros, then Gaussian rows around
    the normaliser's mean at spreads from 0.5σ to 15σ (past its ±10 clip)."""
    rng = np.random.default_rng(seed)
    mean, std = np.zeros(obs_dim), np.ones(obs_dim)
    norm = next((m for m in module if isinstance(m, FoldedNormalizer)), None)
    if norm is not None:
        mean, std = norm.mean.numpy(), norm.std.numpy()
    spread = np.geomspace(0.5, 15.0, max(int(n) - 1, 1))[:, None]
    rows = mean + spread * std * rng.standard_normal((len(spread), obs_dim))
    return np.concatenate([np.zeros((1, obs_dim)), rows]).astype(np.float32)


def _make_parents(out: Path) -> list[Path]:
    missing = []
    parent = out.parent
    while not parent.exists():
        missing.append(parent)
        parent = parent.parent
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CorkitError(f"cannot create the folder of --out {out} ({exc.strerror or exc}); "
                          f"choose another --out") from None
    return list(reversed(missing))


def _remove_empty(dirs: list[Path]) -> None:
    for d in reversed(dirs):
        try:
            d.rmdir()
        except OSError:
            return


def _verify(path: Path, fmt: str, obs: np.ndarray, expected: np.ndarray, metadata: dict[str, str],
            policy_id: str, out: Path) -> float:
    """The largest |file − policy| over ``obs`` and its first row alone (the batch axis is not
    fixed to the export's example size); a CorkitError above :data:`TOLERANCE`."""
    run = formats.FORMATS[fmt]["run"](path)
    got = np.asarray(run(obs), np.float32)
    one = np.asarray(run(obs[:1]), np.float32)
    if got.shape != expected.shape or one.shape != expected[:1].shape:
        raise CorkitError(f"the exported {fmt} policy returned actions shaped {got.shape}, expected "
                          f"{expected.shape}; {out} not written")
    diff = float(max(np.max(np.abs(got - expected)), np.max(np.abs(one - expected[:1]))))
    if not diff < TOLERANCE:
        raise CorkitError(f"the exported {fmt} policy differs from {policy_id} by up to {diff:.3g} "
                          f"(> {TOLERANCE:g}); {out} not written")
    if formats.FORMATS[fmt]["metadata"](path) != metadata:
        raise CorkitError(f"the metadata of the exported {fmt} file did not read back; {out} not written")
    return diff


def run_export(cfg: ExportConfig) -> ExportResult:
    """Export the policy of ``cfg.run`` / ``cfg.checkpoint`` to ``cfg.out``; see the module doc."""
    source = _source(cfg)
    fmt = _format(cfg)
    if cfg.out is None:
        raise CorkitError(f"missing --out FILE (e.g. --out policy{formats.SUFFIXES[fmt]})")
    out = Path(cfg.out)
    fsio.check_output_file(out, "--out")
    if fmt == "onnx":
        formats.require_onnx()  # a missing runtime is said before the checkpoint is read
    if cfg.verify and int(cfg.verify_batch) < 1:
        raise CorkitError(f"verify_batch must be at least 1 (got {cfg.verify_batch})")

    loaded = load_policy(source)
    built = build_module(loaded)
    module, stages = built.module, built.stages
    metadata = policy_metadata(loaded, built)
    obs = probe_observations(module, loaded.obs_dim, cfg.verify_batch)
    expected = np.asarray(loaded.act(obs, deterministic=True), np.float32)

    created = _make_parents(out)
    diff: float | None = None
    try:
        with fsio.atomic_path(out) as tmp:
            formats.FORMATS[fmt]["write"](module, tmp, loaded.obs_dim, metadata)
            if cfg.verify:
                diff = _verify(tmp, fmt, obs, expected, metadata, loaded.policy_id, out)
    except OSError as exc:
        _remove_empty(created)
        if fsio.os_error_line(exc) is not None:
            raise  # a full disk, a read-only place: the CLI's one line names the file
        # a place the checks above cannot see is unusable (/proc, a vanished folder)
        reason = fsio.os_error_reason(exc)
        raise CorkitError(f"cannot write --out {out} ({reason}); choose another --out") from None
    except BaseException:
        _remove_empty(created)
        raise
    return ExportResult(out=out, format=fmt, size_bytes=out.stat().st_size, sha256=sha256_file(out),
                        metadata=metadata, stages=stages, max_abs_diff=diff,
                        verified_on=len(obs) + 1 if cfg.verify else 0, created_dirs=created)
