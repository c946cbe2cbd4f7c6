"""The run-folder lock: one training process at a time in a run directory.

Two ``corkit train`` (or ``--resume``) into one ``--out`` would interleave their metrics rows,
event files, config.toml and checkpoints. So a process holds ``RUN/.lock`` (an exclusive,
non-blocking ``flock``, as a dataset name is held while collecting) for as long as it trains
there; a second process fails at once with one line naming the holder's pid. The kernel drops
an ``flock`` when its holder dies, even on ``kill -9``, so a lock file left by a dead process
locks nothing and the next process simply takes it over.

The lock also records what the folder held when it was taken, so that a new run which stops
before its first checkpoint removes exactly what it added (:meth:`RunLock.remove_added`): that
record is only trustworthy while no other trainer can write there, i.e. under the lock.
"""

from __future__ import annotations

import fcntl
import os
import shutil
from pathlib import Path

from corkit.errors import CorkitError
from corkit.fsio import os_error_reason, try_lock_file

LOCK_FILE = ".lock"


class RunLock:
    """``with RunLock(run_dir, new=True):`` — the run folder, created if needed and locked.

    With ``new``, a folder that already holds a run (config.toml or metrics.csv) is refused
    under the lock, so two new runs racing for one ``--out`` cannot both start.
    """

    def __init__(self, run_dir: Path | str, new: bool) -> None:
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / LOCK_FILE
        self.new = new
        self.made_dir = False  # this process created run_dir (so a failed start removes it)
        self.before: set[str] = set()
        self.new_parents: list[Path] = []
        self._fd: int | None = None

    # ------------------------------------------------------------------ taking the lock
    def _make_dir(self) -> None:
        if self.run_dir.exists() and not self.run_dir.is_dir():
            raise CorkitError(f"--out {self.run_dir} is a file, not a folder; choose another --out")
        try:
            self.run_dir.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.mkdir(self.run_dir)  # not exist_ok: exactly one racing process learns it made it
                self.made_dir = True
            except FileExistsError:
                if not self.run_dir.is_dir():
                    raise CorkitError(f"--out {self.run_dir} is a file, not a folder; "
                                      f"choose another --out") from None
        except OSError as exc:  # a file on the way, /proc, a read-only or full place
            reason = "a file is in the way" if isinstance(exc, (FileExistsError, NotADirectoryError)) \
                else os_error_reason(exc)
            raise CorkitError(f"cannot create run folder {self.run_dir} ({reason}); choose another --out") from None

    def _try_lock(self) -> bool:
        try:
            self._fd = try_lock_file(self.path, self._make_dir)
        except OSError as exc:
            reason = os_error_reason(exc)
            raise CorkitError(f"cannot lock run folder {self.run_dir} ({reason}); "
                              f"choose another --out") from None
        return self._fd is not None

    def acquire(self) -> "RunLock":
        parent = self.run_dir.parent
        while not parent.exists() and parent != parent.parent:
            self.new_parents.append(parent)  # innermost first
            parent = parent.parent
        if not self._try_lock():
            try:
                holder = self.path.read_text().strip() or "?"
            except OSError:
                holder = "?"
            raise CorkitError(f"run folder '{self.run_dir}' is in use by another corkit process "
                              f"(pid {holder}); wait for it to finish or choose another --out")
        try:
            if self.new and ((self.run_dir / "config.toml").exists() or (self.run_dir / "metrics.csv").exists()):
                raise CorkitError(f"run directory '{self.run_dir}' already holds a run; continue it with "
                                  f"--resume {self.run_dir} or choose another --out")
            self.before = {p.name for p in self.run_dir.iterdir()} - {LOCK_FILE}
        except BaseException:
            self.release()
            raise
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)  # still held: nobody else can be using the file
        except OSError:
            pass  # a read-only folder now: the stale file locks nothing once we unlock
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is not None and self.held and self.made_dir and self.run_dir.is_dir() \
                and all(p.name == LOCK_FILE for p in self.run_dir.iterdir()):
            self.remove_added()  # a start that failed before writing anything leaves no folder
        self.release()

    # ------------------------------------------------------------------ a failed start
    def remove_added(self) -> None:
        """Remove what this run added to its folder (all of it, if it made the folder), and
        the parent folders it created while they are empty. Call while the lock is held."""
        if not self.run_dir.is_dir():
            return
        for p in self.run_dir.iterdir():
            if p.name != LOCK_FILE and (self.made_dir or p.name not in self.before):
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
        if self.made_dir:
            self.release()  # the lock file goes with the folder
            try:
                self.run_dir.rmdir()
            except OSError:
                return
            for parent in self.new_parents:
                try:
                    parent.rmdir()
                except OSError:
                    break
