"""The benchmark runner's quick mode, so that it cannot rot (it measures; it asserts little)."""
import json
import os
import subprocess
import sys
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _quick(script: str, out, timeout: int) -> dict:
    """Run benchmarks/<script> --quick --out <out> in a process; its JSON result."""
    r = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", script), "--quick", "--out", str(out)],
                       capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    return json.load(open(out))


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


def _peers():
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    import peers
    return peers


def _unpack(ab, band):
    import numpy as np
    m = ab.shape[1]
    A = np.zeros((m, m))
    for r in range(ab.shape[0]):
        j = np.arange(m)
        i = j + r - band
        ok = (i >= 0) & (i < m)
        A[i[ok], j[ok]] = ab[r, ok]
    return A


def test_peer_jacobians_are_the_derivatives():
    """The peers' analytic banded Jacobians (numpy P1/BE step, FD right-hand side) equal
    central differences of their residuals, also with a stiffness gradient, ξ and γ."""
    import numpy as np
    peers = _peers()
    rng = np.random.default_rng(3)
    for kw in ({}, {"xi": 0.008, "grad": 0.0575, "gamma": 1e-5}):
        y = np.tile([10.0, 0.3], 7) * rng.standard_normal(14)
        y[1], y[-1] = -1.0, 1.0
        p1, fd = peers.P1Strip(6, **kw), peers.FDStrip(6, **kw)
        yo = p1.initial()
        R = lambda z: p1.residual_jacobian(z, yo, 30.0)[0]
        jobs = ((_unpack(p1.residual_jacobian(y, yo, 30.0)[1], peers.BAND), R, True),
                (_unpack(fd.jac_packed(0.0, y), peers.BAND), lambda z: fd.rhs(0.0, z), False))
        for A, f, dirichlet in jobs:
            J = np.column_stack([(f(y + e) - f(y - e)) / 2e-6 for e in 1e-6 * np.eye(14)])
            if dirichlet:            # p prescribed at the edges: identity rows
                J[[1, -1]] = 0.0
                J[1, 1] = J[-1, -1] = 1.0
            assert np.abs(A - J).max() <= 1e-7 * np.abs(A).max()
        assert np.abs(fd.jac_sparse(0.0, y).toarray() - _unpack(fd.jac_packed(0.0, y), peers.BAND)).max() == 0.0


def test_numpy_peer_is_cellmig_discretisation():
    """The independent numpy P1 + backward-Euler peer (no cellmig inside) and cellmig's P1 BE
    on the same mesh and steps give the same edge trajectory to solver tolerance: the same
    model (MODEL.md) discretised the same way; and its σ_xx vanishes at the free edges' cells
    only to O(h) while being positive inside (tension)."""
    import numpy as np
    peers = _peers()
    from common import run_scene
    r = peers.p1be_strip(40, 600.0, t_end=3 * 3600.0, newton_rtol=1e-10)
    c = run_scene("homogeneous.yaml", ["domain.cells=40", "time.dt=600 s", "time.end=3 h"])
    assert np.allclose(r["times"], c["times"])
    for k in ("disp_left", "disp_right"):
        assert np.abs(r[k][1:] - c[k][1:]).max() <= 1e-8 * np.abs(c[k][1:]).max()
    assert r["disp_right"][-1] > 50 and abs(r["disp_left"][-1] + r["disp_right"][-1]) < 1e-8   # symmetric spread
    assert (r["profile"][:, 2] > 0).all()


@pytest.mark.slow
def test_default_run_quick(tmp_path):
    """benchmarks/default_run.py --quick: the default run and the numpy peer side by side."""
    res = _quick("default_run.py", tmp_path / "default_run.json", 300)
    assert res["quick"] and res["repeats"] == 1
    if res["peer"]["reaches_cellmig_error"]:                               # the peer is timed at ≤ our error
        assert res["peer"]["edge_error"] <= res["cellmig"]["edge_error"]
    else:                                                                  # or says it could not be
        assert not res["meets_bar"] and res["peer"]["edge_error"] == min(g["edge_error"] for g in res["peer"]["grid"])
    assert res["cellmig"]["median"] > 0 and res["peer"]["median"] > 0
    assert abs(res["ratio_cellmig_over_peer"] - res["cellmig"]["median"] / res["peer"]["median"]) < 1e-12
    assert "history.csv" in res["cellmig"]["files"]


