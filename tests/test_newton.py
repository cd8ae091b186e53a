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
from cellmig.core.terms import Contribution, Factored, Term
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
           "update_tolerance_not_used": ti.solver_record.get("update_tolerance_not_used"),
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
    # fixed steps after BDF's start: the start's (its shift changes with the order, 1 → 3) and
    # one per MAX_AGE steps (measured: 4 for 40 steps; 3 if the age were never counted)
    # (measured: 4 for 40 steps; 3 if the age were never counted) — of which the start's are
    # moved to their new shift from the kept parts instead (measured: 2 assembled, 2 moved)
    from cellmig.core.newton import MAX_AGE
    assert steps // MAX_AGE + 2 <= rec["assembled"] + rec["reshifted"] <= steps // MAX_AGE + 4, rec
    assert rec["reshifted"] >= 1 and rec["assembled"] <= steps // MAX_AGE + 1, rec
    assert rec["residuals"] == rec["iterations"] == r["residuals"]      # none after the last update
    assert r["residuals"] < 0.6 * exact["residuals"], (r["residuals"], exact["residuals"])


def _failing_residual(calls, when, rank=None):
    """A hook making the residual raise a DomainError at the `when`-th calls (on `rank` only)."""
    def hook(prob):
        residual = prob.assembler.residual

        def failing(*a, **k):
            calls["n"] += 1
            if calls["n"] in when and (rank is None or MPI.COMM_WORLD.rank == rank):
                raise DomainError("a test's inadmissible state")
            return residual(*a, **k)
        prob.assembler.residual = failing
    return hook


@pytest.mark.parametrize("failures, rejected, by_snes", [(2, 0, 1), (3, 1, 0)])
def test_a_domain_error_is_met_by_snes_then_by_a_cut_step(failures, rejected, by_snes):
    """Failed with the kept Jacobian and with a new one (2 failures), the stage is solved by
    SNES from the predictor; failed there too (3), the step is cut and the run goes on."""
    calls = {"n": 0}
    exact = _run(MPI.COMM_SELF, None)
    r = _run(MPI.COMM_SELF, 1e-6, hook=_failing_residual(calls, range(12, 12 + failures)))
    assert calls["n"] > 12 + failures
    assert r["info"]["rejected"] == rejected and r["record"]["completed_by_snes"] == by_snes
    assert r["info"]["t"] == pytest.approx(0.4, rel=1e-12)
    assert np.allclose(r["errors"], exact["errors"], rtol=0.2)


def test_the_users_snes_options_keep_petsc_newton():
    r = _run(MPI.COMM_SELF, 1e-5, options={"snes_linesearch_type": "basic"})
    assert not r["newton"]
    assert "snes_linesearch_type" in r["update_tolerance_not_used"]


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
    r = _run(MPI.COMM_WORLD, 1e-6, hook=_failing_residual(calls, (12, 13, 14), rank=0))
    assert r["info"]["rejected"] == 1 and r["info"]["t"] == pytest.approx(0.4, rel=1e-12)
    assert MPI.COMM_WORLD.allreduce(calls["n"], op=MPI.MIN) == MPI.COMM_WORLD.allreduce(calls["n"], op=MPI.MAX)


def _toy(tolerance, floor):
    """F(y) = (y0³ + y0 − 2, 4 y1): the root (1, 0); field "b" stays at zero."""
    from petsc4py import PETSc

    from cellmig.core.newton import ModifiedNewton
    J = PETSc.Mat().createAIJ([2, 2], nnz=1, comm=MPI.COMM_SELF)
    J.setUp()
    ksp = PETSc.KSP().create(comm=MPI.COMM_SELF)
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    calls = {"jacobians": 0}

    def residual(Y, F):
        y = Y.getArray(readonly=True)
        F.setArray([y[0] ** 3 + y[0] - 2.0, 4.0 * y[1]])

    def jacobian(Y, A, P):
        y = Y.getArray(readonly=True)
        A.setValue(0, 0, 3 * y[0] ** 2 + 1.0)
        A.setValue(1, 1, 4.0)
        A.assemble()
        calls["jacobians"] += 1
    n = ModifiedNewton(ksp, J, J, {"a": np.array([0]), "b": np.array([1])}, tolerance, MPI.COMM_SELF,
                       needs_final_residual=False, floor=floor)
    return n, residual, jacobian, calls


