"""Reference simplices, quadrature rules and Lagrange bases (P1, P2).

Everything here is pure numpy and physics-free. Node orders follow VTK's linear and
quadratic cells (edge (0,1) for an interval; edges (0,1),(1,2),(2,0) for a triangle;
(0,1),(1,2),(2,0),(0,3),(1,3),(2,3) for a tetrahedron), so that output needs no reordering.
Bases are written in barycentric coordinates L, which keeps P1 and P2 on all three
simplices to a dozen lines.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

REF_EDGES = {
    1: np.array([[0, 1]]),
    2: np.array([[0, 1], [1, 2], [2, 0]]),
    3: np.array([[0, 1], [1, 2], [2, 0], [0, 3], [1, 3], [2, 3]]),
}


@dataclass(frozen=True)
class Quadrature:
    points: np.ndarray   # (nq, dim) on the reference simplex
    weights: np.ndarray  # (nq,), summing to the reference volume
    degree: int


def _sym_triangle(degree: int):
    """Symmetric positive-weight rules (Strang–Fix / Dunavant) where they are cheaper."""
    if degree <= 1:
        return np.array([[1 / 3, 1 / 3]]), np.array([0.5])
    if degree == 2:
        p = np.array([[1 / 6, 1 / 6], [2 / 3, 1 / 6], [1 / 6, 2 / 3]])
        return p, np.full(3, 1 / 6)
    if degree <= 4:
        a, wa = 0.445948490915965, 0.223381589678011
        b, wb = 0.091576213509771, 0.109951743655322
        p = np.array([[a, a], [1 - 2 * a, a], [a, 1 - 2 * a], [b, b], [1 - 2 * b, b], [b, 1 - 2 * b]])
        return p, 0.5 * np.array([wa] * 3 + [wb] * 3)
    if degree == 5:
        a, wa = 0.470142064105115, 0.132394152788506
        b, wb = 0.101286507323456, 0.125939180544827
        p = np.array([[1 / 3, 1 / 3], [a, a], [1 - 2 * a, a], [a, 1 - 2 * a],
                      [b, b], [1 - 2 * b, b], [b, 1 - 2 * b]])
        return p, 0.5 * np.array([0.225] + [wa] * 3 + [wb] * 3)
    return None


def _sym_tet(degree: int):
    if degree <= 1:
        return np.array([[0.25, 0.25, 0.25]]), np.array([1 / 6])
    if degree == 2:
        a, b = 0.1381966011250105, 0.5854101966249685
        p = np.array([[a, a, a], [b, a, a], [a, b, a], [a, a, b]])
        return p, np.full(4, 1 / 24)
    if degree <= 5:
        # Walkington (2000) / Keast: 14 points, positive weights, exact to degree 5 (the
        # collapsed rule needs 27 for degree 4–5). Orbits: 2 × (a, a, a, 1 − 3a), 1 × (c, c, ½ − c, ½ − c).
        pts, wts = [], []
        for a, w in ((0.31088591926330060980, 0.018781320953002641800),
                     (0.092735250310891226402, 0.012248840519393658257)):
            for k in range(4):
                L = np.full(4, a)
                L[k] = 1.0 - 3.0 * a
                pts.append(L[1:])
                wts.append(w)
        c, w = 0.045503704125649649492, 0.0070910034628469110730
        for i, j in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)):
            L = np.full(4, 0.5 - c)
            L[[i, j]] = c
            pts.append(L[1:])
            wts.append(w)
        return np.array(pts), np.array(wts)
    return None


def _collapsed(dim: int, degree: int):
    """Conical-product (Duffy) rule, exact to `degree` on any simplex.

    Gauss–Legendre in the first direction, Gauss–Jacobi with weight (1-t)^k in the k-th
    collapsed one, so the collapse costs no extra points: ((degree+2)//2)^dim in all.
    """
    from scipy.special import roots_jacobi

    n = degree // 2 + 1

    def rule(alpha):
        x, w = roots_jacobi(n, alpha, 0.0)
        return 0.5 * (x + 1.0), w / 2.0 ** (alpha + 1)

    axes = [rule(k) for k in range(dim)]
    grids = np.meshgrid(*[a[0] for a in axes], indexing="ij")
    wgrid = np.meshgrid(*[a[1] for a in axes], indexing="ij")
    w = np.prod(wgrid, axis=0).ravel()
    t = [g.ravel() for g in grids]
    if dim == 2:
        pts = np.stack([t[0] * (1 - t[1]), t[1]], axis=-1)
    else:
        pts = np.stack([t[0] * (1 - t[1]) * (1 - t[2]), t[1] * (1 - t[2]), t[2]], axis=-1)
    return pts, w


def gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The n-point Gauss–Legendre rule on [−1, 1] (Golub–Welsch: the eigenvalues of the Jacobi
    matrix of the Legendre recurrence, the weights from the first components of its
    eigenvectors). Not numpy.polynomial.legendre.leggauss: importing numpy.polynomial is
    a cost at every run's start; the two agree to round-off (tests/test_quadrature.py)."""
    k = np.arange(1, n)
    beta = k / np.sqrt(4.0 * k * k - 1.0)
    x, V = np.linalg.eigh(np.diag(beta, 1) + np.diag(beta, -1))
    w = 2.0 * V[0] ** 2
    # symmetric about 0 and summing to 2 exactly, as leggauss makes them (eigh leaves ~1e-16)
    x = 0.5 * (x - x[::-1])
    w = 0.5 * (w + w[::-1])
    return x, w * (2.0 / w.sum())


@lru_cache(maxsize=None)
def quadrature(dim: int, degree: int) -> Quadrature:
    """A rule on the reference simplex of `dim` exact for polynomials of `degree`."""
    degree = max(int(degree), 1)
    if dim == 1:
        x, w = gauss_legendre(degree // 2 + 1)
        return Quadrature(0.5 * (x[:, None] + 1.0), 0.5 * w, degree)
    rule = _sym_triangle(degree) if dim == 2 else _sym_tet(degree)
    if rule is None:
        rule = _collapsed(dim, degree)
    pts, wts = rule
    return Quadrature(np.asarray(pts, float), np.asarray(wts, float), degree)


def _dbary(dim: int) -> np.ndarray:
    """dL/dξ: (dim+1, dim), with L0 = 1 - Σξ and L_k = ξ_{k-1}."""
    return np.vstack([-np.ones((1, dim)), np.eye(dim)])


@dataclass(frozen=True)
class LagrangeElement:
    """Lagrange P`degree` on the reference `dim`-simplex.

    Nodes: the dim+1 vertices, then (P2) one per edge in REF_EDGES order.
    """
    dim: int
    degree: int

    @property
    def nvertex_nodes(self) -> int:
        return self.dim + 1

    @property
    def nedge_nodes(self) -> int:
        return len(REF_EDGES[self.dim]) if self.degree == 2 else 0

    @property
    def nbasis(self) -> int:
        return self.nvertex_nodes + self.nedge_nodes

    def nodes(self) -> np.ndarray:
        verts = np.vstack([np.zeros((1, self.dim)), np.eye(self.dim)])
        if self.degree == 1:
            return verts
        e = REF_EDGES[self.dim]
        return np.vstack([verts, 0.5 * (verts[e[:, 0]] + verts[e[:, 1]])])

    def tabulate(self, pts: np.ndarray):
        """Values (npts, nbasis) and reference gradients (npts, nbasis, dim) at `pts`."""
        pts = np.atleast_2d(pts)
        L = np.hstack([1.0 - pts.sum(axis=1, keepdims=True), pts])  # (n, dim+1)
        dL = _dbary(self.dim)
        n, nv = L.shape
        if self.degree == 1:
            phi = L
            dphi_dL = np.broadcast_to(np.eye(nv), (n, nv, nv))
        elif self.degree == 2:
            e = REF_EDGES[self.dim]
            phi = np.hstack([L * (2 * L - 1), 4 * L[:, e[:, 0]] * L[:, e[:, 1]]])
            dphi_dL = np.zeros((n, self.nbasis, nv))
            idx = np.arange(nv)
            dphi_dL[:, idx, idx] = 4 * L - 1
            for k, (i, j) in enumerate(e):
                dphi_dL[:, nv + k, i] = 4 * L[:, j]
                dphi_dL[:, nv + k, j] = 4 * L[:, i]
        else:
            raise ValueError(f"Lagrange degree {self.degree} is not implemented (P1 and P2 are)")
        return phi, dphi_dL @ dL
