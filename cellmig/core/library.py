"""Generic, physics-free PDE terms: rates, (non)linear diffusion, reactions, sources.

They serve the core's own verification (manufactured solutions of a coupled nonlinear
test system) and are small worked examples of the pointwise interface. Shapes follow
cellmig.core.terms: values (nc, nq, nk), gradients (nc, nq, nk, d).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from .terms import Contribution, QuadState, Term


def _eye_block(nc, nq, nk, d):
    """δ_kl δ_de as a g3 block (nc, nq, nk, d, nk, d)."""
    I = np.einsum("kl,de->kdle", np.eye(nk), np.eye(d))
    return np.broadcast_to(I, (nc, nq, nk, d, nk, d))


class Rate(Term):
    """c ∂u/∂t tested against v: f0 = c u̇."""

    def __init__(self, field: str, coefficient: float = 1.0):
        self.field, self.c = field, float(coefficient)
        self.tests = self.trials = (field,)

    def evaluate(self, s: QuadState, jacobian: bool) -> Contribution:
        out = Contribution()
        ud = s.rates[self.field]
        out.add("f0", self.field, self.c * ud)
        if jacobian:
            nc, nq, nk = ud.shape
            out.add_g(self.field, self.field, "g0", np.full((nc, nq), self.c), rate=True)
        return out


class NonlinearDiffusion(Term):
    """−∇·((k0 + k1 u²) ∇u) for every component: f1 = k(u) ∇u."""

    def __init__(self, field: str, k0: float = 1.0, k1: float = 0.0):
        self.field, self.k0, self.k1 = field, float(k0), float(k1)
        self.tests = self.trials = (field,)

    def evaluate(self, s: QuadState, jacobian: bool) -> Contribution:
        out = Contribution()
        u, gu = s.values[self.field], s.grads[self.field]
        k = self.k0 + self.k1 * u * u                         # (nc, nq, nk)
        out.add("f1", self.field, k[..., None] * gu)
        if jacobian:
            nc, nq, nk, d = gu.shape
            if nk == 1 or not self.k1:   # the same isotropic k for every component: compact
                out.add_g(self.field, self.field, "g3", k[..., 0, None, None] * np.eye(d))
            else:
                out.add_g(self.field, self.field, "g3", _eye_block(nc, nq, nk, d) * k[:, :, :, None, None, None])
            if self.k1:
                dk = 2 * self.k1 * u                          # ∂k_k/∂u_k
                g2 = np.zeros((nc, nq, nk, d, nk))
                idx = np.arange(nk)
                g2[:, :, idx, :, idx] = np.moveaxis(dk[..., None] * gu, 2, 0)
                out.add_g(self.field, self.field, "g2", g2)
        return out


class LinearReaction(Term):
    """α a·b tested against b's test function: f0_b = α a b (a scalar, b any)."""

    def __init__(self, scalar: str, field: str, alpha: float):
        self.a, self.b, self.alpha = scalar, field, float(alpha)
        self.tests = (field,)
        self.trials = (scalar, field)

    def evaluate(self, s: QuadState, jacobian: bool) -> Contribution:
        out = Contribution()
        a, b = s.values[self.a][..., 0], s.values[self.b]
        out.add("f0", self.b, self.alpha * a[..., None] * b)
        if jacobian:
            nc, nq, nk = b.shape
            out.add_g(self.b, self.b, "g0", self.alpha * a)
            out.add_g(self.b, self.a, "g0", self.alpha * b[..., None])
        return out


class SquaredNorm(Term):
    """β |w|² tested against a scalar field's test function: f0_a = β w·w."""

    def __init__(self, scalar: str, field: str, beta: float):
        self.a, self.w, self.beta = scalar, field, float(beta)
        self.tests = (scalar,)
        self.trials = (field,)

    def evaluate(self, s: QuadState, jacobian: bool) -> Contribution:
        out = Contribution()
        w = s.values[self.w]
        out.add("f0", self.a, self.beta * (w * w).sum(axis=-1, keepdims=True))
        if jacobian:
            out.add_g(self.a, self.w, "g0", (2 * self.beta * w)[:, :, None, :])
        return out


class Source(Term):
    """A given volume source s(X, t): f0 = −s (so the equation reads … = s)."""

    def __init__(self, field: str, fn: Callable[[np.ndarray, float], np.ndarray]):
        self.field, self.fn = field, fn
        self.tests = (field,)
        self.trials = ()

    def evaluate(self, s: QuadState, jacobian: bool) -> Contribution:
        out = Contribution()
        if jacobian:          # a given source has no tangent
            return out
        val = np.asarray(self.fn(s.X, s.t), dtype=float)
        shape = s.values[self.field].shape
        out.add("f0", self.field, -np.broadcast_to(val.reshape(shape[:2] + (-1,)), shape))
        return out
