"""Independent runs (sweep points, a fit's independent evaluations) on an existing executor.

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
"""
from __future__ import annotations

import os
import sys
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Sequence

# one thread each: the workers already use every core
THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
              "BLIS_NUM_THREADS": "1", "VECLIB_MAXIMUM_THREADS": "1", "NUMEXPR_NUM_THREADS": "1"}

# what an MPI launcher (mpiexec, srun) puts into its processes' environment; a local worker
# that inherited it would take itself for the launcher's rank 0 and fail in MPI_Init
_LAUNCHER_PREFIXES = ("OMPI_", "PMIX_", "PMI_", "HYDRA_", "I_MPI_HYDRA", "MPIR_")
_LAUNCHER_NAMES = ("MPI_LOCALNRANKS", "MPI_LOCALRANKID")
_KEEP = ("OMPI_ALLOW_RUN_AS_ROOT", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM")

_in_worker = False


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


def in_worker() -> bool:
    """True in a worker process of `map_points` (local or mpi4py.futures)."""
    return _in_worker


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
        from cellmig.registries import load_builtins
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


def _init_worker(petsc_tokens: Sequence[str], local: bool) -> None:
    """Runs in each worker before any point: one thread, PETSc on COMM_SELF with the
    command line's PETSc options (as the parent has them)."""
    global _in_worker
    _in_worker = True
    if local:   # a process of our own, not one the launcher started
        for k in list(os.environ):
            if (k.startswith(_LAUNCHER_PREFIXES) and k not in _KEEP) or k in _LAUNCHER_NAMES:
                del os.environ[k]
    os.environ.update(THREAD_ENV)
    from cellmig import trust
    trust.drop_cwd_from_path()      # an mpi4py.futures worker's `python -m` put it there
    from mpi4py import MPI
    if "petsc4py.PETSc" not in sys.modules:
        import petsc4py
        petsc4py.init(["cellmig-worker"] + list(petsc_tokens), comm=MPI.COMM_SELF)
    from cellmig.core import options
    options.init(list(petsc_tokens))


def _call(fn: Callable, index: int, point) -> Outcome:
    t0 = time.perf_counter()
    try:
        value = fn(point)
    except Exception as exc:      # a point's error is that point's, not the ensemble's
        return Outcome(index, False, error=f"{type(exc).__name__}: {exc}", detail=traceback.format_exc(),
                       seconds=time.perf_counter() - t0)
    return Outcome(index, True, value=value, seconds=time.perf_counter() - t0)


def map_points(fn: Callable, points: Sequence, jobs: int = 1, petsc_options: Sequence[str] = (),
               on_done: Callable[[Outcome], None] | None = None) -> list[Outcome]:
    """[Outcome of fn(point) for point in points] in order, the points run concurrently where
    an executor is at hand (see the module's doc). `on_done(outcome)` is called in this
    process as each point ends (in completion order). `petsc_options`: the command line's
    PETSc options, given to PETSc in every worker."""
    points = list(points)
    kind = executor_kind(jobs)
    if kind == "serial" or not points:
        out = []
        for i, p in enumerate(points):
            o = _call(fn, i, p)
            out.append(o)
            if on_done:
                on_done(o)
        return out
    if kind == "mpi4py.futures":
        from mpi4py.futures import MPIPoolExecutor

        def make(workers):
            return MPIPoolExecutor(initializer=_init_worker, initargs=(tuple(petsc_options), False), env=THREAD_ENV)
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        ctx = multiprocessing.get_context("spawn")

        def make(workers):
            return ProcessPoolExecutor(max_workers=workers or min(jobs, len(points)), mp_context=ctx, initializer=_init_worker,
                                       initargs=(tuple(petsc_options), True))
    return _run_pool(make, fn, points, on_done)


def _run_pool(make, fn, points, on_done) -> list[Outcome]:
    """All points on one pool. A worker that dies breaks the whole pool (every point not yet
    finished gets BrokenProcessPool, the bystanders too): those points are then run again
    one at a time, each on a fresh one-worker pool, so that the one that kills its process
    is found and reported and the others still give their results."""
    results: list[Outcome | None] = [None] * len(points)

    def finished(o):
        results[o.index] = o
        if on_done:
            on_done(o)
    broken = _submit_all(make(None), fn, list(range(len(points))), points, finished)
    for i in broken:
        if _submit_all(make(1), fn, [i], points, finished):
            finished(Outcome(i, False, error="its worker process died (a crash, or the OOM killer)"))
    return results  # type: ignore[return-value]


def _submit_all(ex, fn, indices, points, finished) -> list[int]:
    """Run points[indices] on executor `ex`; the indices whose futures broke with the pool."""
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool
    broken = []
    try:
        futs = {ex.submit(_call, fn, i, points[i]): i for i in indices}
        pending = set(futs)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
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
    ex.shutdown(wait=True)
    return sorted(broken)