def test_a_field_that_stays_at_zero_converges_on_the_floor_and_the_jacobian_is_kept():
    from petsc4py import PETSc
    n, residual, jacobian, calls = _toy(1e-8, floor=1e-6)
    Y = PETSc.Vec().createSeq(2, comm=MPI.COMM_SELF)
    first = None
    for guess in ((1.2, 1e-3), (1.001, 1e-12), (0.999, 0.0), (1.0, 0.0)):
        Y.setArray(guess)
        assert n.solve(residual, jacobian, 1.0, Y)
        n.next_step(Y)
        y = Y.getArray()
        assert abs(y[0] - 1.0) <= 1e-8 and abs(y[1]) <= 1e-14
        first = calls["jacobians"] if first is None else first
    # the later solves near the root keep the first one's last Jacobian (same shift, contracting)
    assert calls["jacobians"] == first == n.assembled
    # a new shift beyond 30 %: a new Jacobian (and full Newton from there: at most one more)
    Y.setArray((1.001, 0.0))
    assert n.solve(residual, jacobian, 1.5, Y) and first < calls["jacobians"] <= first + 2


def test_without_a_floor_a_zero_field_measured_against_itself_does_not_converge():
    """What the floor is for: the field "b" of size 1e-300 with round-off updates."""
    from petsc4py import PETSc
    n, residual, jacobian, calls = _toy(1e-8, floor=0.0)
    n.max_iterations = 6
    Y = PETSc.Vec().createSeq(2, comm=MPI.COMM_SELF)
    Y.setArray((1.0, 1e-200))
    sign = [1.0]

    def noisy(Yv, F):          # a residual with round-off of either sign in the zero field
        residual(Yv, F)
        sign[0] = -sign[0]
        F.setValue(1, F.getValue(1) + sign[0] * 1e-200)
    assert not n.solve(noisy, jacobian, 1.0, Y)
    assert np.array_equal(Y.getArray(), (1.0, 1e-200))        # the predictor given back
    n.floor = 1e-6
    assert n.solve(noisy, jacobian, 1.0, Y)


def test_a_jacobian_domain_error_before_any_jacobian_ends_the_run_as_a_step_failure():
    from cellmig.core.timestepping import StepFailure

    def hook(prob):
        def failing(*a, **k):
            raise DomainError("a test's inadmissible tangent")
        prob.assembler.jacobian_values = failing
    with pytest.raises(StepFailure, match="inadmissible"):
        _run(MPI.COMM_SELF, 1e-6, hook=hook)


def test_a_viscoelastic_strip_keeps_its_internal_variables_consistent():
    """A term with internal variables (the Maxwell law of plugins/cellmig-lab): their trial
    values come from the last residual, so the solver evaluates one more at the solution;
    the run then agrees with SNES's to the tolerance, internal variables included."""
    import os

    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "plugins", "cellmig-lab",
                        "configs", "maxwell_strip.yaml")
    base = ["time.end=40 min", "time.dt=60 s", "domain.cells=60", "time.method=bdf", "time.order=2",
            "model.material.tau=10 min", "output.fields=false", "output.figures=false"]
    out = {}
    for tol in (None, 1e-9):
        cfg, _ = load_config(path, base + ([f"solver.update_tolerance={tol}"] if tol else []))
        sim = Simulation(cfg, None, MPI.COMM_SELF)
        try:
            sim.run()
            internal = sim.problem.internal_variables()
            rec = sim.solver_info["choice"]["jacobian_reuse"]
            out[tol] = (sim.local_solution().copy(), internal, rec)
        finally:
            sim.destroy()
    (U0, I0, r0), (U1, I1, r1) = out[None], out[1e-9]
    assert r0["policy"] != "bdf-modified-newton" and r1["policy"] == "bdf-modified-newton"
    assert I0 and set(I0) == set(I1)
    # one residual more per stage than iterations: the one at the solution
    assert r1["residuals"] > r1["iterations"]
    assert np.abs(U1 - U0).max() <= 1e-7 * np.abs(U0).max()
    for k in I0:
        assert np.abs(I1[k] - I0[k]).max() <= 1e-7 * max(np.abs(I0[k]).max(), 1e-300), k


