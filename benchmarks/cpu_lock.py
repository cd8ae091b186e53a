"""The machine's shared CPU lock around heavy measurements, when CELLMIG_CPU_LOCK names the
lock file (a no-op otherwise; do not also run the whole script under flock on the same file:
it would wait for itself).

Consecutive measurements share one hold of at most CELLMIG_CPU_LOCK_HOLD seconds (default
90): short holds for the others on the machine, without queueing again for every run."""
from __future__ import annotations

import atexit
import contextlib
import fcntl
import os
import time

_state = {"fd": None, "since": 0.0}


def release():
    if _state["fd"] is not None:
        fcntl.flock(_state["fd"], fcntl.LOCK_UN)
        os.close(_state["fd"])
        _state["fd"] = None


atexit.register(release)


@contextlib.contextmanager
def held():
    path = os.environ.get("CELLMIG_CPU_LOCK")
    if not path:
        yield
        return
    hold = float(os.environ.get("CELLMIG_CPU_LOCK_HOLD", "90"))
    if _state["fd"] is not None and time.monotonic() - _state["since"] > hold:
        release()
        time.sleep(0.5)                       # let a waiting engineer take it
    if _state["fd"] is None:
        fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o666)
        fcntl.flock(fd, fcntl.LOCK_EX)
        _state["fd"], _state["since"] = fd, time.monotonic()
    yield
