"""One rank's trouble is every rank's: a failure decided on one rank is acted on by all.

The scene: the hypothesis-(ii) gradient with a soft monolayer (μ = 0.05 kPa) and 8 h steps,
so that Newton iterates turn elements inside out near the stiff edge — on the rank that owns
them only. Before the decisions were reduced over the ranks, the rank that met the domain
error skipped the collective scatter of the residual and the 2-rank run hung at t ≈ 0.002 h
(the 1-rank run finishes in 5 steps).
"""
import os

import numpy as np
import pytest

from conftest import ROOT, run_cellmig
SOFT = ["model.material.mu=0.05 kPa", "time.dt=8 h", "solver.line_search=bt"]


def _run(tmp_path, ranks):
    out = tmp_path / f"r{ranks}"
    sets = sum((["--set", s] for s in SOFT), [])
    r = run_cellmig("run", os.path.join(ROOT, "configs", "gradient_ii.yaml"), "-o", out, "-q", "--set", "output.fields=false",
                    "--set", "output.figures=false", *sets, ranks=ranks, timeout=90)
    assert r.returncode == 0, r.stdout + r.stderr
    hist = np.genfromtxt(out / "history.csv", delimiter=",", names=True)
    prof = np.genfromtxt(out / "profile.csv", delimiter=",", names=True)
    return hist, prof


def test_failing_steps_are_the_same_on_1_2_and_3_ranks(tmp_path):
    runs = {n: _run(tmp_path, n) for n in (1, 2, 3)}
    h1, p1 = runs[1]
    assert len(h1) >= 4                                    # several steps: cut-backs happened
    assert h1["dt"][1] < 8 * 3600                          # the first 8 h step was cut
    for n in (2, 3):
        h, p = runs[n]
        # the same step sequence: times, step sizes and Newton iterations
        assert np.array_equal(h["step"], h1["step"]) and np.array_equal(h["newton_its"], h1["newton_its"]), n
        assert np.allclose(h["t"], h1["t"], rtol=1e-12, atol=0) and np.allclose(h["dt"], h1["dt"], rtol=1e-12), n
        for c in ("x_min", "x_max", "x_centroid"):
            assert np.abs(h[c] - h1[c]).max() <= 1e-8 * np.abs(h1[c]).max(), (n, c)
        for c in ("x", "u_x", "p_x"):
            assert np.abs(p[c] - p1[c]).max() <= 1e-8 * max(np.abs(p1[c]).max(), 1.0), (n, c)


@pytest.mark.mpi
def test_a_domain_error_on_one_rank_only_cuts_the_step_on_all(comm):
    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    cfg, _ = load_config(os.path.join(ROOT, "configs", "gradient_ii.yaml"), SOFT + ["output.fields=false"])
    sim = Simulation(cfg, None, comm=comm)
    info = sim.run()
    pb = sim.problem
    mine = set(pb.domain_errors)
    every = comm.allgather(mine)
    n_evals = comm.allgather(pb.residual_evaluations)
    assert len(set(n_evals)) == 1                          # the same evaluations on every rank
    union = set().union(*every)
    # the point of the test: some evaluation met inverted elements on one rank and not the other
    one_rank_only = {e for e in union if sum(e in s for s in every) == 1}
    assert one_rank_only, every
    assert info["rejected"] > 0
    assert abs(sim.t - 8 * 3600) < 1e-6
    s = pb.assembler.state(sim.t, sim.local_solution(), None)
    assert (1 + s.grads["u"][..., 0, 0] > 0).all()         # the accepted state is not inside out


@pytest.mark.mpi
def test_a_jacobian_domain_error_on_one_rank_is_handled_alike_on_all(comm):
    """A tangent that meets an inadmissible state on rank 1 only: every rank keeps the last
    Jacobian (a lagged Newton step), no rank hangs, and the run converges to the same state
    as without the fault (to the Newton tolerance)."""
    from cellmig.config import load_config
    from cellmig.core.problem import DomainError
    from cellmig.model.simulation import Simulation
    out = []
    for fault in (False, True):
        cfg, _ = load_config(None, ["time.end=30 min", "output.fields=false"])
        sim = Simulation(cfg, None, comm=comm)
        a = sim.problem.assembler
        orig = a.jacobian_values
        calls = {"n": 0}

        def bomb(*args):
            calls["n"] += 1
            if fault and comm.Get_rank() == 1 and calls["n"] in (3, 5):
                raise DomainError("inverted element on rank 1 only (test)")
            return orig(*args)
        a.jacobian_values = bomb
        sim.run()
        assert abs(sim.t - 1800.0) < 1e-9 and len(set(comm.allgather(sim.t))) == 1
        assert sim.problem.jacobian_domain_errors == (2 if fault else 0)      # counted on every rank
        out.append(sim.summary())
    for k in ("x_min", "x_max", "sigma_xx_max"):
        assert abs(out[0][k] - out[1][k]) <= 1e-8 * abs(out[0][k]), k


@pytest.mark.mpi
def test_a_first_jacobian_domain_error_on_one_rank_fails_the_run_on_all(comm):
    from cellmig.config import load_config
    from cellmig.core.problem import DomainError
    from cellmig.core.timestepping import StepFailure
    from cellmig.model.simulation import Simulation
    cfg, _ = load_config(None, ["time.end=30 min", "output.fields=false"])
    sim = Simulation(cfg, None, comm=comm)
    orig = sim.problem.assembler.jacobian_values

    def bomb(*args):
        if comm.Get_rank() == 1:
            raise DomainError("inverted element on rank 1 only (test)")
        return orig(*args)
    sim.problem.assembler.jacobian_values = bomb
    with pytest.raises(StepFailure) as exc:
        sim.run()
    assert "before any Jacobian was formed" in str(exc.value)
    assert ("rank 1 only" in str(exc.value)) == (comm.Get_rank() == 1)