@pytest.mark.parametrize("config, sets", [("homogeneous.yaml", ["discretisation.degree=2"]),
                                          ("gradient_ii.yaml", ["discretisation.degree=2"]),
                                          ("membrane_strip.yaml", ["domain.cells=[10, 2]"])])
def test_a_jacobian_moved_to_another_shift_is_the_one_assembled_there(config, sets):
    """Problem.reshift: ∂F/∂U + s₂ ∂F/∂U̇ from the parts kept at s₁ equals the Jacobian
    assembled at s₂ (same state), on the 1D kernels and the general ones (2D)."""
    _check_reshift(config, sets)


@pytest.mark.mpi
def test_a_jacobian_moved_to_another_shift_is_the_one_assembled_there_on_ranks():
    _check_reshift("membrane_strip.yaml", ["domain.cells=[10, 2]"])


def test_a_moved_jacobian_moves_the_augmented_preconditioning_matrix_too(monkeypatch):
    """The slab's iterative solve (augmented-Lagrangian PC: a preconditioning matrix P beside
    J, made from J's element values): after a reshift P is the one assembled at the new shift."""
    monkeypatch.setenv("CELLMIG_DIRECT_MAX_DOFS", "0")
    _check_reshift("slab_strip.yaml", ["domain.cells=[6, 1, 1]", "time.end=10 min"], run_first=True)


def _check_reshift(config, sets, run_first=False):
    import os
    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    here = os.path.dirname(os.path.abspath(__file__))
    cfg, _ = load_config(os.path.join(here, "..", "configs", config),
                         sets + ["output.fields=false", "output.figures=false"])
    sim = Simulation(cfg, None, MPI.COMM_WORLD)
    if run_first:
        sim.run()                   # the solver is configured: the augmented P exists
    p = sim.problem
    P = p.preconditioning_matrix
    X = sim.X.copy()
    rng = np.random.default_rng(3)
    lo, hi = X.getOwnershipRange()
    X.setArray(X.getArray() + 1e-2 * rng.standard_normal(hi - lo))
    Xd = X.duplicate()
    Xd.setArray(1e-3 * rng.standard_normal(hi - lo))
    import petsc4py.PETSc as PETSc
    ts = PETSc.TS().create(comm=p.dm.getComm())
    ts.setTimeStep(60.0)
    p.keep_rate_part = True
    p.ijacobian(ts, 0.0, X, Xd, 0.05, p.J, P)
    assert p.jacobian_shift == 0.05
    assert p.reshift(0.002, p.J, P) and p.jacobian_shift == 0.002
    moved = p.J.copy()
    moved_P = P.copy() if P.handle != p.J.handle else None
    p.ijacobian(ts, 0.0, X, Xd, 0.002, p.J, P)
    norm = p.J.norm(PETSc.NormType.FROBENIUS)
    moved.axpy(-1.0, p.J)
    assert moved.norm(PETSc.NormType.FROBENIUS) <= 1e-13 * norm
    if run_first:
        assert moved_P is not None, "no augmented P: the test would not test it"
    if moved_P is not None:
        norm_P = P.norm(PETSc.NormType.FROBENIUS)
        moved_P.axpy(-1.0, P)
        assert moved_P.norm(PETSc.NormType.FROBENIUS) <= 1e-13 * norm_P
        moved_P.destroy()
    # and the shift term is there at all: at s₁ the matrix differs
    p.ijacobian(ts, 0.0, X, Xd, 0.05, moved, moved)
    moved.axpy(-1.0, p.J)
    assert moved.norm(PETSc.NormType.FROBENIUS) > 1e-6 * norm
    p.keep_rate_part = False
    p.ijacobian(ts, 0.0, X, Xd, 0.05, p.J, p.J)
    assert p.jacobian_shift is None and not p.reshift(0.002, p.J, p.J)
    for obj in (moved, X, Xd, ts):
        obj.destroy()
    sim.destroy()


