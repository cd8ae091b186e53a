"""The error estimate's companion runs on the machine's second core.

A serial run's error estimate (cellmig/accuracy.py) needs four companion runs besides the
run itself (the step coarsened by 2 and 4, the mesh refined and coarsened at 2 dt), each
as long as a short run: on the default scene they were 0.38 s of a 1.05 s whole process,
one after the other on one core of two. They are independent, so a second process (started
with the command, while this one reads its config and starts PETSc) runs some of them:

    prefetch(cfgs)   the companions the estimate is about to ask for, in the order it will
                     ask: the worker is given the last ones, about half of their cost
                     (`cost`), at once; this process runs the first ones as they are asked for
    result(cfg)      a companion's sample: the worker's if it was given it (waiting for it
                     only once this process's own share is done), else run here

The worker runs exactly what this process would (`accuracy.sample`, the same config, code,
libraries and environment, PETSc's command-line options, the config's plugins): the samples
are bit-identical (tests/test_companions.py compares whole runs). Anything that goes wrong
with the worker (it died, it answered nonsense, it raised) makes this process run that
companion itself, so the worker can cost time but never change an answer; a companion that
fails in the worker (a StepFailure) is run again here, where it fails as it would have.
accuracy.Speculation also runs the run itself beside the worker's companions.

Used only where it pays and cannot interfere: a `cellmig run` started without a launcher (one
process: under mpiexec every rank is busy already), with at least two usable cores, and not
with CELLMIG_COMPANION_WORKER=0. The worker ends with the command (its input closed, or the
parent-death signal if the command is killed).
"""
from __future__ import annotations

import os
import pickle
import struct
import sys

ENV_SWITCH = "CELLMIG_COMPANION_WORKER"


def _send(fh, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    fh.write(struct.pack(">Q", len(data)) + data)
    fh.flush()


def _read_exact(fh, n: int) -> bytes:
    """n bytes from fh (a raw, unbuffered file: a pipe may hand them over in pieces)."""
    parts, got = [], 0
    while got < n:
        b = fh.read(n - got)
        if not b:
            break
        parts.append(b)
        got += len(b)
    return b"".join(parts)


def _receive(fh):
    head = _read_exact(fh, 8)
    if len(head) < 8:
        raise EOFError("the companion worker ended")
    n = struct.unpack(">Q", head)[0]
    data = _read_exact(fh, n)
    if len(data) < n:
        raise EOFError("the companion worker ended mid-answer")
    return pickle.loads(data)


def _ready(fh, timeout: float | None) -> bool:
    """Whether fh has something to read within timeout seconds (None: wait for it). fh is
    unbuffered, so what select() sees of its descriptor is all there is."""
    if timeout is None:
        return True
    import select
    r, _, _ = select.select([fh], [], [], max(0.0, timeout))
    return bool(r)


class Worker:
    """One helper process that runs companions (`serve`) in the order given, answering each.

    Forked from this process before MPI and PETSc start in it (`start_early`), after the
    imports that need neither (numpy, the config's modules): a fresh interpreter importing
    them while this one did made both starts 0.1 s slower (they contend for the page cache)
    and was ready too late to help on the default scene (measured). The child starts its own
    MPI (a singleton) and PETSc with the command line's PETSc options."""

    def __init__(self, petsc_tokens: list[str]):
        r_in, w_in = os.pipe()              # parent -> worker
        r_out, w_out = os.pipe()            # worker -> parent
        parent = os.getpid()
        try:
            pid = os.fork()
        except OSError:
            for fd in (r_in, w_in, r_out, w_out):
                os.close(fd)
            raise
        if pid == 0:                        # the worker
            try:
                os.close(w_in)
                os.close(r_out)
                _die_with(parent)
                serve(os.fdopen(r_in, "rb"), os.fdopen(w_out, "wb"), petsc_tokens)
            finally:
                os._exit(0)
        os.close(r_in)
        os.close(w_out)
        self.pid = pid
        # the answers unbuffered: a buffer could hold an answer that select() does not see
        self.stdin, self.stdout = os.fdopen(w_in, "wb"), os.fdopen(r_out, "rb", buffering=0)
        self.pending: list[str] = []        # keys given and not yet answered, in order
        self.broken = False
        self.timed_out = False              # it was given up for not answering in time

    def give(self, key: str, cfg: dict, samples: int) -> bool:
        if self.broken:
            return False
        try:
            _send(self.stdin, ("sample", cfg, samples))
        except OSError:
            self.broken = True
            return False
        self.pending.append(key)
        return True

    def take(self, timeout: float | None = None):
        """(key, ok, sample or None) of the oldest companion given: waits for it, at most
        `timeout` seconds for its answer to begin (None: as long as it takes). A worker that
        does not answer in time is broken from then on: what it was given is run here."""
        key = self.pending.pop(0)
        if not _ready(self.stdout, timeout):
            self.timed_out = self.broken = True
            self._kill()                    # its core back to this process's companions
            return key, False, None
        try:
            ok, value = _receive(self.stdout)
        except Exception:
            self.broken = True
            return key, False, None
        return key, ok, value

    def close(self) -> None:
        """End the worker: its input closed, it finalises MPI and exits; one still computing,
        or not gone within 0.2 s (it may still be starting MPI), is killed."""
        import time
        for f in (self.stdin, self.stdout):
            try:
                f.close()
            except OSError:
                pass
        deadline = time.monotonic() + (0.0 if self.pending else 0.2)
        while True:
            try:
                done, _ = os.waitpid(self.pid, os.WNOHANG)
            except OSError:
                return
            if done or time.monotonic() >= deadline:
                break
            time.sleep(0.005)
        if not done:
            self._kill()

    def _kill(self) -> None:
        import signal
        try:
            os.kill(self.pid, signal.SIGKILL)
            os.waitpid(self.pid, 0)
        except OSError:
            pass


def _die_with(parent: int) -> None:
    """The worker ends when the command's process does, however that ends (SIGKILL too):
    Linux's parent-death signal, and a check that the parent did not end before it was set."""
    import signal
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)     # PR_SET_PDEATHSIG
    except Exception:
        pass                                # elsewhere: the closed pipe ends it after its companion
    if os.getppid() != parent:
        os._exit(0)


