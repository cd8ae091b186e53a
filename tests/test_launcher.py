"""One answer to "did an MPI launcher start us?" (cellmig/core/launcher.py), used by the
singleton MPI set-up, the progress display, the rank before MPI starts and the early worker."""
import os

import pytest

from cellmig.core import launcher


@pytest.mark.parametrize("name", launcher.LAUNCHER_VARS)
def test_every_launcher_variable_says_launched(name, monkeypatch):
    assert not launcher.launched({})
    assert launcher.launched({name: "1"})
    # every user of the answer agrees (they once had four lists that disagreed)
    import sys
    from cellmig import cli
    monkeypatch.delitem(sys.modules, "mpi4py.MPI", raising=False)    # as before MPI starts
    env = {name: "1"}
    assert cli.quick_singleton_mpi(env) is False and env == {name: "1"}
    assert cli.quick_singleton_mpi({}) is True
    from cellmig.app import executor, runner
    for k in launcher.LAUNCHER_VARS:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv(name, "1")
    monkeypatch.setattr("sys.stdout.isatty", lambda: True)
    monkeypatch.setenv("TERM", "xterm")
    assert runner.interactive_stdout() is False
    monkeypatch.setattr(executor, "EarlyWorker", lambda tokens: pytest.fail("a worker under a launcher"))
    executor.start_early_worker([])
    assert executor.early_worker() is None


def test_the_rank_is_the_launcher_s_and_0_without_one():
    assert launcher.launcher_rank({}) == 0
    assert launcher.launcher_rank({"SLURM_PROCID": "3"}) == 0          # a batch script, not a step
    assert launcher.launcher_rank({"SLURM_STEP_ID": "0", "SLURM_PROCID": "3"}) == 3
    assert launcher.launcher_rank({"OMPI_COMM_WORLD_SIZE": "2", "OMPI_COMM_WORLD_RANK": "1"}) == 1
    assert launcher.launcher_rank({"PMI_SIZE": "4", "PMI_RANK": "2"}) == 2


def test_a_local_worker_forgets_the_launcher_but_keeps_what_we_set():
    env = {"OMPI_COMM_WORLD_SIZE": "2", "PMIX_RANK": "0", "HYDRA_CONTROL_FD": "5", "MPI_LOCALNRANKS": "2",
           "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1", "HOME": os.environ.get("HOME", "/")}
    launcher.forget_launcher(env)
    assert not launcher.launched(env)
    assert set(env) == {"OMPI_ALLOW_RUN_AS_ROOT", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "HOME"}