def _strip_edges(sets):
    """The homogeneous strip's edge displacements at the hour marks, and the Newton record."""
    import os
    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    here = os.path.dirname(os.path.abspath(__file__))
    cfg, _ = load_config(os.path.join(here, "..", "configs", "homogeneous.yaml"),
                         sets + ["output.fields=false", "output.figures=false"])
    sim = Simulation(cfg, None, MPI.COMM_SELF)
    lo, hi = sim.mesh.bounding_box()
    edges = []

    def on_step(s, step, t, dt, its):
        if abs(t / 3600.0 - round(t / 3600.0)) < 1e-9:
            sm = s.summary()
            edges.append((sm["x_min"] - lo[0], sm["x_max"] - hi[0]))

    sim.run(on_step=on_step, stops=np.arange(3600.0, 8 * 3600.0, 3600.0))
    rec = dict(sim.solver_info["choice"]["jacobian_reuse"])
    sim.destroy()
    return np.array(edges), rec


def test_the_strips_hard_start_continues_from_the_iterate_and_agrees_with_snes():
    """fd_front's coarsest run (P2, 8 cells, BDF3 graded over 16 h at dt 1 h): the graded
    start's slow modified attempts hand over to full Newton from their last iterate, the graded
    steps' shifts are moved without assembling, and the hourly edges agree with SNES's to 2 η
    (measured: 0.73 η; 13 Jacobians assembled, 17 moved, 3 stages continued)."""
    sets = ["discretisation.degree=2", "domain.cells=8", "time.method=bdf", "time.order=3", "time.dt=3600 s",
            "time.grading=2", "time.grading_span=57600 s"]
    eta = 1e-3
    exact, snes = _strip_edges(sets)
    edges, rec = _strip_edges(sets + [f"solver.update_tolerance={eta}"])
    assert snes["policy"] != "bdf-modified-newton" and rec["policy"] == "bdf-modified-newton"
    assert rec["continued"] >= 1 and rec["reshifted"] >= 5 and rec["assembled"] <= 15, rec
    assert edges.shape == exact.shape == (8, 2)
    assert np.max(np.abs(edges - exact) / np.abs(exact)) <= 2 * eta


class _RateFlux(Term):
    """f1[c] = ċ w (w a fixed vector): its ∂f1/∂ċ as a Factored g2 rate block (outer w ⊗ 1)."""
    tests = trials = ("c",)

    def __init__(self, dim):
        self.w = np.linspace(0.5, 1.5, dim)

    def evaluate(self, s, jacobian):
        out = Contribution()
        cd = s.rates["c"]                                               # (nc, nq, 1)
        out.add("f1", "c", cd[..., None] * self.w)                      # (nc, nq, 1, d)
        if jacobian:
            nc, nq = cd.shape[:2]
            a = np.broadcast_to(self.w, (nc, nq, 1, len(self.w)))
            out.add_g("c", "c", "g2", Factored("g2").add("outer", a, np.ones((nc, nq, 1))), rate=True)
        return out


class _FacetRate(Term):
    """2 ċ on the boundary facets of `region`: a facet term with a rate block."""
    tests = trials = ("c",)

    def __init__(self, region):
        self.region = region

    def evaluate(self, s, jacobian):
        out = Contribution()
        out.add("f0", "c", 2.0 * s.rates["c"])
        if jacobian:
            out.add_g("c", "c", "g0", np.full(s.rates["c"].shape[:2], 2.0), rate=True)
        return out


