import os
import sys

import pytest

os.environ.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
os.environ.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")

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
# the paper's scheme: what `cellmig run` without a config ran before it asked for an accuracy
PAPER = os.path.join(ROOT, "configs", "homogeneous_paper_scheme.yaml")
CELLMIG = [sys.executable, "-m", "cellmig.cli"]
ENV = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
           OMPI_MCA_rmaps_base_oversubscribe="1")


def run_cellmig(*args, ranks=1, timeout=300, env=None, cwd=ROOT, check=False, **popen):
    """`cellmig ARGS` as a user types it (under `mpiexec -n RANKS` when ranks > 1): the
    CompletedProcess, text output. check=True: an exit status other than 0 fails the test
    with both streams."""
    import subprocess
    cmd = (["mpiexec", "-n", str(ranks)] if ranks > 1 else []) + CELLMIG + [str(a) for a in args]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env or ENV, cwd=cwd, **popen)
    if check and r.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} -> {r.returncode}\n{r.stdout}\n{r.stderr}")
    return r
