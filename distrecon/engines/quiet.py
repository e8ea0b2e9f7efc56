"""Silencing C libraries that print to the process's stdout and stderr directly."""

from __future__ import annotations

import contextlib
import os


@contextlib.contextmanager
def quiet_fds():
    """Send file descriptors 1 and 2 to /dev/null meanwhile. PyBullet's C code prints its build
    time on import and 'argv[0]=' on connect, OSQP its polishing notes, straight to them, which
    would corrupt a command's JSON output and every log."""
    import ctypes
    import sys

    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        libc.fflush(None)  # what C code buffered goes to /dev/null too
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)
