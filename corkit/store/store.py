"""A read-only view of an expert state store: ``corkit.store.open(path)``.

Opening is cheap and never reads the state matrices: they are memory-mapped
(``np.load(mmap_mode="r")``), and integrity is checked from sizes, headers and sampled
fingerprints (see :mod:`corkit.store.layout`); the fitted kernel's files (a kNN index per set,
or classifier weights) must exist with the sizes ``stats.json`` records. ``Store.cor`` evaluates
the constraint reward with the fitted kernel (:mod:`corkit.store.kernels`), built on first use:
for ``paper`` a :class:`corkit.cor.CorEvaluator` from the statistics, for ``knn`` / ``classifier``
their files, loaded read-only after checking their sha256.
"""

from __future__ import annotations

import json
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from corkit.cor import CorEvaluator
from corkit.errors import CorkitError
from corkit.store import layout
from corkit.store.kernels import KernelSpec, check_kernel_name, space_of
from corkit.store.stats import CorStats

# set: reward / safe; source: dataset@version; source_kind: reward / safe / human (its role in
# the build); expert: the dataset's own expert label; start/stop: rows in the set's matrices
EPISODE_COLUMNS = ["set", "source", "source_hash", "source_kind", "expert", "source_episode",
                   "start", "stop", "length", "return", "cost", "violations", "success"]


class Store:
    """An opened store. Attributes follow the manifest; matrices are read-only memmaps."""

    def __init__(self, path: Path, manifest: dict[str, Any], matrices: dict[str, np.ndarray],
                 episodes: pd.DataFrame, stats: CorStats | None) -> None:
        self.path = path
        self.manifest = manifest
        self.env_id: str = manifest["env_id"]
        self.dim: int = int(manifest["obs_dim"])
        self.act_dim: int = int(manifest["act_dim"])
        self.content_hash: str = manifest["content_hash"]
        self.reward_states = matrices["reward_states"]
        self.reward_actions = matrices["reward_actions"]
        self.safe_states = matrices["safe_states"]
        self.safe_actions = matrices["safe_actions"]
        self.episodes = episodes
        self.stats = stats

    # ------------------------------------------------------------------ fitted statistics
    @property
    def fitted(self) -> bool:
        return self.stats is not None

    @property
    def stats_hash(self) -> str | None:
        """sha256 of stats.json (identifies the fitted statistics; None when unfitted)."""
        if self.stats is None:
            return None
        return layout.sha256_file(self.path / layout.STATS)

    @property
    def alpha(self) -> float | None:
        return self.stats.alpha if self.stats else None

    @property
    def normalize(self) -> str | None:
        return self.stats.normalize if self.stats else None

    @property
    def kernel_name(self) -> str | None:
        """The fitted kernel (paper, knn, classifier); None when unfitted."""
        return self.stats.kernel_name if self.stats else None

    @property
    def kernel_spec(self) -> KernelSpec | None:
        if self.stats is None:
            return None
        return KernelSpec.from_params(self.stats.kernel_name, self.stats.kernel["params"])

    def _need_stats(self) -> CorStats:
        if self.stats is None:
            raise CorkitError(f"store {self.path} has no CoR statistics yet; run "
                              f"`corkit fit --store {self.path}`")
        return self.stats

    @cached_property
    def evaluator(self) -> CorEvaluator:
        """The paper's formula on the fitted statistics (whatever kernel ``cor`` uses)."""
        return CorEvaluator(self._need_stats().params())

    @cached_property
    def kernel(self) -> Any:
        """The fitted kernel's evaluator: ``kernel(states)`` → CoR (what :meth:`cor` calls)."""
        stats = self._need_stats()
        name = stats.kernel_name
        if name == "paper":
            return self.evaluator
        rec = stats.kernel
        spec = self.kernel_spec
        if name == "knn":
            from corkit.store import knn

            indexes = {}
            for set_name in layout.SETS:
                indexes[set_name] = knn.read_index(self.path, rec["files"].get(set_name, {}),
                                                   spec.index)
                knn.apply_search_params(indexes[set_name], rec["info"].get("search", {}))
            return knn.KnnKernel(indexes, {"reward": self.reward_states, "safe": self.safe_states},
                                 space_of(stats, "knn"), spec.k, stats.alpha)
        from corkit.store import classifier

        weights = classifier.read_weights(self.path, rec["files"].get("weights", {}), spec.hidden,
                                          self.dim)
        return classifier.ClassifierKernel(weights, space_of(stats, "classifier"))

    def cor(self, states: Any) -> Any:
        """CoR of ``(N, dim)`` numpy or torch states → same kind, float32, shape (N,), with the
        fitted kernel; non-finite states raise :class:`CorkitError`."""
        return self.kernel(states)

    def require_kernel(self, name: str) -> None:
        """Refuse, in one line, to use a store fitted for another kernel than ``name``."""
        check_kernel_name(name)
        fitted = self._need_stats().kernel_name
        if fitted != name:
            raise CorkitError(f"store {self.path} is fitted for the {fitted!r} CoR kernel, not "
                              f"{name!r}; refit it with `corkit fit --store {self.path} --kernel "
                              f"{name}` or use --kernel {fitted}")

    def states(self, set_name: str) -> np.ndarray:
        if set_name not in layout.SETS:
            raise CorkitError(f"unknown expert set {set_name!r}; choose reward or safe")
        return self.reward_states if set_name == "reward" else self.safe_states

    def actions(self, set_name: str) -> np.ndarray:
        if set_name not in layout.SETS:
            raise CorkitError(f"unknown expert set {set_name!r}; choose reward or safe")
        return self.reward_actions if set_name == "reward" else self.safe_actions

    def verify(self) -> None:
        """Re-hash every data file against the manifest, and the kernel's files against
        stats.json (reads everything)."""
        for name, entry in self.manifest["files"].items():
            _check_hash(self.path, name, entry["sha256"], layout.sha256_file(self.path / name))
        self.verify_kernel_files()

    def verify_kernel_files(self) -> None:
        if self.stats is not None:
            for entry in self.stats.kernel["files"].values():
                if layout.sha256_file(self.path / entry["name"]) != entry["sha256"]:
                    raise CorkitError(f"store {self.path}: {entry['name']} does not match its "
                                      f"record in stats.json; rerun `corkit fit --store "
                                      f"{self.path} --kernel {self.stats.kernel_name}`")

    def __repr__(self) -> str:
        return (f"Store({str(self.path)!r}, env={self.env_id!r}, dim={self.dim}, "
                f"reward={len(self.reward_states)}, safe={len(self.safe_states)}, "
                f"fitted={self.fitted}, kernel={self.kernel_name!r})")


