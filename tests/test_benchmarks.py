"""The benchmarks' quick modes, each checked against an answer the benchmark does not compute
itself (a known failure of a method, a finite-difference Jacobian, another discretisation of
the same model, another rank count, serial against parallel). No wall-clock asserts: the
benchmarks measure time, the tests check what they compute."""
import json
import os
import subprocess
import sys

import pytest

# not in `make test`: `make test-bench` (and CI) runs them
pytestmark = pytest.mark.bench

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENV = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")


def _script(path: str, *args, timeout: int = 300):
    """benchmarks/<path> with args in a process; the completed process (asserted to succeed)."""
    r = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", path), *map(str, args)],
                       capture_output=True, text=True, env=ENV, timeout=timeout)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    return r


def _stamped(res: dict) -> None:
    """A result file says what code, which machine and when (common.write_result)."""
    assert res["revision"] and res["date"] and res["machine"]["cores"] >= 1 and res["machine"]["hostname"]


@pytest.mark.slow
def test_quick_suite_makes_every_section(tmp_path):
    """benchmarks/run.py --quick: every member's result file, stamped, and a report made from
    them alone; the measured failure modes are the textbook ones (Crank–Nicolson oscillates
    after a jump where backward Euler does not; forward Euler beyond h²/(2κ) blows up; P1–P1
    has spurious pressure modes, P2–P1 only the constant)."""
    _script("run.py", "--quick", "--out", tmp_path, "--doc", tmp_path / "report.md", timeout=900)
    results = {n: json.load(open(tmp_path / f"{n}_quick.json")) for n in ("default_run", "fd_front", "accuracy")}
    for res in results.values():
        _stamped(res)
    doc = (tmp_path / "report.md").read_text()
    for heading in ("## The default run against an independent numpy solver", "## FD + solve_ivp at its best",
                    "## Work–precision", "## Cost against size", "## Where methods fail"):
        assert heading in doc, heading
    again = tmp_path / "again.md"                      # --render: the same doc from the kept files alone
    _script("run.py", "--quick", "--render", "--out", tmp_path, "--doc", again)
    assert again.read_text() == doc
    for png in ("workprecision.png", "scaling.png", "chain.png"):
        assert (tmp_path / png).stat().st_size > 1000
    f = results["accuracy"]["failures"]
    assert max(f["crank_nicolson"]["cn"]["tv_excess_per_step"]) > 0.5
    assert max(f["crank_nicolson"]["beuler"]["tv_excess_per_step"]) < 1e-10
    assert f["explicit_diffusion"]["dt=1.1x"]["max_abs_p"] > 1e3 > f["explicit_diffusion"]["dt=0.9x"]["max_abs_p"]
    assert all(z == 1 for _, z in f["mixed_pairs"]["inf_sup"]["P2-P1"])
    assert all(z > 1 for _, z in f["mixed_pairs"]["inf_sup"]["P1-P1"])
    assert any("inf-sup" in w for w in f["mixed_pairs"]["P1-P1"]["warnings"])
    # the default run: the peer is timed at ≤ cellmig's error, errors against an independent reference
    d = results["default_run"]
    if d["peer"]["reaches_cellmig_error"]:
        assert d["peer"]["edge_error"] <= d["cellmig"]["edge_error"]
    assert 0 < d["cellmig"]["edge_error"] < 1e-2 and "history.csv" in d["cellmig"]["files"]
    # fd_front: the graded BDF3 runs converge (finer runs, smaller errors against the reference),
    # and an accuracy request's run meets its target in every reported quantity
    fd = results["fd_front"]
    graded = [x["edge_error"] for x in fd["ours"] if x["kind"] == "P2 BDF3 graded"]
    assert graded == sorted(graded, reverse=True) and graded[-1] < 1e-4
    for row in fd["accuracy_driven"]:
        assert 0 < row["error"] <= row["target"], row


