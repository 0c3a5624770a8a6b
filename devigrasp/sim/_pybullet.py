"""``pybullet`` without its "pybullet build time" banner on stdout.

PyBullet's C code prints the banner on every ``connect``, with C stdio, straight to file
descriptor 1; when stdout is a pipe it sits in C's buffer and comes out at exit, in the
middle of JSON or tables a user pipes on. ``connect`` here points fd 1 at /dev/null for the
call and flushes C's buffer before restoring it.
"""

from __future__ import annotations

import ctypes
import os
import sys

import pybullet as pb

try:
    _libc = ctypes.CDLL(None)
except OSError:  # pragma: no cover - not on glibc/musl
    _libc = None


def connect(mode: int = pb.DIRECT, **kwargs) -> int:
    """``pybullet.connect`` with the banner swallowed; returns the client id."""
    if mode != pb.DIRECT or _libc is None:
        return pb.connect(mode, **kwargs)
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError):
        return pb.connect(mode, **kwargs)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            client = pb.connect(mode, **kwargs)
            _libc.fflush(None)
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    return client
