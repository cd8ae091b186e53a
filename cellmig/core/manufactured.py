"""Manufactured sources for any list of pointwise terms.

Given the exact solution (values, gradients and rates of every field as functions of X
and t), the source that makes it solve Σ terms = 0 is s = f0 − Div_X f1, computed here
from the terms themselves: f0 at the exact state, and the divergence of f1 by central
differences (step h, error O(h²)) of f1 at exact states at X ± h e_k. This verifies the
discretisation (assembly, quadrature, conditions, time stepping) of whatever the terms
are; that the terms are the right PDE is checked separately, against known answers.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from .terms import Contribution, QuadState, Term

ExactField = tuple[Callable, Callable, Callable]   # value(X,t) (...,k); grad (...,k,d); rate (...,k)


class ManufacturedSource(Term):
    def __init__(self, terms, exact: dict[str, ExactField], h: float = 1e-4):
        self.terms = list(terms)
        self.exact = exact
        self.h = h
        self.tests = tuple(sorted({t for term in self.terms for t in term.tests}))
        self.trials = ()
        self._memo = None   # (t, id of X) -> source: Newton iterations of one step reuse it

    def _state(self, X, t, like: QuadState):
        vals = {n: np.asarray(v(X, t), float) for n, (v, g, r) in self.exact.items()}
        grads = {n: np.asarray(g(X, t), float) for n, (v, g, r) in self.exact.items()}
        rates = {n: np.asarray(r(X, t), float) for n, (v, g, r) in self.exact.items()}
        return QuadState(t=t, X=X, values=vals, grads=grads, rates=rates, dt=like.dt, internal=like.internal)

    def _f(self, s):
        c = Contribution()
        for term in self.terms:
            c.merge(term.evaluate(s, jacobian=False))
        return c

    def evaluate(self, s: QuadState, jacobian: bool) -> Contribution:
        out = Contribution()
        if jacobian:
            return out
        key = (s.t, id(s.X), s.X.shape)
        if self._memo is None or self._memo[0] != key:
            self._memo = (key, self._source(s))
        for name, v in self._memo[1].items():
            out.add("f0", name, v)
        return out

    def _source(self, s):
        base = self._f(self._state(s.X, s.t, s))
        src = {k: v.copy() for k, v in base.f0.items()}
        for k in range(s.dim):
            e = np.zeros(s.dim)
            e[k] = self.h
            fp = self._f(self._state(s.X + e, s.t, s)).f1
            fm = self._f(self._state(s.X - e, s.t, s)).f1
            for name in fp:
                div = (fp[name][..., k] - fm[name][..., k]) / (2 * self.h)
                src[name] = src.get(name, 0.0) - div
        return {name: -np.broadcast_to(v, s.values[name].shape).copy() for name, v in src.items()}
