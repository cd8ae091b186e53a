"""Quadrature exactness and Lagrange bases: the foundations, checked against exact numbers."""
import itertools
import math

import numpy as np
import pytest

from cellmig.core.elements import LagrangeElement, quadrature


@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("degree", [1, 2, 3, 4, 5, 6, 7])
def test_quadrature_integrates_monomials_exactly(dim, degree):
    q = quadrature(dim, degree)
    for a in itertools.product(range(degree + 1), repeat=dim):
        if sum(a) > degree:
            continue
        exact = np.prod([math.factorial(k) for k in a]) / math.factorial(sum(a) + dim)
        val = (q.weights * np.prod(q.points ** np.array(a), axis=1)).sum()
        assert abs(val - exact) < 1e-14, (a, val, exact)
    assert (q.weights > 0).all()
    if dim == 3 and degree in (4, 5):
        assert len(q.weights) == 14        # the symmetric rule, not the 27-point collapsed one


@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("deg", [1, 2])
def test_lagrange_nodal_and_partition_of_unity(dim, deg):
    el = LagrangeElement(dim, deg)
    phi, dphi = el.tabulate(el.nodes())
    assert np.allclose(phi, np.eye(el.nbasis), atol=1e-14)
    pts = np.random.default_rng(0).dirichlet(np.ones(dim + 1), 20)[:, 1:]
    phi, dphi = el.tabulate(pts)
    assert np.allclose(phi.sum(axis=1), 1.0)
    assert np.allclose(dphi.sum(axis=1), 0.0)
    # gradients against central differences
    h = 1e-6
    for r in range(dim):
        e = np.zeros(dim)
        e[r] = h
        fd = (el.tabulate(pts + e)[0] - el.tabulate(pts - e)[0]) / (2 * h)
        assert np.allclose(fd, dphi[:, :, r], atol=1e-8)


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_p2_reproduces_quadratics(dim):
    el = LagrangeElement(dim, 2)
    f = lambda x: 1 + x[:, 0] ** 2 - 0.5 * x[:, -1] * x[:, 0] + 0.25 * x[:, -1]
    pts = np.random.default_rng(1).dirichlet(np.ones(dim + 1), 10)[:, 1:]
    coef = f(el.nodes())
    assert np.allclose(el.tabulate(pts)[0] @ coef, f(pts))
