"""The benchmark runner's quick mode, so that it cannot rot (it measures; it asserts little)."""
import json
import os
import subprocess
import sys
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.slow
def test_quick_runner(tmp_path):
    t0 = time.time()
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    r = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "run.py"), "--quick", "--out", str(tmp_path),
                        "--doc", str(tmp_path / "report.md")], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert time.time() - t0 < 180
    res = json.load(open(tmp_path / "accuracy_quick.json"))
    for key in ("workprecision", "peer_fd", "peer_skfem", "scaling", "chain", "failures"):
        assert key in res
    for png in ("workprecision.png", "scaling.png", "chain.png"):
        assert (tmp_path / png).stat().st_size > 1000
    assert "Where methods fail" in (tmp_path / "report.md").read_text()
    # the measured failure modes are what the doc says they are
    f = res["failures"]
    assert max(f["crank_nicolson"]["cn"]["tv_excess_per_step"]) > 0.5
    assert max(f["crank_nicolson"]["beuler"]["tv_excess_per_step"]) < 1e-10
    assert f["explicit_diffusion"]["dt=1.1x"]["max_abs_p"] > 1e3 > f["explicit_diffusion"]["dt=0.9x"]["max_abs_p"]
    assert all(z == 1 for _, z in f["mixed_pairs"]["inf_sup"]["P2-P1"])
    assert all(z > 1 for _, z in f["mixed_pairs"]["inf_sup"]["P1-P1"])
    assert any("inf-sup" in w for w in f["mixed_pairs"]["P1-P1"]["warnings"])


def test_checkpoint_memory_quick(tmp_path):
    """benchmarks/checkpoint_memory.py --quick: peaks of each rank during checkpoint and
    restart, HDF5 and npz, 1 and 2 ranks, against its peak while running (target < 1.5×)."""
    out = tmp_path / "mem.json"
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    r = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "checkpoint_memory.py"), "--quick",
                        "--out", str(out)], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    res = json.load(open(out))["results"]
    assert {(x["container"], x["ranks"]) for x in res} == {("h5", 1), ("npz", 1), ("h5", 2), ("npz", 2)}
    for x in res:
        assert len(x["per_rank"]) == x["ranks"]
        for row in x["per_rank"]:
            assert row["reset_ok"]                      # the peaks are per phase, not since start-up
            assert 50 < row["running_mb"] < 4000
        assert x["max_checkpoint_ratio"] < 1.5 and x["max_restore_ratio"] < 1.5, x