def test_checkpoint_memory_quick(tmp_path):
    """benchmarks/studies/checkpoint_memory.py --quick: peaks of each rank during checkpoint and
    restart, HDF5 and npz, 1 and 2 ranks, against its peak while running (target < 1.5×)."""
    out = tmp_path / "mem.json"
    _script("studies/checkpoint_memory.py", "--quick", "--out", out)
    _stamped(json.load(open(out)))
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


def test_rank_agreement_quick_membrane_and_slab_on_1_2_3_ranks(tmp_path):
    """benchmarks/studies/rank_agreement.py --quick: the membrane and the slab on 1, 2 and 3 ranks
    (mpiexec, oversubscribed) agree in every column of history.csv and profile.csv to 1e-8
    (before the profile's cells were taken on every side of a point, σ_xx on the midline
    differed by 30 % (membrane) and 0.3 % (slab) between rank counts)."""
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    sys.path.insert(0, os.path.join(ROOT, "benchmarks", "studies"))
    import rank_agreement
    res = rank_agreement.main(["--quick", "--out", str(tmp_path / "ra.json")])
    assert len(res["rows"]) == 4 and res["meets_bar"], [(r["scene"], r["ranks"], r["largest"], r["column"])
                                                          for r in res["rows"]]


def test_energy_materials_quick(tmp_path):
    """benchmarks/studies/energy_materials.py --quick: the energy-derived laws give the hand-written
    laws' stress and tangent to 1e-12 (two derivations of one law)."""
    out = tmp_path / "energy.json"
    r = _script("studies/energy_materials.py", "--quick", "--out", out)
    assert "ratio psi/hand" in r.stdout
    res = json.load(open(out))["quick"]
    _stamped(res)
    assert [x["psi"]["material"] for x in res["rows"]] == ["neo_hookean_psi", "maxwell_psi"]
    for x in res["rows"]:
        assert x["P_rel_diff"] < 1e-12 and x["A_rel_diff"] < 1e-12


def test_slab_kernels_quick(tmp_path):
    """benchmarks/studies/slab_kernels.py --quick: the 3D slab's rows, with the quadrature rule's
    14 points a tetrahedron."""
    out = tmp_path / "sk.json"
    _script("studies/slab_kernels.py", "--quick", "--no-felupe", "--out", out)
    res = json.load(open(out))["quick"]
    _stamped(res)
    assert [row["key"] for row in res["rows"]] == ["8,1,1", "16,2,2"]
    assert all(row["ours"]["points"] == 14 for row in res["rows"])


@pytest.mark.slow
def test_ensemble_quick(tmp_path):
    """benchmarks/studies/ensemble.py --quick: a sweep with -j 2 writes what the serial sweep writes."""
    r = _script("studies/ensemble.py", "--quick", "--mpi", "0", "--out", tmp_path)
    res = json.load(open(tmp_path / "ensemble_quick.json"))
    _stamped(res)
    assert [x["mode"] for x in res["runs"]] == ["serial", "-j 2"]
    assert all(x["identical"] for x in res["runs"]), res["runs"]
    assert "identical to serial" in r.stdout


def test_fit_recovery_quick(tmp_path):
    """benchmarks/studies/fit_recovery.py --quick: a fit of γ to data made by the model recovers
    it, at the cost of a one-parameter fit (within 15 model-run equivalents; the full study:
    8.1 at the paper's resolution)."""
    out = tmp_path / "fit.json"
    _script("studies/fit_recovery.py", "--quick", "--seeds", "1", "--cases", "gamma", "--out", out)
    res = json.load(open(out))
    g = res["recovery"]["gamma"]["parameters"]["model.flow_rule.gamma"]
    # seed 0 is the one of the 20 seeds outside 2 standard errors: within 3 here; the 2-se
    # recovery is tested in test_fit.py on other seeds, the 20-seed statistics are the study's
    assert abs(g["mean"] - 1e-5) < 3 * g["mean_stderr"]
    c = res["cost"]
    assert c["model_runs"] <= 10 and c["sensitivity_solves"] == c["model_runs"] * 24
    assert c["run_equivalents"] <= 15, c