def _check_hash(root: Path, name: str, expected: str, found: str) -> None:
    if expected != found:
        raise CorkitError(f"store {root}: {name} does not match its manifest hash (expected "
                          f"{expected[:12]}…, found {found[:12]}…); rebuild it with "
                          f"`corkit store build`")


def read_manifest(path: Path) -> dict[str, Any]:
    mpath = path / layout.MANIFEST
    if not path.is_dir():
        raise CorkitError(f"no store at {path}; build one with `corkit store build --reward "
                          f"NAME@V --safe NAME@V --out {path}`")
    if not mpath.is_file():
        raise CorkitError(f"{path} is not a corkit store (no {layout.MANIFEST}); build one with "
                          f"`corkit store build`")
    try:
        manifest = json.loads(mpath.read_text())
        if not isinstance(manifest, dict):
            raise ValueError("not a JSON object")
    except (ValueError, UnicodeDecodeError) as exc:
        raise CorkitError(f"{mpath} is corrupt ({exc}); rebuild the store with "
                          f"`corkit store build`") from None
    if manifest.get("format") != layout.STORE_FORMAT:
        raise CorkitError(f"{mpath}: unknown store format {manifest.get('format')!r} (this corkit "
                          f"reads {layout.STORE_FORMAT}); rebuild the store")
    missing = [k for k in ("env_id", "obs_dim", "act_dim", "files", "sets", "content_hash")
               if k not in manifest]
    if missing or set(manifest["files"]) != set(layout.data_files()):
        raise CorkitError(f"{mpath} is corrupt (missing {missing or 'file entries'}); rebuild "
                          f"the store with `corkit store build`")
    try:
        expected = layout.content_hash(manifest)
    except (KeyError, TypeError) as exc:
        raise CorkitError(f"{mpath} is corrupt ({exc}); rebuild the store") from None
    if manifest["content_hash"] != expected:
        raise CorkitError(f"{mpath}: content_hash does not match the file hashes it lists "
                          f"(manifest edited?); rebuild the store with `corkit store build`")
    return manifest


