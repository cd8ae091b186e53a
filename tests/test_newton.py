"""core/newton.py: the BDF stages' modified Newton, stopped on its update.

Known answers: the transient manufactured problem of tests/mms.py (nonlinear diffusion and
reaction in c and v), stepped by BDF3 with PETSc's SNES to 1e-12 (the exact-Newton answer)
and with the modified Newton at a given update tolerance: the difference must be bounded by
the tolerance, shrink with it, and cost fewer assemblies."""
import numpy as np
import pytest
from mpi4py import MPI

import mms
from cellmig.core.problem import DomainError
from cellmig.core.timestepping import TimeIntegrator, TimeSettings


def _run(comm, tolerance, n=24, dt=0.01, t_end=0.4, options=None, hook=None):
    prob, ex = mms.build(comm, 1, n, 2, transient=True)
    X = mms.initial_vector(prob, 0.0, ex)
    s = TimeSettings(t_end=t_end, dt=dt, method="bdf", order=3, snes_rtol=1e-12, snes_atol=1e-12,
                     update_tolerance=tolerance, options=dict(options or {}))
    ti = TimeIntegrator(prob, s)
    if hook is not None:
        hook(prob)
    before = prob.residual_evaluations
    info = ti.run(X)
    U = prob.local_solution(X, t_end)
    out = {"info": info, "record": dict(ti.solver_record["jacobian_reuse"]),
           "residuals": prob.residual_evaluations - before, "newton": ti.modified_newton() is not None,
           "fields": {f: U[prob.layout.field_slices_of_local(f)[0]] for f in ("c", "v")},
           "errors": mms.l2_errors(prob, U, t_end, ex)}
    ti.destroy()
    X.destroy()
    prob.destroy()
    return out


def _difference(a, b):
    """max over fields of max |a_f − b_f| / max |b_f|."""
    return max(float(np.abs(a["fields"][f] - b["fields"][f]).max() / np.abs(b["fields"][f]).max())
               for f in ("c", "v"))


def test_the_difference_from_exact_newton_is_bounded_by_the_tolerance_and_shrinks_with_it():
    # long steps (8 of 0.1), where Newton's error is not negligible at a loose tolerance
    # (measured: 2.1e-5, 4.8e-6, 6.8e-9 at 1e-3, 1e-5, 1e-7)
    big = dict(dt=0.1, t_end=0.8)
    exact = _run(MPI.COMM_SELF, None, **big)
    assert not exact["newton"] and exact["record"]["policy"] == "none"
    diffs = {}
    for tol in (1e-3, 1e-5, 1e-7):
        r = _run(MPI.COMM_SELF, tol, **big)
        assert r["newton"] and r["record"]["policy"] == "bdf-modified-newton"
        assert r["info"]["rejected"] == 0 and r["info"]["steps"] == exact["info"]["steps"] == 8
        diffs[tol] = _difference(r, exact)
        assert diffs[tol] <= tol, (tol, diffs[tol])
    # it converges to the exact-Newton answer as the tolerance tightens
    assert diffs[1e-5] < diffs[1e-3] and diffs[1e-7] <= 1e-2 * diffs[1e-5], diffs
    # … and where the tolerance is tight its discretisation error is the exact-Newton one's
    assert np.allclose(_run(MPI.COMM_SELF, 1e-7, **big)["errors"], exact["errors"], rtol=1e-4)


def test_the_jacobian_is_kept_across_steps_and_each_iteration_costs_one_residual():
    exact = _run(MPI.COMM_SELF, None)
    r = _run(MPI.COMM_SELF, 1e-5)
    steps = r["info"]["steps"]
    rec = r["record"]
    # fixed steps after BDF's start: a Jacobian per MAX_AGE (20) steps plus the start's
    assert rec["assembled"] <= steps / 4, rec
    assert rec["residuals"] == rec["iterations"] == r["residuals"]      # none after the last update
    assert r["residuals"] < 0.6 * exact["residuals"], (r["residuals"], exact["residuals"])


def test_a_domain_error_cuts_the_step_and_the_run_goes_on():
    calls = {"n": 0}

    def hook(prob):
        residual = prob.assembler.residual

        def failing(*a, **k):
            calls["n"] += 1
            # twice: the attempt with the kept Jacobian and the one with a new Jacobian
            if calls["n"] in (12, 13):
                raise DomainError("a test's inadmissible state")
            return residual(*a, **k)
        prob.assembler.residual = failing
    exact = _run(MPI.COMM_SELF, None)
    r = _run(MPI.COMM_SELF, 1e-6, hook=hook)
    assert calls["n"] > 12
    assert r["info"]["rejected"] == 1                     # the step was cut once, then taken
    assert r["info"]["t"] == pytest.approx(0.4, rel=1e-12)
    assert np.allclose(r["errors"], exact["errors"], rtol=0.2)


def test_the_users_snes_options_keep_petsc_newton():
    r = _run(MPI.COMM_SELF, 1e-5, options={"snes_linesearch_type": "basic"})
    assert not r["newton"]
    assert "snes_linesearch_type" in r["record"]["update_tolerance_not_used"]


@pytest.mark.mpi
def test_two_ranks_take_the_same_steps_and_answer():
    one = _run(MPI.COMM_SELF, 1e-5)
    many = _run(MPI.COMM_WORLD, 1e-5)
    assert many["record"]["iterations"] == one["record"]["iterations"]
    assert many["record"]["assembled"] == one["record"]["assembled"]
    assert np.allclose(many["errors"], one["errors"], rtol=1e-8, atol=0)


@pytest.mark.mpi
def test_a_domain_error_on_one_rank_cuts_the_step_on_every_rank():
    calls = {"n": 0}

    def hook(prob):
        residual = prob.assembler.residual

        def failing(*a, **k):
            calls["n"] += 1
            if MPI.COMM_WORLD.rank == 0 and calls["n"] in (12, 13):
                raise DomainError("rank 0's inadmissible state")
            return residual(*a, **k)
        prob.assembler.residual = failing
    r = _run(MPI.COMM_WORLD, 1e-6, hook=hook)
    assert r["info"]["rejected"] == 1 and r["info"]["t"] == pytest.approx(0.4, rel=1e-12)
    assert MPI.COMM_WORLD.allreduce(calls["n"], op=MPI.MIN) == MPI.COMM_WORLD.allreduce(calls["n"], op=MPI.MAX)
