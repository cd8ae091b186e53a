"""Independent runs (sweep points, a fit's independent evaluations, an estimate's companions)
on concurrent.futures / mpi4py.futures.

`map_points(fn, points, jobs)` calls `fn(point)` for every point and returns one `Outcome`
per point, in the order of `points`, whatever order they finish in. Where they run:

- in `python -m mpi4py.futures ...` (under `mpiexec -n K`, across machines): on the K − 1
  worker processes of mpi4py.futures' shared pool (`MPIPoolExecutor`);
- else with `jobs > 1`: on `jobs` local worker processes (`ProcessPoolExecutor`, 'spawn'
  context: a process that has initialised MPI and PETSc must not be forked);
- else here, one after another (under `mpiexec -n 2 cellmig sweep` every rank calls `fn`
  for every point, so each point runs on all ranks, as a single run does).

Every worker is one MPI process of its own: PETSc is initialised on MPI.COMM_SELF (so that
PETSc.COMM_WORLD is that process alone) and `own_comm()` is COMM_SELF there — under
mpi4py.futures MPI.COMM_WORLD spans every process of the job, and a collective on it from
one point would wait forever for the others. BLAS/OpenMP get one thread per worker.

`fn` and the points must be picklable (a module-level function, plain data). An exception
in `fn` becomes that point's `Outcome.error` (the others go on); so does a worker process
that dies (a crash, the OOM killer) breaks a local pool for every point not yet finished:
those are run again one by one, and the one whose process dies alone is reported as failed.

`map_points(..., stop=Stop())` (a sweep): SIGINT/SIGTERM to this process stop the whole
ensemble. No further point starts (`Outcome.started` False), the running points get the
signal once (a run then ends `interrupted` with its checkpoint, runner.py) and report, and
map_points returns; `stop.signum` says which signal came. Local workers are then in a process
group of their own, so that Ctrl-C at a terminal reaches them once, through this process, and
they end with it (Linux's parent-death signal) should this process die without a word. A
second signal ends this process and the running points at once.

`EarlyWorker` (an estimate's companions beside `cellmig run`): one local worker process,
forked when the command starts, before MPI and PETSc start in it, so that it is ready
when the first companion comes; `start_early_worker`, `early_worker`, `stop_early_worker`.
"""
from __future__ import annotations

import os
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Sequence

# one thread each: the workers already use every core
THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
              "BLIS_NUM_THREADS": "1", "VECLIB_MAXIMUM_THREADS": "1", "NUMEXPR_NUM_THREADS": "1"}


_in_worker = False
# in a worker started with a Stop: the signal that came (0: none), whether a point is running,
# the parent's shared flag (local workers: set by the parent before it forwards a signal)
_stop_mode = False
_stop_signal = 0
_in_point = False
_parent_flag = None
_parent_pid = None


@dataclass
class Outcome:
    """What became of one point: `value` (fn's return value) when `ok`, else `error` (a
    one-line reason; `detail`: the traceback). `seconds`: wall time of fn in its process."""
    index: int
    ok: bool
    value: Any = None
    error: str | None = None
    detail: str | None = None
    seconds: float = 0.0
    started: bool = True
    interrupted: bool = False


