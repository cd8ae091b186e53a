"""cellmig's BDF stepper against known coefficients and against PETSc's own TSBDF."""
import numpy as np
import pytest

import mms
from cellmig.core.bdf import BDFStepper, lagrange_derivatives, lagrange_values
from cellmig.core.timestepping import TimeIntegrator, TimeSettings


def test_bdf_coefficients_are_the_textbook_ones():
    h = 0.3
    t = [1.0, 1.0 - h, 1.0 - 2 * h]
    assert np.allclose(np.array(lagrange_derivatives(1.0, t)) * h, [1.5, -2.0, 0.5], rtol=1e-14)
    assert np.allclose(np.array(lagrange_derivatives(1.0, t[:2])) * h, [1.0, -1.0], rtol=1e-14)
    t3 = [1.0 - i * h for i in range(4)]
    assert np.allclose(np.array(lagrange_derivatives(1.0, t3)) * h, [11 / 6, -3, 1.5, -1 / 3], rtol=1e-13)
    # variable step BDF2 (ratio ω = h_n / h_{n-1}): α0 = (1 + 2ω)/(1 + ω)/h_n
    hn, hp = 0.2, 0.5
    w = hn / hp
    a = lagrange_derivatives(1.0, [1.0, 1.0 - hn, 1.0 - hn - hp])
    assert np.isclose(a[0] * hn, (1 + 2 * w) / (1 + w), rtol=1e-14)
    assert np.allclose(lagrange_values(1.5, [1.0, 0.0]), [1.5, -0.5])


def _run(comm, petsc: bool, adaptive: bool, order=2, monkeypatch=None):
    if petsc:   # the TS is set up as TSBDF (+ TSAdapt basic): step with it instead
        monkeypatch.setattr(TimeIntegrator, "_make_stepper", lambda self: self.ts)
    prob, ex = mms.build(comm, 1, 32, 2, transient=True)
    X = mms.initial_vector(prob, 0.0, ex)
    s = TimeSettings(t_end=0.5, dt=0.01, method="bdf", order=order, adaptive=adaptive, atol=1e-6, rtol=1e-6,
                     snes_rtol=1e-12, snes_atol=1e-12)
    ti = TimeIntegrator(prob, s)
    assert petsc or isinstance(ti.stepper, BDFStepper)
    monkeypatch and monkeypatch.undo()
    steps = []
    info = ti.run(X, monitor=lambda step, t, dt, Xv, its: steps.append((t, its)))
    U = X.getArray().copy()
    ti.destroy()
    prob.destroy()
    return np.array(steps), U, info


@pytest.mark.parametrize("adaptive", [False, True])
@pytest.mark.parametrize("order", [2, 3])
def test_same_steps_and_solution_as_petsc_tsbdf(comm, adaptive, order, monkeypatch):
    sa, Ua, ia = _run(comm, True, adaptive, order, monkeypatch)
    sb, Ub, ib = _run(comm, False, adaptive, order)
    # fixed steps: the same arithmetic; adaptive: the error norm is summed in another order,
    # and the controller turns round-off into step sizes that differ at 1e-10
    tol = 1e-8 if adaptive else 1e-12
    assert sa.shape == sb.shape
    assert np.abs(sa[:, 0] - sb[:, 0]).max() <= tol * 0.5              # the same times
    assert np.array_equal(sa[:, 1], sb[:, 1])                          # the same Newton iterations
    assert ia["rejected"] == ib["rejected"]
    assert np.abs(Ua - Ub).max() <= tol * np.abs(Ua).max()
    if adaptive:
        assert len(set(np.round(np.diff(sa[:, 0]), 12))) > 3           # it really adapted


def test_state_round_trip_continues_the_same_steps(comm):
    """Two integrators (the second from the first's exported state) = one integrator."""
    prob, ex = mms.build(comm, 1, 16, 2, transient=True)
    s = dict(dt=0.01, method="bdf", order=2, adaptive=True, atol=1e-6, rtol=1e-6)
    X = mms.initial_vector(prob, 0.0, ex)
    one = TimeIntegrator(prob, TimeSettings(t_end=0.4, **s))
    seq_one = []
    one.run(X, monitor=lambda step, t, dt, Xv, its: seq_one.append(t))
    U_one = X.getArray().copy()
    one.destroy()

    X = mms.initial_vector(prob, 0.0, ex)
    first = TimeIntegrator(prob, TimeSettings(t_end=0.4, **s))
    seq = []

    def stop(step, t, dt, Xv, its):
        seq.append(t)
        return step == 9
    first.run(X, monitor=stop)
    st = first.export_state()
    st = {**st, "vectors": [v.copy() for v in st["vectors"]]}
    first.destroy()
    second = TimeIntegrator(prob, TimeSettings(t_end=0.4, t_start=st["t"], **s))
    second.import_state(st)
    second.run(X, monitor=lambda step, t, dt, Xv, its: step and seq.append(t))
    second.destroy()
    for v in st["vectors"]:
        v.destroy()
    assert np.array_equal(np.array(seq_one), np.array(seq))
    assert np.array_equal(U_one, X.getArray())
    prob.destroy()


def test_a_fixed_step_whose_newton_fails_once_is_cut_and_taken():
    """Fixed-step BDF: a step whose Newton solve fails is cut (×¼) and, once it converges,
    taken; the nominal step resumes after it. Before the fix the cut step was re-solved at the
    same size until the rejection limit and the run failed. The case: the soft strip's graded
    BDF3 start (μ 1 kPa, κ 1 μm²/s, f_ref 0.4 kPa; 344 P2 cells), whose third graded step
    (12.5 → 28.1 s) fails at full size."""
    from mpi4py import MPI

    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    sets = ["model.material.mu=1 kPa", "model.flow_rule.kappa=1 um^2/s", "model.traction.f_ref=0.4 kPa",
            "domain.cells=344", "discretisation.degree=2", "time.method=bdf", "time.order=3", "time.dt=300 s",
            "time.grading=2", "time.grading_span=7200 s", "time.end=1200 s", "output.fields=false", "output.figures=false"]
    cfg, _ = load_config(None, sets)
    sim = Simulation(cfg, None, MPI.COMM_SELF)
    taken = []
    try:
        info = sim.run(on_step=lambda s, step, t, dt, its: taken.append((t, dt)))
    finally:
        sim.destroy()
    assert info["rejected"] == 1                                  # the third graded step was cut …
    assert sim.t == pytest.approx(1200.0, rel=1e-12)             # … and the run went on to its end
    # the cut step (12.5 s → +3.9 s) is followed by one of at most twice its size, then the
    # schedule's: the same schedule on 152 cells (no cut) takes 26 steps, this one 26 + 2
    t3, h3 = taken[2]
    assert t3 == pytest.approx(12.5 + 15.625 / 4, rel=1e-12) and h3 == pytest.approx(15.625 / 4, rel=1e-12)
    assert taken[3][1] == pytest.approx(2 * h3, rel=1e-12)
    assert info["steps"] == 28
