"""Versioned datasets under one root: ``NAME/vK`` directories, refs, locks and crash recovery.

Design
------
``ROOT/NAME/v1``, ``v2``, … are each a complete LeRobot v3.0 directory (see
:mod:`corkit.datasets.lerobot`) and are immutable once they exist:

* **Atomic commit.** A version is built in ``ROOT/NAME/.tmp-vK-…`` (same filesystem) and
  renamed into place (:func:`corkit.fsio.replace`); its files are made read-only. A reader sees either
  no ``vK`` or all of it.
* **Sharing without copying.** Version K+1 of a name *hard-links* version K's data files (same
  inode, no bytes copied) and writes only the new episodes into new data file(s); the small
  metadata files (info, stats, tasks, episodes) are rewritten. Where the filesystem has no hard
  links the files are copied instead, and the manifest says so. Every version therefore stays
  a self-contained LeRobot directory that lerobot, HF ``datasets``, pandas and pyarrow can read.
* **Hashes.** ``meta/corkit.json`` records size and sha256 of every file and
  ``content_hash`` = sha256 over the sorted ``path sha256`` lines: the stable id of the data.
  It contains no timestamps or names, so the same episodes give the same hash.
* **Locks.** Writing a name holds ``ROOT/NAME/.lock`` (``flock``); a second writer fails at
  once with a clear message. The kernel drops the lock when its process dies, even on kill -9.
* **Crash recovery.** A writer journals each finished episode as its own complete file in
  ``ROOT/NAME/.incoming-TOKEN/`` (written to a temporary name, then renamed). The journal is
  committed as the next version when the collect ends, on Ctrl-C, on an error in the env or the
  policy, and — after a kill -9 or a crash — by the next corkit process that opens the name and
  can take its lock (``corkit datasets list`` is enough). Episodes finished before a kill are
  therefore kept, the episode in progress is dropped, and no half-written version is visible.
  Journal files and their folder are fsynced, so a journaled episode also survives a power cut.

Refs: ``NAME@vK`` (or ``NAME@K``) names a version, ``NAME`` the latest. The root is
``--root`` / ``root=``, else ``$CORKIT_DATASETS``, else ``./datasets``.
"""

from __future__ import annotations

import os
from pathlib import Path

from corkit.datasets.api import Dataset
from corkit.datasets.refs import (ENV_ROOT, JOURNAL_PREFIX, NAME_PATTERN, NameLock, check_name,
                                  committed_versions, parse_ref, remove_stale_temporaries, resolve_root,
                                  version_path)
from corkit.datasets.writer import DatasetWriter, recover_orphans
from corkit.errors import CorkitError, UnknownIdError
from corkit.fsio import os_error_reason


class Catalog:
    """The datasets under one root. Cheap to create; every call looks at the disk afresh."""

    def __init__(self, root: str | os.PathLike | None = None, *, recover: bool = True):
        self.root = resolve_root(root)
        self.recover_orphans = recover

    def __repr__(self) -> str:
        return f"Catalog({str(self.root)!r})"

    # ----------------------------------------------------------------- listing & refs
    def names(self) -> list[str]:
        """Names with at least one committed version (orphaned journals are recovered first)."""
        if not self.root.is_dir():
            return []
        return [p.name for p in sorted(self.root.iterdir())
                if p.is_dir() and NAME_PATTERN.match(p.name) and self.versions(p.name)]

    def versions(self, name: str) -> list[int]:
        """Committed versions of NAME, after recovering journals of dead writers."""
        directory = self.root / name
        if not directory.is_dir():
            return []
        if self.recover_orphans and any(p.name.startswith(JOURNAL_PREFIX) for p in directory.iterdir()):
            self.recover(name)
        return committed_versions(directory)

    def latest(self, name: str) -> int | None:
        versions = self.versions(name)
        return versions[-1] if versions else None

    def resolve(self, ref: str) -> tuple[str, int]:
        """``NAME@vK`` / ``NAME`` → (name, version) of an existing version, else UnknownIdError."""
        name, version = parse_ref(ref)
        versions = self.versions(name)
        if not versions:
            known = ", ".join(self.names()) or "none"
            raise UnknownIdError(
                f"unknown dataset '{name}' in {self.root}; known: {known} (see `corkit datasets list`)"
            )
        if version is None:
            return name, versions[-1]
        if version not in versions:
            listed = ", ".join(f"v{v}" for v in versions)
            raise UnknownIdError(f"dataset '{name}' has no version v{version}; versions: {listed}")
        return name, version

    def path(self, name: str, version: int) -> Path:
        return version_path(self.root / name, version)

    def load(self, ref: str) -> Dataset:
        name, version = self.resolve(ref)
        return Dataset(self.path(name, version), name=name, version=version)

    # ------------------------------------------------------------------------ writing
    def writer(self, name: str, *, env_id: str, obs_dim: int, act_dim: int, fps: int,
               source: str = "", fresh: bool = False) -> "DatasetWriter":
        """Lock NAME and start staging its next version (see :class:`DatasetWriter`); with
        ``fresh`` that version holds only the new episodes."""
        check_name(name)
        if self.root.exists() and not self.root.is_dir():
            raise CorkitError(f"datasets root {self.root} is a file, not a folder; pass another "
                              f"--root or set {ENV_ROOT}")
        try:
            return DatasetWriter(self.root, name, env_id=env_id, obs_dim=obs_dim, act_dim=act_dim,
                                 fps=fps, source=source, fresh=fresh)
        except OSError as exc:  # no lock or journal can be created there: the root is unusable
            reason = os_error_reason(exc)
            raise CorkitError(f"cannot write dataset '{name}' under {self.root} ({reason}); pass "
                              f"another --root or set {ENV_ROOT}") from None

    def recover(self, name: str) -> list[int]:
        """Commit orphaned journals of NAME (their writer died); returns the new versions.

        Does nothing while another process holds the lock (a live writer) or when the root is
        read-only.
        """
        lock = NameLock(self.root / name, name)
        try:
            if not lock.try_acquire():
                return []
        except OSError:  # read-only root: nothing can be recovered from here
            return []
        try:
            return recover_orphans(self.root / name)
        except CorkitError:  # e.g. a damaged latest version: the journal waits, the listing says why
            return []
        except OSError:  # no room to commit (a full disk): reading must not depend on it
            remove_stale_temporaries(self.root / name)  # the half-built version holds space
            return []
        finally:
            lock.release()

    def pending(self) -> dict[str, int]:
        """Finished episodes journaled but not (yet) committed, per name: a collect still
        writing, or a dead writer's journal that could not be committed here."""
        out: dict[str, int] = {}
        if not self.root.is_dir():
            return out
        for directory in sorted(self.root.iterdir()):
            if directory.is_dir() and NAME_PATTERN.match(directory.name):
                n = sum(len(list((j / "episodes").glob("*.arrow"))) for j in directory.iterdir()
                        if j.name.startswith(JOURNAL_PREFIX) and (j / "episodes").is_dir())
                if n:
                    out[directory.name] = n
        return out

def open_catalog(root: str | os.PathLike | None = None) -> Catalog:
    """The catalog at ``root`` (default: ``$CORKIT_DATASETS`` or ``./datasets``)."""
    return Catalog(root)


def load(ref: str, root: str | os.PathLike | None = None) -> Dataset:
    """The dataset version ``ref`` (``NAME@vK``, or ``NAME`` for the latest) under ``root``."""
    return open_catalog(root).load(ref)