class Stop:
    """SIGINT/SIGTERM handling for an ensemble (see the module's doc); a context manager
    that installs it in this process (main thread only) and restores the handlers after.
    `signum`: the first signal that came, None if none. `on_abort()`: called before this
    process ends at once on a second signal (a last summary)."""

    def __init__(self, on_abort: Callable[[int], None] | None = None):
        self.signum: int | None = None
        self.on_abort = on_abort
        self._old: dict = {}
        self.worker_pids: Callable[[], list] = list
        self.flag = None
        self.in_point = False       # a point runs in this process (the serial ensemble)

    def __enter__(self):
        import threading
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.getsignal(sig)
                signal.signal(sig, self._note)
        return self

    def __exit__(self, *exc):
        for sig, h in self._old.items():
            signal.signal(sig, h)
        self._old = {}

    def _note(self, signum, frame):
        if self.signum is not None:
            # a second signal: the user will not wait for the points' checkpoints
            self._forward(signum)
            if self.on_abort:
                self.on_abort(signum)
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        self.note(signum)
        if self.in_point and own_comm().Get_size() == 1:
            # a point here, before its run took the signals over (runner.execute): stop it
            raise KeyboardInterrupt(signum)

    def note(self, signum: int) -> None:
        """The ensemble is to stop (a signal here, or a point run here that one stopped)."""
        if self.signum is None:
            self.signum = signum
            self._forward(signum)

    def _forward(self, signum):
        if self.flag is not None:
            self.flag.value = signum      # first: no worker starts a point after this
        for pid in self.worker_pids():
            try:
                os.kill(pid, signum)
            except OSError:
                pass

    def stopped(self, comm=None) -> bool:
        """Whether to stop, agreed on by every rank of `comm` (a collective call when it has several)."""
        if comm is None or comm.Get_size() == 1:
            return self.signum is not None
        from mpi4py import MPI
        sig = comm.allreduce(self.signum or 0, op=MPI.MAX)
        if sig and self.signum is None:
            self.signum = sig
        return bool(sig)


def point_stopped_by(signum: int) -> None:
    """Called in a worker when a signal stopped its point: under mpi4py.futures the launcher
    gives a signal to every process, so that worker takes no further point (a local worker
    is told by its parent's shared flag instead)."""
    global _stop_signal
    if _in_worker and _parent_flag is None:
        _stop_signal = _stop_signal or signum


def _worker_signal(signum, frame):
    """A worker's SIGINT/SIGTERM outside a run (a run has its own: runner.execute)."""
    global _stop_signal
    if _parent_pid is not None and os.getppid() != _parent_pid:
        os._exit(128 + signum)             # the parent is gone: no one to report to
    _stop_signal = _stop_signal or signum
    if _in_point:
        raise KeyboardInterrupt(signum)


def _detach(flag) -> None:
    """A local worker of a Stop ensemble: a process group of its own (a terminal's Ctrl-C
    reaches it through the parent, once), SIGTERM when the parent dies, and signals noted."""
    global _parent_flag, _parent_pid
    _parent_flag, _parent_pid = flag, os.getppid()
    try:
        os.setpgid(0, 0)
    except OSError:
        pass
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)     # PR_SET_PDEATHSIG
    except Exception:
        pass
    if os.getppid() != _parent_pid:
        os._exit(1)


def _futures_root() -> bool:
    """True in the process that runs the script under `python -m mpi4py.futures` with workers."""
    if "mpi4py.futures" not in sys.modules:
        return False
    try:
        from mpi4py.futures import _core
    except ImportError:  # pragma: no cover
        return False
    from mpi4py import MPI
    return getattr(_core, "SharedPool", None) is not None and MPI.COMM_WORLD.Get_size() > 1


def futures_workers() -> int:
    """The number of workers of mpi4py.futures' shared pool (0 outside it)."""
    if not _futures_root():
        return 0
    from mpi4py import MPI
    return MPI.COMM_WORLD.Get_size() - 1


def own_comm():
    """The communicator a run started in this process spans: MPI.COMM_WORLD, except in an
    ensemble's worker and in the root of `python -m mpi4py.futures` (whose COMM_WORLD also
    holds the pool's workers, which never join a collective of a run): MPI.COMM_SELF."""
    from mpi4py import MPI
    return MPI.COMM_SELF if _in_worker or _futures_root() else MPI.COMM_WORLD


def prepare_point(cfg: dict):
    """What a point's function calls first: in a worker, the config's plugin modules are
    imported (their types must be registered in that process too); returns the
    communicator the point's run spans (own_comm)."""
    if _in_worker:
        from cellmig.config import import_plugins
        from cellmig.config import load_builtins
        load_builtins()
        # the parent's load_config let them through (installed, or --allow-plugin): the same here
        import_plugins(cfg.get("plugins") or [], {}, "plugins", trusted=True)
    return own_comm()


def petsc_comm():
    """The communicator PETSc is to be initialised on in this process (see own_comm);
    None: PETSc's default, MPI.COMM_WORLD."""
    return own_comm() if _in_worker or _futures_root() else None


