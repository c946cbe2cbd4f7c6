"""pybullet, imported without its banner.

pybullet's C module prints "pybullet build time: …" on the process's standard error when it
is imported — noise at the top of every ``corkit`` command that makes a Jackal env. The import
runs with file descriptor 2 pointed at /dev/null (Python reports a failed import by raising,
after the descriptor is restored, so no error message is lost).
"""

from __future__ import annotations

import os
import sys


def _quiet_import():
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    return pybullet


p = _quiet_import()
