"""The test harness itself: a command a test launches under mpiexec starts, whether its
environment is conftest.ENV or the test's own copy of os.environ, on a pytest-xdist worker too
(whose environment the controller's MPI start would otherwise have filled with its own)."""
import os
import subprocess

from conftest import ENV


def _mpiexec_starts(env):
    r = subprocess.run(["mpiexec", "-n", "2", "hostname"], capture_output=True, text=True, timeout=60,
                       env=dict(env, OMPI_MCA_rmaps_base_oversubscribe="1"))
    return r.returncode == 0 and len(r.stdout.split()) == 2, r.stdout + r.stderr


def test_mpiexec_starts_from_conftest_env():
    ok, out = _mpiexec_starts(ENV)
    assert ok, out


def test_mpiexec_starts_from_the_tests_own_environment():
    ok, out = _mpiexec_starts(os.environ)
    assert ok, out
