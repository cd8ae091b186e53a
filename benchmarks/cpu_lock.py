"""The machine's shared CPU lock, held around each heavy measurement (short holds) when
CELLMIG_CPU_LOCK names the lock file; a no-op otherwise (do not also run the whole
script under flock on the same file: the script would wait for itself)."""
from __future__ import annotations

import contextlib
import fcntl
import os


@contextlib.contextmanager
def held():
    path = os.environ.get("CELLMIG_CPU_LOCK")
    if not path:
        yield
        return
    fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
