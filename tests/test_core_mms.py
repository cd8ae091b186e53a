"""Manufactured solutions of the coupled nonlinear test system: spatial and temporal rates."""
import numpy as np
import pytest

import mms
from cellmig.core.timestepping import TimeIntegrator, TimeSettings

SPATIAL = {  # (dim, degree): meshes, min rate
    (1, 1): ([8, 16, 32], 1.9), (1, 2): ([4, 8, 16], 2.9),
    (2, 1): ([8, 16, 32], 1.9), (2, 2): ([4, 8, 16], 2.9),
    (3, 1): ([4, 8, 16], 1.9), (3, 2): ([2, 4, 8], 2.9),
}


def rates(errors):
    e = np.asarray(errors)
    return np.log2(e[:-1] / e[1:])


@pytest.mark.parametrize("dim,degree", sorted(SPATIAL))
def test_spatial_rates_steady(comm, dim, degree):
    ns, min_rate = SPATIAL[(dim, degree)]
    errs = []
    for n in ns:
        prob, ex = mms.build(comm, dim, n, degree, transient=False)
        X = prob.solve_steady(t=0.0)
        assert prob.last_newton_its <= 8
        errs.append(mms.l2_errors(prob, prob.local_solution(X, 0.0), 0.0, ex))
        prob.destroy()
    errs = np.array(errs)
    r_c, r_v = rates(errs[:, 0]), rates(errs[:, 1])
    assert r_c[-1] >= min_rate and r_v[-1] >= min_rate, (errs, r_c, r_v)


def _transient_error(comm, method, dt, order=2, n=128, degree=2, T=0.5):
    prob, ex = mms.build(comm, 1, n, degree, transient=True)
    X = mms.initial_vector(prob, 0.0, ex)
    ts = TimeIntegrator(prob, TimeSettings(t_end=T, dt=dt, method=method, order=order,
                                           snes_rtol=1e-12, snes_atol=1e-12))
    info = ts.run(X)
    assert abs(info["t"] - T) < 1e-12
    e = mms.l2_errors(prob, prob.local_solution(X, T), T, ex)
    ts.destroy()
    prob.destroy()
    return max(e)


@pytest.mark.parametrize("method,order,expected", [("beuler", 1, 1.0), ("bdf", 2, 2.0)])
def test_temporal_rates(comm, method, order, expected):
    dts = [0.01, 0.005, 0.0025]
    errs = [_transient_error(comm, method, dt, order) for dt in dts]
    r = rates(errs)
    assert abs(r[-1] - expected) < 0.1, (errs, r)


def test_adaptive_bdf_meets_tolerance(comm):
    prob, ex = mms.build(comm, 1, 32, 2, transient=True)
    X = mms.initial_vector(prob, 0.0, ex)
    steps = []
    ts = TimeIntegrator(prob, TimeSettings(t_end=0.5, dt=0.01, method="bdf", order=2, adaptive=True,
                                           atol=1e-6, rtol=1e-6))
    ts.run(X, monitor=lambda step, t, dt, Xv, its: steps.append(dt))
    e = max(mms.l2_errors(prob, prob.local_solution(X, 0.5), 0.5, ex))
    assert e < 1e-4
    assert len(set(np.round(steps[1:], 12))) > 2     # the step really adapts
    ts.destroy()
    prob.destroy()
