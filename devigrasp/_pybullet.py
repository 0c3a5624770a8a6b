"""Import ``pybullet`` without its "pybullet build time" banner on stdout.

The banner is printed by the C extension at import time, straight to file descriptor 1, so
it lands in the middle of CLI output and JSON printed to stdout. Importing through this
module once (``devigrasp.world`` does) silences it for the rest of the process.
"""

from __future__ import annotations

import os
import sys


def quiet_import():
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError):  # no real stdout (e.g. captured): import as is
        import pybullet

        return pybullet
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            import pybullet
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    return pybullet


pb = quiet_import()