def open_store(path: str | Path, *, verify: bool = False, with_stats: bool = True,
               kernel: str | None = None) -> Store:
    """Open a store read-only. ``verify=True`` re-hashes every file (reads the matrices);
    ``with_stats=False`` ignores stats.json (``fit`` replaces a stale or corrupt one);
    ``kernel`` refuses a store fitted for another kernel (:meth:`Store.require_kernel`)."""
    root = Path(path)
    manifest = read_manifest(root)
    files = manifest["files"]
    for name, entry in files.items():
        fpath = root / name
        if not fpath.is_file():
            raise CorkitError(f"store {root}: {name} is missing; rebuild the store with "
                              f"`corkit store build`")
        size = fpath.stat().st_size
        if size != entry["bytes"]:
            raise CorkitError(f"store {root}: {name} has {size} bytes, manifest says "
                              f"{entry['bytes']} (truncated or replaced); rebuild the store")
        if verify or name == layout.EPISODES:  # small file: always hashed in full
            _check_hash(root, name, entry["sha256"], layout.sha256_file(fpath))
        else:
            found = layout.fingerprint_file(fpath)
            if found != entry["fingerprint"]:
                # the sampled fingerprint caught the damage; name it by the file's sha256, the
                # hash `store show` and `fit` (which verify in full) print for the same file
                _check_hash(root, name, entry["sha256"], layout.sha256_file(fpath))
                raise CorkitError(f"store {root}: {name} matches its manifest sha256 but not its sampled "
                                  f"fingerprint (manifest edited?); rebuild the store with `corkit store build`")
    dim, act_dim = int(manifest["obs_dim"]), int(manifest["act_dim"])
    matrices = {}
    for set_name in layout.SETS:
        n = int(manifest["sets"][set_name]["n_states"])
        for kind, width in (("states", dim), ("actions", act_dim)):
            name = layout.matrix_file(set_name, kind)
            shape, dtype, fortran, _ = layout.npy_header(root / name)
            if shape != (n, width) or dtype != np.float32 or fortran:
                raise CorkitError(f"store {root}: {name} holds {dtype} {shape}, manifest says "
                                  f"float32 {(n, width)}; rebuild the store")
            # mmap of a zero-length array is not allowed; an empty action matrix (act_dim 0)
            # is loaded normally (it has no bytes to read)
            matrices[f"{set_name}_{kind}"] = (np.load(root / name, mmap_mode="r")
                                              if n * width else np.load(root / name))
    try:
        episodes = pd.read_parquet(root / layout.EPISODES)
    except Exception as exc:  # pyarrow raises several types for a bad file
        raise CorkitError(f"store {root}: {layout.EPISODES} is unreadable ({exc}); rebuild "
                          f"the store") from None
    stats = read_stats(root, manifest) if with_stats else None
    st = Store(root, manifest, matrices, episodes, stats)
    if kernel is not None:
        st.require_kernel(kernel)
    if verify:
        st.verify_kernel_files()
    return st


def read_stats(root: Path, manifest: dict[str, Any]) -> CorStats | None:
    spath = root / layout.STATS
    if not spath.is_file():
        return None
    try:
        payload = json.loads(spath.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise CorkitError(f"{spath} is corrupt ({exc}); rerun `corkit fit --store {root}`") from None
    if not isinstance(payload, dict):
        raise CorkitError(f"{spath} is corrupt (not a JSON object); rerun `corkit fit --store {root}`")
    stats = CorStats.from_dict(payload, where=str(spath))
    if stats.store_content_hash != manifest["content_hash"]:
        raise CorkitError(f"{spath} was fitted on other store content "
                          f"({stats.store_content_hash[:12]}… ≠ {manifest['content_hash'][:12]}…); "
                          f"rerun `corkit fit --store {root}`")
    if stats.dim != int(manifest["obs_dim"]):
        raise CorkitError(f"{spath} has dim {stats.dim}, the store {manifest['obs_dim']}; rerun "
                          f"`corkit fit --store {root}`")
    for entry in stats.kernel["files"].values():  # cheap: sizes only (hashes when loaded)
        f = root / entry["name"]
        if not f.is_file() or f.stat().st_size != entry["bytes"]:
            what = "is missing" if not f.is_file() else (f"has {f.stat().st_size} bytes, stats.json "
                                                          f"says {entry['bytes']}")
            raise CorkitError(f"store {root}: {entry['name']} ({stats.kernel_name} kernel) {what}; "
                              f"rerun `corkit fit --store {root} --kernel {stats.kernel_name}`")
    return stats
