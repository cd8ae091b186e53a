import contextlib
import fcntl
import json
import os
import signal
import subprocess
import sys
import tempfile

import pytest

os.environ.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
os.environ.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
# Starting MPI writes the singleton's PMIX_*/OMPI_MCA_* variables into this process's
# environment. A pytest-xdist worker inherits them from the controller, and with them its own MPI
# start and every mpiexec it launches take themselves for a part of the controller's singleton
# and fail without a word. So the controller hands down its environment from before MPI in one
# variable, and a worker puts that environment back before it starts MPI.
if "CELLMIG_TEST_ENV" in os.environ:
    _BEFORE_MPI = json.loads(os.environ["CELLMIG_TEST_ENV"])
    for _k in [k for k in os.environ if k not in _BEFORE_MPI and not k.startswith(("PYTEST_", "CELLMIG_TEST_ENV"))]:
        del os.environ[_k]
    os.environ.update(_BEFORE_MPI)
else:
    _BEFORE_MPI = dict(os.environ)
    os.environ["CELLMIG_TEST_ENV"] = json.dumps(_BEFORE_MPI)

from mpi4py import MPI  # noqa: E402

COMM = MPI.COMM_WORLD


def pytest_configure(config):
    # Under mpiexec only rank 0 reports; the others stay quiet (their failures still fail
    # the run, because pytest's exit status is per rank and mpiexec returns the worst).
    if COMM.Get_rank() != 0:
        sys.stdout = open(os.devnull, "w")


def pytest_collection_modifyitems(config, items):
    size = COMM.Get_size()
    for item in items:
        if "mpi" in item.keywords and size < 2:
            item.add_marker(pytest.mark.skip(reason="needs mpiexec -n 2 (make test-mpi)"))
        if "mpi" not in item.keywords and size > 1:
            item.add_marker(pytest.mark.skip(reason="serial test"))


@pytest.fixture
def comm():
    return COMM


# -- one way to call the `cellmig` command from a test ---------------------------------------

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# the paper's scheme: a fixed scheme (no accuracy asked), the scene most command tests run
PAPER = os.path.join(ROOT, "configs", "homogeneous_paper_scheme.yaml")
CELLMIG = [sys.executable, "-m", "cellmig.cli"]
# oversubscribe: -n 3 on two cores; yield when idle: two xdist workers' mpiexec jobs share the two
# cores without either knowing, and ranks spinning in a wait would starve the others (polling only:
# the numbers do not change)
ENV = dict(_BEFORE_MPI, OMPI_MCA_rmaps_base_oversubscribe="1", OMPI_MCA_mpi_yield_when_idle="1")


# Two xdist workers share the two cores. A command on several MPI ranks beside another
# command oversubscribes them, and ranks waiting in MPI spin for their share (a 7 s sweep under
# mpiexec took 120 s so). So a launch on several ranks has the machine's commands to itself: it
# holds this lock exclusively, every one-process launch holds it shared. Only between xdist
# workers: under `mpiexec pytest` (make test-mpi) the ranks of one test must not wait for each other.
_MACHINE_LOCK = os.path.join(tempfile.gettempdir(), f"cellmig-tests-{os.getuid()}.lock")
_held = {"exclusive": False}


@contextlib.contextmanager
def whole_machine(ranks: int):
    """Hold the test commands' lock: exclusively for `ranks` > 1, else shared (a no-op outside
    pytest-xdist, and inside a block that already holds it exclusively)."""
    if "PYTEST_XDIST_WORKER" not in os.environ or _held["exclusive"]:
        yield
        return
    fd = os.open(_MACHINE_LOCK, os.O_CREAT | os.O_RDWR, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX if ranks > 1 else fcntl.LOCK_SH)
        _held["exclusive"] = ranks > 1
        yield
    finally:
        _held["exclusive"] = False
        os.close(fd)


def run_cellmig(*args, ranks=1, timeout=300, env=None, cwd=ROOT, check=False, **run):
    """`cellmig ARGS` as a user types it (under `mpiexec -n RANKS` when ranks > 1): the
    CompletedProcess, text output. env: the whole environment (default ENV); cwd: where it
    runs; timeout: seconds until a hung command fails the test; check=True: an exit status
    other than 0 fails the test with both streams; anything else (input=...) goes to
    subprocess.run."""
    cmd = (["mpiexec", "-n", str(ranks)] if ranks > 1 else []) + CELLMIG + [str(a) for a in args]
    with whole_machine(ranks):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env or ENV, cwd=cwd, **run)
    if check and r.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} -> {r.returncode}\n{r.stdout}\n{r.stderr}")
    return r


@contextlib.contextmanager
def hang_guard(seconds):
    """Fail the test if the block has not ended after `seconds` (a hang, not a timing: the
    bound is far above what the block takes)."""
    def hung(*_):
        raise AssertionError(f"still running after {seconds} s")
    old = signal.signal(signal.SIGALRM, hung)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