@pytest.mark.slow
def test_fd_front_quick(tmp_path):
    """benchmarks/fd_front.py --quick: the FD peer's front points and cellmig's re-timed side
    by side; the table picks, at each level, the cheapest run at ≤ that error on each side."""
    res = _quick("fd_front.py", tmp_path / "fd_front.json", 300)
    searched = [x for x in res["ours"] if x["kind"] == "P2 BDF3 graded, searched"]
    # the quick grid's two points, its front re-timed beside the 3 diagonal and 1 BDF2 runs
    assert res["quick"] and len(res["peer"]) == 3 and 1 <= len(searched) == res["ours_grid"]["front"] <= 2
    assert len(res["ours"]) == 4 + len(searched) and res["ours_grid"]["points"] == 2
    assert all("time.grading=1.25" in x["sets"] for x in searched)
    for t in res["table"]:
        for side, rows in (("peer", res["peer"]), ("ours", res["ours"])):
            ok = [x for x in rows if x["edge_error"] <= t["level"]]
            if ok:
                best = min(ok, key=lambda x: x["wall"])
                assert t[side] == best["label"] and t[side + "_wall"] == best["wall"]
            else:
                assert t[side] is None
        if t["peer"] and t["ours"]:
            assert t["peer_over_ours"] == pytest.approx(t["peer_wall"] / t["ours_wall"], rel=1e-12)
        # the bar's ratio: the median over paired rounds of the candidates' cheapest
        pt = t["paired"]
        if pt is not None:
            pr = pt["rounds"]
            per = [p / o for p, o in zip(pr["peer"]["rounds"], pr["ours"]["rounds"])]
            assert len(per) == 7 and pt["peer_over_ours"] == pytest.approx(sorted(per)[3], rel=1e-12)
            for side in ("peer", "ours"):
                c = pr[side]["candidates"]
                best = min(c, key=lambda k: sorted(c[k])[3])          # the least median
                assert pr[side]["best"] == best and pr[side]["rounds"] == c[best]
    assert res["meets_bar"] == all(t["paired"] and t["paired"]["peer_over_ours"] >= 1 for t in res["table"])
    # the accuracy-driven runs: Newton stopped at 1e-4 of the target (as chosen), the
    # hand-picked comparator (where the quick grid has one) at ≤ the chosen run's error
    assert [d["target"] for d in res["accuracy_driven"]] == [1e-2, 1e-3]
    for d in res["accuracy_driven"]:
        assert d["error"] > 0 and d["update_tolerance"] == pytest.approx(1e-4 * d["target"])
        for m in ("error", "edge_error"):
            h = d["hand_" + m]
            assert (h is None) == (d["ratio_" + m] is None)
            if h is not None:
                assert h[m] <= d[m] and d["ratio_" + m] > 0
    # the graded BDF3 runs converge: finer runs have smaller errors
    graded = [x["edge_error"] for x in res["ours"] if x["kind"] == "P2 BDF3 graded"]
    assert graded == sorted(graded, reverse=True) and graded[-1] < 1e-4


def test_rank_agreement_quick_membrane_and_slab_on_1_2_3_ranks(tmp_path):
    """benchmarks/rank_agreement.py --quick: the membrane and the slab on 1, 2 and 3 ranks
    (mpiexec, oversubscribed) agree in every column of history.csv and profile.csv to 1e-8
    (before the profile's cells were taken on every side of a point, σ_xx on the midline
    differed by 30 % (membrane) and 0.3 % (slab) between rank counts)."""
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    import rank_agreement
    res = rank_agreement.main(["--quick", "--out", str(tmp_path / "ra.json")])
    assert len(res["rows"]) == 4 and res["meets_bar"], [(r["scene"], r["ranks"], r["largest"], r["column"])
                                                          for r in res["rows"]]


def test_bandwidth_quick(tmp_path):
    """benchmarks/bandwidth.py --quick: one and two processes streaming, and their ratio."""
    res = _quick("bandwidth.py", tmp_path / "bw.json", 120)
    assert res["quick"] and len(res["one_process_GBs"]) == len(res["two_processes_GBs"]) == 2
    assert all(g > 0.1 for g in res["one_process_GBs"] + res["two_processes_GBs"])
