"""The radial terms of the axisymmetric island (weights 2πR dR; README.md derives them).

At the quadrature points: R (reference radius), u (radial displacement), λ_r = 1 + u',
λ_θ = 1 + u/R; m = 2πR λ_r λ_θ is the current area per unit R. Blocks (cellmig's pointwise
convention): g0 = ∂f0/∂v, g1 = ∂f0/∂v', g2 = ∂f1/∂v, g3 = ∂f1/∂v' for a trial field v.
Without a displacement field (u = None: polarisation on the fixed island) λ_r = λ_θ = 1.
"""
from __future__ import annotations

import numpy as np

from cellmig.core.terms import Contribution, Term

TWO_PI = 2.0 * np.pi
G0, G1 = (Ellipsis, None, None), (Ellipsis, None, None, None)


def stretches(s, u: str | None = "u"):
    """(R, u, λ_r, λ_θ) at point states s (…); at R = 0 exactly, λ_θ = λ_r (u ≈ u'(0) R)."""
    R = s.X[..., 0]
    if u is None or u not in s.values:
        one = np.ones(R.shape)
        return R, np.zeros(R.shape), one, one
    uu = s.values[u][..., 0]
    lr = 1.0 + s.grads[u][..., 0, 0]
    on_axis = R == 0.0
    lt = np.where(on_axis, lr, 1.0 + uu / np.where(on_axis, 1.0, R))
    return R, uu, lr, lt


def _kin(s, u):
    return s.cached(("axisym", u), lambda: stretches(s, u))


class AxiFriction(Term):
    """∫ ζ u̇ φ m dR, m = 2πR λ_r λ_θ (friction per unit current area)."""

    def __init__(self, zeta: float, u: str = "u"):
        self.zeta, self.u = float(zeta), u
        self.tests = self.trials = (u,)

    def evaluate(self, s, jacobian):
        out = Contribution()
        R, _, lr, lt = _kin(s, self.u)
        ud = s.rates[self.u][..., 0]
        z = self.zeta
        out.add("f0", self.u, (z * TWO_PI * R * lr * lt * ud)[..., None])
        if jacobian:
            out.add_g(self.u, self.u, "g0", (z * TWO_PI * R * lr * lt)[G0], rate=True)
            out.add_g(self.u, self.u, "g0", (z * TWO_PI * lr * ud)[G0])          # ∂m/∂u = 2π λ_r
            out.add_g(self.u, self.u, "g1", (z * TWO_PI * R * lt * ud)[G1])      # ∂m/∂u' = 2πR λ_θ
        return out


class AxiPropulsion(Term):
    """−∫ f̃(E_s(r)) p φ m dR, E_s at the current radius r = R + u."""

    def __init__(self, law, substrate, u: str = "u", p: str = "p"):
        self.law, self.sub, self.u, self.p = law, substrate, u, p
        self.tests = (u,)
        self.trials = (u, p)
        self.position_dependent = law.depends_on_stiffness and not substrate.is_uniform

    def evaluate(self, s, jacobian):
        out = Contribution()
        R, uu, lr, lt = _kin(s, self.u)
        r = (R + uu)[..., None]
        E = self.sub.value(r)
        f = self.law.value(E) * np.ones(R.shape)
        p = s.values[self.p][..., 0]
        m = TWO_PI * R * lr * lt
        out.add("f0", self.u, (-m * f * p)[..., None])
        if jacobian:
            out.add_g(self.u, self.p, "g0", (-m * f)[G0])
            dmdu = TWO_PI * lr
            g0 = -dmdu * f * p
            if self.position_dependent:
                g0 = g0 - m * p * self.law.derivative(E) * self.sub.gradient_at(r)[..., 0]
            out.add_g(self.u, self.u, "g0", g0[G0])
            out.add_g(self.u, self.u, "g1", (-TWO_PI * R * lt * f * p)[G1])
        return out


