"""The tetrahedron rule of the 3D slab: its exactness, against the closed form of the monomial
integrals, and that it is the cheap positive symmetric rule (not the collapsed one)."""
import itertools
import math

import numpy as np
import pytest

from cellmig.core.elements import quadrature


def _monomial_errors(q, degree):
    """|rule − exact| of every monomial x^a y^b z^c of total degree `degree` on the unit
    tetrahedron, ∫ = a! b! c! / (a + b + c + 3)!."""
    errs = []
    for a in itertools.product(range(degree + 1), repeat=3):
        if sum(a) != degree:
            continue
        exact = np.prod([math.factorial(k) for k in a]) / math.factorial(degree + 3)
        val = (q.weights * np.prod(q.points ** np.array(a), axis=1)).sum()
        errs.append(abs(val - exact) / exact)
    return np.array(errs)


@pytest.mark.parametrize("degree", [4, 5])
def test_tet_rule_is_exact_to_degree_5_and_not_6(degree):
    q = quadrature(3, degree)
    assert len(q.weights) == 14                 # Keast/Walkington: not the 27-point collapsed rule
    for k in range(6):
        assert _monomial_errors(q, k).max() < 1e-13, k
    # exactness ends at degree 5: some monomial of degree 6 is integrated wrongly
    assert _monomial_errors(q, 6).max() > 1e-4


def test_tet_rule_is_positive_interior_and_symmetric():
    q = quadrature(3, 5)
    assert (q.weights > 0).all()
    L = np.hstack([1.0 - q.points.sum(axis=1, keepdims=True), q.points])   # barycentric
    assert (L > 0).all()                        # strictly inside: no point on a face
    # invariant under every permutation of the vertices: the point set maps to itself, weights too
    key = {tuple(np.round(l, 12)): w for l, w in zip(L, q.weights)}
    for perm in itertools.permutations(range(4)):
        for l, w in zip(L, q.weights):
            assert abs(key[tuple(np.round(l[list(perm)], 12))] - w) < 1e-15


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 12])
def test_gauss_legendre_matches_numpy_and_is_exact_to_degree_2n_minus_1(n):
    from cellmig.core.elements import gauss_legendre
    x, w = gauss_legendre(n)
    xr, wr = np.polynomial.legendre.leggauss(n)
    assert np.allclose(x, xr, rtol=0, atol=1e-14) and np.allclose(w, wr, rtol=0, atol=1e-14)
    for p in range(2 * n):                       # ∫ x^p over [−1, 1]
        exact = 0.0 if p % 2 else 2.0 / (p + 1)
        assert abs(w @ x ** p - exact) < 1e-13
    p = 2 * n                                    # and not one degree more
    assert abs(w @ x ** p - 2.0 / (p + 1)) > 1e-8
