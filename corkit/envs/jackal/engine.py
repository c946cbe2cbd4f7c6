"""pybullet, imported without its banner.

pybullet's C module prints "pybullet build time: …" to the process's standard output when it
is imported, which would land in the middle of ``corkit … --json`` output. The import runs
with file descriptor 1 pointed at /dev/null (C's stdout buffer flushed before it is restored).
"""

from __future__ import annotations

import ctypes
import os
import sys


def _quiet_import():
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
            try:
                import pybullet
            finally:
                try:
                    ctypes.CDLL(None).fflush(None)  # the banner may still sit in C's buffer
                except (OSError, AttributeError):
                    pass
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    return pybullet


p = _quiet_import()