# The default run's two figures in units of `cost`: 0.126 s against 0.096 s for a companion of
# cost 38.4 (40 cells at dt 900 s over 8 h), cProfile of `cellmig run`, 2026-12-14. With it in
# this process's share the worker takes all four of the default run's companions (it took
# three, and this process ran the fourth after the run, then drew the figures)
FIGURES_COST = 50.0


def cost(cfg: dict) -> float:
    """A companion's relative cost, for sharing them out: its steps × (1 + cells / 200) (a 1D
    step's cost is mostly a fixed overhead; in 2D/3D the cells dominate)."""
    import math
    t = cfg["time"]
    steps = float(t["end"]) / float(t.get("dt") or t["end"])
    cells = cfg.get("domain", {}).get("cells")
    n = math.prod(cells) if isinstance(cells, (list, tuple)) else float(cells or 1)
    return steps * (1.0 + n / 200.0)


# How long this process waits for a companion of the worker's before it runs it itself: the
# time this process took per unit of `cost` for its own companions, × WAIT_FACTOR, + WAIT_SLACK
# (the worker's first companion starts PETSc too: 0.2–0.3 s). A worker that is stuck, or
# starved by another program on the second core, then costs at most that wait: the answers
# are the same either way (they are run here with the same code and config).
WAIT_FACTOR = 4.0
WAIT_SLACK = 2.0