def executor_kind(jobs: int) -> str:
    """'mpi4py.futures', 'processes' or 'serial': where map_points(…, jobs) runs its points."""
    if _futures_root():
        return "mpi4py.futures"
    return "processes" if jobs > 1 else "serial"


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _init_worker(petsc_tokens: Sequence[str], local: bool, stop=False, flag=None) -> None:
    """Runs in each worker before any point: one thread, PETSc on COMM_SELF with the
    command line's PETSc options (as the parent has them). `stop`: an ensemble with a Stop
    (signals noted, local workers detached: _detach, with the parent's shared `flag`)."""
    global _in_worker, _stop_mode
    _in_worker = True
    if stop:
        _stop_mode = True
        if local:
            _detach(flag)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, _worker_signal)
    if local:   # a process of our own, not one the launcher started
        from cellmig.core.launcher import forget_launcher
        forget_launcher()
    os.environ.update(THREAD_ENV)
    from cellmig.config import trust
    trust.drop_cwd_from_path()      # an mpi4py.futures worker's `python -m` put it there
    from mpi4py import MPI
    from cellmig.core import options
    if "petsc4py.PETSc" not in sys.modules:      # not the current folder's .petscrc (the parent said so)
        options.start_petsc("cellmig-worker", petsc_tokens, comm=MPI.COMM_SELF, warn=False)
    options.init(list(petsc_tokens))


def _signal_name(signum) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def _not_run(index: int, signum) -> Outcome:
    return Outcome(index, False, error=f"{_signal_name(signum)} came before it started", started=False)


def _call(fn: Callable, index: int, point, stop: Stop | None = None) -> Outcome:
    """fn(point) as an Outcome. In a worker of a Stop ensemble (or with `stop`, here) a
    point does not start once a signal came, and one that comes before its run takes the
    signals over ends it as interrupted."""
    global _in_point
    catch = stop is not None or _stop_mode
    early = stop.signum if stop is not None else (_stop_signal or (_parent_flag.value if _parent_flag is not None else 0))
    if catch and early:
        return _not_run(index, early)
    t0 = time.perf_counter()
    if stop is not None:
        stop.in_point = True
    _in_point = True
    try:
        value = fn(point)
    except KeyboardInterrupt as exc:
        if not catch:
            raise
        signum = exc.args[0] if exc.args and isinstance(exc.args[0], int) else signal.SIGINT
        return Outcome(index, False, error=f"{_signal_name(signum)} before its run started",
                       seconds=time.perf_counter() - t0, interrupted=True)
    except Exception as exc:      # a point's error is that point's, not the ensemble's
        return Outcome(index, False, error=f"{type(exc).__name__}: {exc}", detail=traceback.format_exc(),
                       seconds=time.perf_counter() - t0)
    finally:
        _in_point = False
        if stop is not None:
            stop.in_point = False
    if _parent_pid is not None and os.getppid() != _parent_pid:
        os._exit(0)                # the parent died meanwhile: no one to report to
    return Outcome(index, True, value=value, seconds=time.perf_counter() - t0)


def map_points(fn: Callable, points: Sequence, jobs: int = 1, petsc_options: Sequence[str] = (),
               on_done: Callable[[Outcome], None] | None = None, stop: Stop | None = None) -> list[Outcome]:
    """[Outcome of fn(point) for point in points] in order, the points run concurrently where
    an executor is at hand (see the module's doc). `on_done(outcome)` is called in this
    process as each point ends (in completion order). `petsc_options`: the command line's
    PETSc options, given to PETSc in every worker. `stop`: a Stop, entered by the caller;
    after a signal the points not started are Outcomes with `started` False (on_done is
    called for them too)."""
    points = list(points)
    kind = executor_kind(jobs)
    if kind == "serial" or not points:
        return _run_here(fn, points, on_done, stop)
    if kind == "mpi4py.futures":
        from mpi4py.futures import MPIPoolExecutor

        def make(workers):
            return MPIPoolExecutor(initializer=_init_worker, initargs=(tuple(petsc_options), False, stop is not None),
                                   env=THREAD_ENV)
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        ctx = multiprocessing.get_context("spawn")
        flag = ctx.RawValue("i", 0) if stop is not None else None
        if stop is not None:
            stop.flag = flag

        def make(workers):
            return ProcessPoolExecutor(max_workers=workers or min(jobs, len(points)), mp_context=ctx, initializer=_init_worker,
                                       initargs=(tuple(petsc_options), True, stop is not None, flag))
    return _run_pool(make, fn, points, on_done, stop)