@pytest.mark.parametrize("dim", [1, 2])
def test_a_moved_jacobian_with_factored_and_facet_rate_blocks(dim):
    """Problem.reshift with a Factored ∂F/∂U̇ block (g2) and a facet term's ∂F/∂U̇, which the
    cell model has none of: the 1D kernels and the general ones, on the manufactured problem."""
    import petsc4py.PETSc as PETSc
    from cellmig.core.termcheck import assert_term
    region = mms.REGIONS[dim][0]
    prob, ex = mms.build(MPI.COMM_SELF, dim, 4, 2, transient=True,
                         extra_terms=[_RateFlux(dim), _FacetRate(region)], free=(region,))
    X = mms.initial_vector(prob, 0.0, ex)
    rng = np.random.default_rng(5)
    Xd = X.duplicate()
    Xd.setArray(rng.standard_normal(X.getLocalSize()))
    ts = PETSc.TS().create(comm=MPI.COMM_SELF)
    ts.setTimeStep(0.1)

    def assembled(shift):
        prob.ijacobian(ts, 0.0, X, Xd, shift, prob.J, prob.J)
        return prob.J.copy()

    prob.keep_rate_part = False
    at_2, at_30 = assembled(2.0), assembled(30.0)
    prob.keep_rate_part = True
    assembled(2.0).destroy()
    assert prob.reshift(30.0, prob.J, prob.J)
    norm = at_30.norm(PETSc.NormType.FROBENIUS)
    at_30.axpy(-1.0, prob.J)
    assert at_30.norm(PETSc.NormType.FROBENIUS) <= 1e-13 * norm
    # (a part left out of ∂F/∂U̇ would be there 2× instead of 30×: the shift matters here)
    at_2.axpy(-1.0, prob.J)
    assert at_2.norm(PETSc.NormType.FROBENIUS) > 1e-3 * norm
    # the synthetic term's Factored rate block is its f1's derivative (finite differences)
    assert_term(_RateFlux(dim), prob.assembler.state(0.0, *prob.to_local(X, 0.0, Xd)))
    for m in (at_2, at_30, X, Xd, ts):
        m.destroy()
    prob.destroy()


def test_a_slow_modified_attempt_stops_early_and_full_newton_goes_on_from_its_iterate():
    """y³ + y − 2 = 0 from y = 3 on the Jacobian at 3 (28 against 4 at the root: the modified
    iterations contract by ~0.86): the attempt stops at its second update, as soon as its rate
    says 4 iterations cannot reach 1e-8, and full Newton continues from that iterate (nearer
    than the predictor) instead of starting over."""
    from petsc4py import PETSc
    n, residual, jacobian, calls = _toy(1e-8, floor=1e-6)
    Y = PETSc.Vec().createSeq(2, comm=MPI.COMM_SELF)
    Y.setArray((3.0, 0.0))
    seen = []

    def logged(Yv, F):
        seen.append(float(Yv.getArray(readonly=True)[0]))
        residual(Yv, F)
    assert n.solve(logged, jacobian, 1.0, Y)
    assert abs(Y.getArray()[0] - 1.0) <= 1e-8
    assert n.continued == 1
    # two modified iterations from 3, then full Newton from the second's result: the residual
    # is never evaluated at the predictor again
    assert seen[0] == 3.0 and seen.count(3.0) == 1, seen
    assert seen[2] < seen[1] < 3.0
    # measured: 9 iterations (2 modified, then 1.714 → 1.230 → 1.033 → 1.0008 and on, a new
    # Jacobian while successive updates fall by less than 0.3), 4 Jacobians
    assert n.iterations <= 9 and calls["jacobians"] <= 4, (n.iterations, calls)


def test_full_newton_continuing_a_contracting_attempt_keeps_its_jacobian_for_the_second_iteration():
    """y³ + y − 2 = 0 from y = 1.2 on the Jacobian at 1.2: the modified iterations contract by
    ~0.12, too slowly for 4 of them to reach 1e-8, so the attempt stops at its second update
    and full Newton continues with a Jacobian at that iterate. Its second iteration keeps it
    (the attempt's 0.12 stands for the contraction not yet measured; below 0.3, no new
    Jacobian): 2 Jacobians in all, where assembling again there made 3."""
    from petsc4py import PETSc
    n, residual, jacobian, calls = _toy(1e-8, floor=1e-6)
    Y = PETSc.Vec().createSeq(2, comm=MPI.COMM_SELF)
    Y.setArray((1.2, 0.0))
    assert n.solve(residual, jacobian, 1.0, Y)
    assert abs(Y.getArray()[0] - 1.0) <= 1e-8
    assert n.continued == 1 and calls["jacobians"] == 2, (n.continued, calls)