class Pool:
    """This process and, where one runs, the worker: companions by key (see the module docstring)."""

    def __init__(self, worker: Worker | None):
        self.worker = worker
        self.queue: list = []               # (key, cfg, samples) to run here, in the order they will be asked for
        self.done: dict = {}                # key -> a sample: the worker's, or one run here while waiting
        self.errors: dict = {}              # key -> the exception a queued companion run here raised
        self.from_worker = 0                # companions the worker ran that were used
        self.ran_here: set = set()          # keys in done run by this process (while the worker was busy)
        self.given_cost: dict = {}          # key -> cost() of a companion given to the worker
        self.here_cost = 0.0                # cost() and seconds of the companions run here: the
        self.here_seconds = 0.0             # rate that bounds the wait for the worker

    def prefetch(self, items, busy: float = 0.0) -> None:
        """items: (key, cfg, samples) the estimate will ask for, in that order. The worker is
        given the last ones, up to about half of their cost and `busy` (what this process
        does first: a run of that cost); the rest wait for this process."""
        w = self.worker
        if w is None or w.broken:
            return
        # a new estimate's companions replace what an earlier one queued and did not ask for
        known = set(self.done) | set(w.pending) | set(self.errors)
        self.queue = []
        items = [it for it in items if it[0] not in known]
        total = sum(cost(c) for _, c, _ in items)
        given = 0.0
        while items and given + 0.5 * cost(items[-1][1]) < 0.5 * (total + busy):
            key, c, n = items.pop()
            if not w.give(key, c, n):
                items.append((key, c, n))
                break
            given += cost(c)
            self.given_cost[key] = cost(c)
        self.queue += items

    def wait_limit(self, key: str) -> float | None:
        """Seconds to wait for the worker's answer on `key` (module comment above), or None
        while this process has run no companion to time (then: as long as it takes)."""
        if self.here_cost <= 0.0:
            return None
        rate = self.here_seconds / self.here_cost
        return WAIT_FACTOR * rate * self.given_cost.get(key, 0.0) + WAIT_SLACK

    def _collect(self) -> None:
        w = self.worker
        key, ok, value = w.take(self.wait_limit(w.pending[0]))
        if ok:
            self.done[key] = value
        # not ok: it is run here when it is asked for (and fails here if it must)

    def result(self, key: str, cfg: dict, samples: int, run_here):
        """The companion's sample: the worker's if it has (or is making) it, else run_here()."""
        w = self.worker
        while w is not None and key in w.pending and not w.broken:
            if self.queue:                    # this process's own share first (asked for earlier)
                k, c, n = self.queue.pop(0)
                try:
                    self.done[k] = self._here(run_here, c, n)
                    self.ran_here.add(k)
                except Exception as exc:      # that companion's failure, raised when it is asked for
                    self.errors[k] = exc
            else:
                self._collect()
        if key in self.errors:
            raise self.errors.pop(key)
        if key in self.done:
            if key not in self.ran_here:
                self.from_worker += 1
            self.ran_here.discard(key)
            return self.done.pop(key)
        self.queue = [it for it in self.queue if it[0] != key]
        return self._here(run_here, cfg, samples)

    def timed_here(self, cost_units: float, seconds: float) -> None:
        """A run made in this process outside the pool (the speculative run): its rate bounds
        the wait for the worker as this process's own companions do."""
        if cost_units > 0.0 and seconds > 0.0:
            self.here_cost += cost_units
            self.here_seconds += seconds

    def _here(self, run_here, cfg, samples):
        import time
        t0 = time.perf_counter()
        with self.one_thread():
            out = run_here(cfg, samples)
        self.timed_here(cost(cfg), time.perf_counter() - t0)
        return out

    def one_thread(self):
        """A context in which this process's BLAS uses one thread while the worker computes:
        two processes on two cores with two BLAS threads each made this one's companions
        1.8× slower (the threads' spin waits; measured on the default scene), while one
        thread costs nothing at a strip's sizes. (A serial 3D slab's MUMPS factorisation
        is 1.3× slower on one thread than on two: outside this context nothing is limited.)"""
        import contextlib
        w = self.worker
        if w is None or w.broken or not w.pending:
            return contextlib.nullcontext()
        try:
            from threadpoolctl import threadpool_limits
        except ImportError:                  # a tree updated without reinstalling: slower, not wrong
            return contextlib.nullcontext()
        return threadpool_limits(1)

    def close(self) -> None:
        if self.worker is not None:
            self.worker.close()
            self.worker = None
        self.queue, self.done, self.errors = [], {}, {}


_pool = {"pool": None, "worker": None}


def wanted() -> bool:
    """A worker for this process's runs: one process, no launcher, two usable cores."""
    from cellmig.cli import LAUNCHED
    from cellmig.app.executor import in_worker, usable_cores
    return (os.environ.get(ENV_SWITCH, "1") != "0" and not any(k in os.environ for k in LAUNCHED)
            and not in_worker() and usable_cores() >= 2)