def _run_here(fn, points, on_done, stop) -> list[Outcome]:
    """The serial ensemble: one point after another in this process (on every rank alike)."""
    out = []
    comm = own_comm() if stop is not None else None
    for i, p in enumerate(points):
        o = _not_run(i, stop.signum) if stop is not None and stop.stopped(comm) else _call(fn, i, p, stop)
        out.append(o)
        if on_done:
            on_done(o)
    return out


def _run_pool(make, fn, points, on_done, stop=None) -> list[Outcome]:
    """All points on one pool. A worker that dies breaks the whole pool (every point not yet
    finished gets BrokenProcessPool, the bystanders too): those points are then run again
    one at a time, each on a fresh one-worker pool, so that the one that kills its process
    is found and reported and the others still give their results."""
    results: list[Outcome | None] = [None] * len(points)

    def finished(o):
        results[o.index] = o
        if on_done:
            on_done(o)
    broken = _submit_all(make(None), fn, list(range(len(points))), points, finished, stop)
    for i in broken:
        if stop is not None and stop.signum is not None:
            finished(Outcome(i, False, error=f"its worker process ended after {_signal_name(stop.signum)}",
                             interrupted=True))
        elif _submit_all(make(1), fn, [i], points, finished, stop):
            finished(Outcome(i, False, error="its worker process died (a crash, or the OOM killer)"))
    return results  # type: ignore[return-value]


def _submit_all(ex, fn, indices, points, finished, stop=None) -> list[int]:
    """Run points[indices] on executor `ex`; the indices whose futures broke with the pool.
    After a signal (`stop`) the futures not yet started are cancelled; the running ones are
    waited for (their points stop: the signal was forwarded to their processes)."""
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool
    broken = []
    try:
        futs = {ex.submit(_call, fn, i, points[i]): i for i in indices}
        if stop is not None:
            stop.worker_pids = lambda: list(getattr(ex, "_processes", None) or ())
        pending = set(futs)
        cancelled = False
        while pending:
            if stop is not None and stop.signum is not None and not cancelled:
                cancelled = True
                for f in sorted(pending, key=futs.get):
                    if f.cancel():
                        pending.discard(f)
                        finished(_not_run(futs[f], stop.signum))
                continue
            done, pending = wait(pending, timeout=0.1 if stop is not None else None, return_when=FIRST_COMPLETED)
            for f in sorted(done, key=futs.get):
                i = futs[f]
                try:
                    o = f.result()
                except BrokenProcessPool:
                    broken.append(i)
                    continue
                except Exception as exc:   # e.g. a result that cannot be pickled
                    o = Outcome(i, False, error=f"{type(exc).__name__}: {exc}", detail=traceback.format_exc())
                finished(o)
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        if stop is not None:
            stop.worker_pids = list
    ex.shutdown(wait=True)
    return sorted(broken)


# -- the early worker ------------------------------------------------------------------
ENV_SWITCH = "CELLMIG_COMPANION_WORKER"     # "0": no early worker
_early: dict = {"worker": None}