def _slab(sets):
    import os
    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    here = os.path.dirname(os.path.abspath(__file__))
    cfg, _ = load_config(os.path.join(here, "..", "configs", "slab_strip.yaml"),
                         ["domain.cells=[6, 1, 1]", "time.end=30 min", "time.method=bdf", "time.order=2",
                          "output.fields=false", "output.figures=false"] + sets)
    sim = Simulation(cfg, None, MPI.COMM_SELF)
    sim.run()
    out = sim.local_solution(), dict(sim.solver_info["choice"]["jacobian_reuse"])
    sim.destroy()
    return out


def test_a_3d_direct_solve_gives_the_modified_attempts_more_iterations_and_agrees_with_snes():
    """Where a factorisation costs ~20 iterations (3D, direct), the modified attempts take up to
    DEAR_FACTOR_ITERATIONS on the factor in force (1D: MAX_ITERATIONS, the strip test above);
    the slab's answer stays within the tolerance of SNES's."""
    from cellmig.core.newton import DEAR_FACTOR_ITERATIONS
    exact, snes = _slab([])
    U, rec = _slab(["solver.update_tolerance=1e-6"])
    assert snes["policy"] == "reuse-while-contracting" and rec["policy"] == "bdf-modified-newton"
    assert rec["modified_iterations"] == DEAR_FACTOR_ITERATIONS == 10
    assert np.max(np.abs(U - exact)) <= 1e-6 * np.max(np.abs(exact)) * 2, np.max(np.abs(U - exact))
    _, strip = _strip_edges(["discretisation.degree=2", "domain.cells=8", "time.method=bdf",
                             "time.dt=3600 s", "solver.update_tolerance=1e-3"])
    assert strip["modified_iterations"] == 4


def _check_field_positions(dim):
    from cellmig.core import solvers
    comm = MPI.COMM_WORLD
    prob, _ = mms.build(comm, dim, 12 if dim == 1 else 6, 2, transient=True)
    start = prob.J.getOwnershipRange()[0]
    got = prob.field_positions()
    for name, iset in solvers.field_index_sets(prob.layout).items():
        assert np.array_equal(got[name], iset.getIndices() - start), name
        iset.destroy()
    assert sum(v.size for v in got.values()) == prob.J.getLocalSize()[0]
    prob.destroy()


@pytest.mark.parametrize("dim", [1, 2])
def test_field_positions_are_the_field_decomposition(dim):
    """Problem.field_positions (the fields' owned entries, from the local-to-global map) are
    the DM's field decomposition: the modified Newton's per-field norms read them, and a
    field's entry counted under another would weigh its update by the wrong size."""
    _check_field_positions(dim)


@pytest.mark.mpi
@pytest.mark.parametrize("dim", [1, 2])
def test_field_positions_are_the_field_decomposition_on_every_rank(dim):
    """The same on each rank's owned part (ghost dofs are another rank's)."""
    _check_field_positions(dim)


def test_the_weighted_update_of_sized_fields_is_the_loops_bit_for_bit():
    """Once every field has a size, _weighted takes D's maxima and divides in numpy; that is
    the general loop's max_f ‖D_f‖∞ / (η max(size_f, floor)) to the bit, NaN included, so
    the Newton decisions are those of the loop."""
    from petsc4py import PETSc
    n, residual, jacobian, calls = _toy(1e-6, floor=1e-9)
    Y = PETSc.Vec().createSeq(2, comm=MPI.COMM_SELF)
    D = PETSc.Vec().createSeq(2, comm=MPI.COMM_SELF)
    Y.setArray((1.3, 0.7))
    n.next_step(Y)                      # no solve converged yet: the sizes stay 0
    assert n._zero_sized
    assert n.solve(residual, jacobian, 1.0, Y)
    Y.setArray((1.0, 0.5))              # (the toy's b is 0 at its root: give it a size)
    n.next_step(Y)
    assert not n._zero_sized
    sizes = n._size.tolist()
    rng = np.random.default_rng(3)
    for _ in range(200):
        d = rng.normal(size=2) * 10.0 ** rng.uniform(-12, 2, size=2)
        D.setArray(d)
        loop = max(abs(dk) / (n.tolerance * max(sk, n.floor)) for dk, sk in zip(d.tolist(), sizes))
        assert n._weighted(Y, D) == loop
    D.setArray((np.nan, 1.0))
    assert np.isnan(n._weighted(Y, D))