class AxiPolarisationRate(Term):
    """∫ ṗ ψ m dR: the material rate of p_r per unit current area."""

    def __init__(self, u: str | None = "u", p: str = "p"):
        self.u, self.p = u, p
        self.tests = (p,)
        self.trials = tuple(x for x in (p, u) if x)

    def evaluate(self, s, jacobian):
        out = Contribution()
        R, _, lr, lt = _kin(s, self.u)
        pd = s.rates[self.p][..., 0]
        out.add("f0", self.p, (TWO_PI * R * lr * lt * pd)[..., None])
        if jacobian:
            out.add_g(self.p, self.p, "g0", (TWO_PI * R * lr * lt)[G0], rate=True)
            if self.u:
                out.add_g(self.p, self.u, "g0", (TWO_PI * lr * pd)[G0])
                out.add_g(self.p, self.u, "g1", (TWO_PI * R * lt * pd)[G1])
        return out


class AxiPolarisationDiffusion(Term):
    """κ ∫ (∂_r p_r ∂_r ψ + p_r ψ / r²) da: the vector Laplacian of p = p_r e_r in the
    current configuration, with its hoop term. In R: ∫ 2πκ [R λ_θ/λ_r p' ψ' + λ_r/(λ_θ R) p ψ] dR."""

    def __init__(self, kappa: float, u: str | None = "u", p: str = "p"):
        self.kappa, self.u, self.p = float(kappa), u, p
        self.tests = (p,)
        self.trials = tuple(x for x in (p, u) if x)

    def evaluate(self, s, jacobian):
        out = Contribution()
        R, _, lr, lt = _kin(s, self.u)
        pv = s.values[self.p][..., 0]
        pg = s.grads[self.p][..., 0, 0]
        k = TWO_PI * self.kappa
        a = R * lt / lr               # radial part
        b = lr / (lt * R)             # hoop part (R > 0 at the Gauss points)
        out.add("f1", self.p, (k * a * pg)[..., None, None])
        out.add("f0", self.p, (k * b * pv)[..., None])
        if jacobian:
            out.add_g(self.p, self.p, "g3", (k * a)[G1 + (None,)])
            out.add_g(self.p, self.p, "g0", (k * b)[G0])
            if self.u:
                out.add_g(self.p, self.u, "g2", (k * pg / lr)[G1])                    # ∂a/∂u = 1/λ_r
                out.add_g(self.p, self.u, "g3", (-k * a / lr * pg)[G1 + (None,)])      # ∂a/∂u' = −a/λ_r
                out.add_g(self.p, self.u, "g0", (-k * b / (lt * R) * pv)[G0])         # ∂b/∂u = −b/(λ_θ R)
                out.add_g(self.p, self.u, "g1", (k * pv / (lt * R))[G1])              # ∂b/∂u' = 1/(λ_θ R)
        return out


class AxiDurotaxis(Term):
    """γ ∫ E_s(r) div_x ψ da = ∫ 2πγ E_s (R λ_θ ψ' + λ_r ψ) dR: the weak form of +γ ∇E_s
    (ψ = 0 at both ends, so no boundary integral)."""

    def __init__(self, gamma: float, substrate, u: str | None = "u", p: str = "p"):
        self.gamma, self.sub, self.u, self.p = float(gamma), substrate, u, p
        self.tests = (p,)
        self.trials = (u,) if u else ()

    def evaluate(self, s, jacobian):
        out = Contribution()
        R, uu, lr, lt = _kin(s, self.u)
        r = (R + uu)[..., None]
        E = self.sub.value(r) * np.ones(R.shape)
        g = TWO_PI * self.gamma
        out.add("f1", self.p, (g * E * R * lt)[..., None, None])
        out.add("f0", self.p, (g * E * lr)[..., None])
        if jacobian and self.u:
            dE = self.sub.gradient_at(r)[..., 0] * np.ones(R.shape)
            out.add_g(self.p, self.u, "g2", (g * (dE * R * lt + E))[G1])
            out.add_g(self.p, self.u, "g0", (g * dE * lr)[G0])
            out.add_g(self.p, self.u, "g1", (g * E)[G1])
        return out