def start_early(petsc_tokens: list[str]) -> None:
    """Start the worker at the beginning of a `cellmig run` (it imports numpy, PETSc and
    cellmig while this process reads its config); `pool()` hands it to the estimate, `stop()`
    ends it."""
    if _pool["worker"] is not None or not wanted():
        return
    import numpy  # noqa: F401   (imported once, for both processes)

    import cellmig.accuracy  # noqa: F401
    import cellmig.config  # noqa: F401
    if "mpi4py.MPI" in sys.modules or "petsc4py.PETSc" in sys.modules:
        return                              # too late to fork: MPI has started in this process
    try:
        _pool["worker"] = Worker(petsc_tokens)
    except OSError:                         # no fork (process limits): everything runs here
        _pool["worker"] = None


def pool(comm):
    """The companions' pool of this run: with the worker on one process, without it else."""
    if _pool["pool"] is None:
        _pool["pool"] = Pool(_pool["worker"] if comm.Get_size() == 1 else None)
    return _pool["pool"]


def key_of(cfg: dict, samples: int) -> str:
    """A companion's identity in the pool: its whole config (not accuracy.companion_key, which
    names the discretisation alone: one process may estimate several scenes)."""
    import hashlib
    return hashlib.sha1(pickle.dumps((cfg, samples), protocol=4)).hexdigest()


def in_worker_count() -> int:
    """How many of this process's companions so far were the worker's."""
    return _pool["pool"].from_worker if _pool["pool"] is not None else 0


def worker_timed_out() -> bool:
    """Whether this process gave up waiting for the worker (and ran its companions itself)."""
    p = _pool["pool"]
    return bool(p is not None and p.worker is not None and getattr(p.worker, "timed_out", False))


def stop() -> None:
    if _pool["pool"] is not None:
        _pool["pool"].close()
    elif _pool["worker"] is not None:
        _pool["worker"].close()
    _pool["pool"] = _pool["worker"] = None


def serve(inp, out, petsc_tokens: list[str]) -> None:
    """The worker (a fork of the command's process): companions named on `inp`, their samples
    on `out` (pickled, framed), until `inp` ends."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)          # Ctrl-C is the run's; EOF or a kill ends us
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)                                    # nothing of ours on the command's stdout
    os.dup2(devnull, 2)                                    # nor its stderr: a failure is answered, and rerun there
    os.environ[ENV_SWITCH] = "0"                           # a worker starts no worker of its own
    try:
        from threadpoolctl import threadpool_limits        # one core each (see Pool._here)
        threadpool_limits(1)
    except Exception:
        pass
    from cellmig.app.executor import THREAD_ENV
    os.environ.update({k: v for k, v in THREAD_ENV.items() if k not in os.environ})
    from mpi4py import MPI
    from cellmig.core import options
    if "petsc4py.PETSc" not in sys.modules:      # not the current folder's .petscrc (the parent said so)
        options.start_petsc("cellmig-companion", petsc_tokens, comm=MPI.COMM_SELF, warn=False)
    options.init(list(petsc_tokens))
    signal.signal(signal.SIGPIPE, signal.SIG_IGN)          # a parent gone: a write error, not PETSc's abort
    from cellmig import accuracy
    from cellmig.config import import_plugins
    from cellmig.config import load_builtins
    import cellmig.model.simulation  # noqa: F401   (imported before the first companion)
    load_builtins()
    while True:
        try:
            msg = _receive(inp)
        except EOFError:
            break
        _, cfg, samples = msg
        try:
            # the config's types, as the parent has them (its load_config allowed the modules)
            import_plugins(cfg.get("plugins") or [], {}, "plugins", trusted=True)
            answer = (True, accuracy.sample(cfg, MPI.COMM_WORLD, samples))
        except Exception as exc:                           # the parent runs it again itself
            answer = (False, f"{type(exc).__name__}: {exc}")
        try:
            _send(out, answer)
        except OSError:
            break
    try:                                                   # no session files of Open MPI's left behind
        MPI.Finalize()
    except Exception:
        pass
