"""Ensembles: map_points on local workers, `sweep -j N` and `python -m mpi4py.futures` against the serial sweep."""
import csv
import json
import os
import subprocess
import sys

import pytest

from cellmig.app import executor

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENV = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
           OMPI_MCA_rmaps_base_oversubscribe="1")


def square_or_fail(x):
    """A point-runner: x², a ValueError for 3, a dead process for 5; and where it ran."""
    if x == 3:
        raise ValueError("three is not allowed")
    if x == 5:
        os._exit(7)
    from petsc4py import PETSc
    return x * x, os.getpid(), executor.own_comm().Get_size(), PETSc.COMM_WORLD.getSize(), \
        os.environ.get("OPENBLAS_NUM_THREADS")


def test_map_points_serial_keeps_order_and_errors():
    seen = []
    out = executor.map_points(square_or_fail, [2, 3, 4], jobs=1, on_done=lambda o: seen.append(o.index))
    assert seen == [0, 1, 2]
    assert [o.ok for o in out] == [True, False, True]
    assert out[0].value[0] == 4 and out[2].value[0] == 16 and out[0].value[1] == os.getpid()
    assert out[1].error == "ValueError: three is not allowed" and "square_or_fail" in out[1].detail


def test_map_points_on_workers_in_order_with_a_failing_point_and_a_dying_one():
    """Results in the order of the points; an exception is that point's error; a worker
    process that dies fails its point only (the others, bystanders of the broken pool,
    are run again); each worker is a process of its own, on COMM_SELF, one BLAS thread."""
    done = []
    out = executor.map_points(square_or_fail, [0, 1, 2, 3, 4, 5], jobs=2, on_done=lambda o: done.append(o.index))
    assert sorted(done) == list(range(6))
    assert [o.index for o in out] == list(range(6))
    ok = {i: o.value for i, o in enumerate(out) if o.ok}
    assert sorted(ok) == [0, 1, 2, 4]
    assert all(v[0] == x * x for x, v in ok.items())
    assert all(v[1] != os.getpid() and v[2] == 1 and v[3] == 1 and v[4] == "1" for v in ok.values())
    assert out[3].error == "ValueError: three is not allowed"
    assert "worker process died" in out[5].error


TINY = ["--set", "domain.cells=20", "--set", "output.fields=false", "--set", "output.figures=false",
        "--set", "time.end=5 min", "--set", "time.dt_min=60 s", "--set", "solver.snes_rtol=1e-14",
        "--set", "solver.snes_atol=1e-30"]
# snes_max_it = 1 cannot meet those tolerances: those two points fail, the others complete
GRID = ["--param", "solver.snes_max_it=1,25", "--param", "model.traction.xi=2 Pa,8 Pa"]


def _sweep(out, *extra, mpi=0):
    cmd = [sys.executable, "-m", "cellmig", "sweep", os.path.join(ROOT, "configs", "sweep_xi.yaml"), "-o", str(out),
           *TINY, *GRID, *extra]
    if mpi:
        cmd = ["mpiexec", "-n", str(mpi), sys.executable, "-m", "mpi4py.futures"] + cmd[1:]
    from conftest import whole_machine     # here: the module is also imported by the pools' workers
    with whole_machine(mpi or 1):
        return subprocess.run(cmd, capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=300)


def _rows(p):
    with open(p, newline="") as fh:
        return list(csv.DictReader(fh))


def test_sweep_on_workers_matches_the_serial_sweep_and_reports_failures(tmp_path):
    serial, local, futures = tmp_path / "serial", tmp_path / "j2", tmp_path / "futures"
    runs = {d: _sweep(d, *extra, mpi=mpi) for d, extra, mpi in
            ((serial, (), 0), (local, ("-j", "2"), 0), (futures, (), 3))}
    ref = _rows(serial / "summary.csv")
    assert [r["status"] for r in ref] == ["failed", "failed", "completed", "completed"]
    for d, r in runs.items():
        assert r.returncode == 1, r.stdout + r.stderr             # two points failed, the others ran on
        assert "snes_max_it=1_xi=8_Pa: failed: time step failed at t = 0" in r.stdout, r.stdout
        assert "snes_max_it=25_xi=2_Pa: completed in" in r.stdout
        assert r.stdout.count("[sweep] summary:") == 1
        rows = _rows(d / "summary.csv")
        assert [x["point"] for x in rows] == [x["point"] for x in ref]
        for a, b in zip(rows, ref):
            assert {k: v for k, v in a.items() if k != "wall_seconds"} == {k: v for k, v in b.items() if k != "wall_seconds"}
        for p in ("snes_max_it=25_xi=2_Pa", "snes_max_it=25_xi=8_Pa"):
            for f in ("history.csv", "profile.csv"):
                assert (d / p / f).read_bytes() == (serial / p / f).read_bytes(), (d, p, f)
            assert json.loads((d / p / "run.json").read_text())["mpi_size"] == 1
        assert (d / "profiles.png").exists()
    assert "4 point(s) on 2 local worker processes" in runs[local].stdout
    assert "4 point(s) on the 2 workers of mpi4py.futures" in runs[futures].stdout
    # a rerun on workers skips exactly the points that completed with this config
    r = _sweep(local, "-j", "2")
    assert r.stdout.count("completed earlier with the same config and versions, skipped") == 2, r.stdout
    assert r.stdout.count("rerun: the earlier run is failed") == 2
    assert "2 point(s) on 2 local worker processes" in r.stdout
    # xi = 8 Pa migrates further than 2 Pa: the points are not one run copied
    x = {r["point"]: float(r["x_centroid"]) for r in ref if r["status"] == "completed"}
    assert x["snes_max_it=25_xi=8_Pa"] > 2 * x["snes_max_it=25_xi=2_Pa"] > 0


def test_sweep_j_under_mpiexec_without_futures_is_an_error(tmp_path):
    from conftest import run_cellmig     # here: the module is also imported by the pools' workers
    r = run_cellmig("sweep", os.path.join(ROOT, "configs", "sweep_xi.yaml"), "-o", tmp_path / "S", "-j", "2",
                    "--param", "model.traction.xi=2 Pa", ranks=2, env=ENV, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "mpi4py.futures" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("jobs", ["-1"])
def test_sweep_negative_jobs_is_an_error(tmp_path, jobs):
    from conftest import run_cellmig
    r = run_cellmig("sweep", os.path.join(ROOT, "configs", "sweep_xi.yaml"), "-o", tmp_path / "S", "-j", jobs,
                    "--param", "model.traction.xi=2 Pa", env=ENV, timeout=120)
    assert r.returncode == 2 and "-j -1" in r.stderr, r.stdout + r.stderr