def _init_early(petsc_tokens: Sequence[str], parent: int) -> None:
    """The early worker's start: it ends with its parent (however that ends), leaves Ctrl-C
    to the command, writes nothing to the command's stdout/stderr (a failure is answered
    and run again there), and starts MPI (a singleton) and PETSc on one BLAS thread."""
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)     # PR_SET_PDEATHSIG
    except Exception:
        pass                             # elsewhere: the closed queue ends it after its companion
    if os.getppid() != parent:
        os._exit(0)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    os.environ[ENV_SWITCH] = "0"         # a worker starts no worker of its own
    os.environ.update({k: v for k, v in THREAD_ENV.items() if k not in os.environ})
    try:
        from threadpoolctl import threadpool_limits
        threadpool_limits(1)
    except Exception:
        pass
    from multiprocessing import util
    from mpi4py import MPI
    from cellmig.core import options
    if "petsc4py.PETSc" not in sys.modules:      # not the current folder's .petscrc (the parent said so)
        options.start_petsc("cellmig-companion", petsc_tokens, comm=MPI.COMM_SELF, warn=False)
    options.init(list(petsc_tokens))
    util.Finalize(None, MPI.Finalize, exitpriority=0)     # no session files of Open MPI's left behind
    from cellmig.config import load_builtins
    import cellmig.model.simulation  # noqa: F401   (imported before the first companion)
    load_builtins()


class EarlyWorker:
    """One forked worker process (a ProcessPoolExecutor of one, 'fork' context: its process
    starts at the first submit, made here). `result(future, timeout)` is the future's value,
    or None where it failed, the worker died or did not answer in time (then it is ended:
    `broken`, and `timed_out` for the last)."""

    def __init__(self, petsc_tokens: Sequence[str]):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        self.pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("fork"),
                                        initializer=_init_early, initargs=(tuple(petsc_tokens), os.getpid()))
        before = set(multiprocessing.active_children())
        self.pool.submit(int)                       # forks the worker now
        # the pool's process, to end it at once (the executor's own shutdown waits for it)
        self.processes = [p for p in multiprocessing.active_children() if p not in before]
        self.broken = self.timed_out = False
        self.futures: list = []

    def submit(self, fn: Callable, *args):
        """The future of fn(*args) in the worker, or None where the worker is gone."""
        from concurrent.futures.process import BrokenProcessPool
        if self.broken:
            return None
        try:
            self.futures.append(self.pool.submit(fn, *args))
        except (BrokenProcessPool, RuntimeError):   # it died (killed, out of memory): none is left
            self.close()
            return None
        return self.futures[-1]

    def result(self, future, timeout: float | None):
        from concurrent.futures import TimeoutError as Timeout
        from concurrent.futures.process import BrokenProcessPool
        try:
            return future.result(timeout)
        except Timeout:
            self.timed_out = True
            self.close()                            # its core back to this process
        except BrokenProcessPool:
            self.close()
        except Exception:                           # the companion's own failure: run again here
            pass
        return None

    def close(self) -> None:
        """End the worker: at once where it is computing, else it finalises MPI and exits
        (killed if not gone within 0.2 s)."""
        idle = not self.broken and all(f.done() for f in self.futures)
        self.broken = True
        if not idle:
            for p in self.processes:
                p.kill()
        self.pool.shutdown(wait=False, cancel_futures=True)
        for p in self.processes:
            p.join(0.2)
            if p.is_alive():
                p.kill()
                p.join()


def start_early_worker(petsc_tokens: Sequence[str]) -> None:
    """Start the early worker where it helps and cannot interfere: no launcher (under
    mpiexec every rank is busy), two usable cores, not in a worker, MPI not yet started
    here, and not with CELLMIG_COMPANION_WORKER=0."""
    from cellmig.core.launcher import launched
    if _early["worker"] is not None or os.environ.get(ENV_SWITCH, "1") == "0" or launched() or _in_worker \
            or usable_cores() < 2 or "mpi4py.MPI" in sys.modules or "petsc4py.PETSc" in sys.modules:
        return
    import numpy  # noqa: F401   (imported once, for both processes)

    import cellmig.accuracy  # noqa: F401
    import cellmig.config  # noqa: F401
    try:
        _early["worker"] = EarlyWorker(petsc_tokens)
    except OSError:                         # no fork (process limits): everything runs here
        _early["worker"] = None


def early_worker() -> EarlyWorker | None:
    return _early["worker"]


def stop_early_worker() -> None:
    if _early["worker"] is not None:
        _early["worker"].close()
        _early["worker"] = None
