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
