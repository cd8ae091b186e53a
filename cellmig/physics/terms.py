"""The seed model's pointwise terms (MODEL.md), on any kinematic reduction.

Fields: u (displacement), p (polarisation), Pi (pressure, solid only). All integrals are
over the reference configuration; F = I + ∇_X u, J = det F_r, x = X + u.

    momentum      ∫ h0 P_r(F) : ∇φ                                  (strip, membrane)
                  ∫ (P(F) − Π cof F) : ∇φ − q (J − 1)               (solid)
    friction      ∫ m(F) ζ u̇ · φ
    propulsion    ∫ −m(F) f̃(E_s(x)) p · φ
    p rate        ∫ J ṗ · ψ                         (material rate: p moves with the cells)
    p diffusion   ∫ κ J (∇p F⁻¹) : (∇ψ F⁻¹)         (current-configuration Laplacian)
    durotaxis     ∫ γ J E_s(x) tr(∇ψ F⁻¹) − ∫_Γfree γ J E_s (F⁻ᵀN)·ψ dS
                                                    (= −∫ γ ∇_x E_s · ψ dx, by parts)

m(F) is the reduction's contact measure. Every term declares only the couplings it has,
and a term a scene does not need is not built (γ = 0, ξ = 0, uniform E_s).
"""
from __future__ import annotations

import numpy as np

from cellmig.core.terms import Contribution, DomainError, Factored, QuadState, Term

from .tensors import det_inv


_EYES = {}


def _eye(d: int) -> np.ndarray:
    """The d×d identity, made once (read-only): np.eye costs more than the sums it enters."""
    if d not in _EYES:
        I = np.eye(d)
        I.flags.writeable = False
        _EYES[d] = I
    return _EYES[d]


def _mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b; with an inner dimension of 1 (1D) the product written out, which is the same
    numbers at a third of np.matmul's cost on small batches."""
    return a * b if a.shape[-1] == 1 else np.matmul(a, b)


def _kinematics(s: QuadState, u: str | None):
    """F, J, F⁻¹ at the points (F = I where there is no displacement field), shared by all
    terms (the state's cache read first: every term of a residual asks, and a closure made
    per call cost more than the lookup)."""
    key = ("kinematics", u)
    kin = s.cache.get(key)
    if kin is None:
        d = s.dim
        if u is None or u not in s.grads:
            F = np.broadcast_to(_eye(d), s.shape + (d, d))
        else:
            F = s.grads[u] + _eye(d)
        J, Finv = det_inv(F)
        kin = s.cache[key] = (F, J, Finv)
    return kin


def _position(s: QuadState, u: str | None):
    return s.X + s.values[u] if u is not None and u in s.values else s.X


def deformation_gradient(pts, u: str = "u"):
    """F = I + ∇_X u at point states (anything with `grads`: a QuadState, probed values)."""
    G = pts.grads[u]
    return G + _eye(G.shape[-1])


class Momentum(Term):
    """Hyperelastic stress divergence under a reduction: the reduction says which fields it
    tests and couples (u; u and Π for the solid) and evaluates the pointwise stress
    (Reduction.momentum), this term checks the kinematics and keeps the material's
    internal variables."""

    def __init__(self, reduction, material, h0: float, u: str = "u", pressure: str = "Pi"):
        self.red, self.mat, self.h0 = reduction, material, float(h0)
        self.u, self.pi = u, pressure
        self.tests = tuple(reduction.momentum_fields(u, pressure))
        self.trials = self.tests
        self.internal_variables = dict(getattr(material, "internal_variables", {}))

    def quadrature_degree(self, field_degrees):
        """The reduction's (Reduction.momentum_quadrature_degree)."""
        return self.red.momentum_quadrature_degree({f: field_degrees.get(f) for f in self.tests})

    def couplings(self):
        return set(self.red.momentum_couplings(self.u, self.pi))

    def evaluate(self, s: QuadState, jacobian: bool) -> Contribution:
        kin = _kinematics(s, self.u)
        J = kin[1]
        if J.size and not np.minimum.reduce(J, axis=None) > 0:     # NaN too; cheaper than (J > 0).all()
            # an element turned inside out: outside the domain of the law. The residual
            # becomes NaN, SNES fails, and TS cuts the step (or the line search backtracks).
            raise DomainError(f"det F <= 0 at {(J <= 0).sum()} quadrature point(s) (min {J.min():.3g})")
        internal = {k: s.internal[k] for k in self.internal_variables if k in s.internal} if self.internal_variables else {}
        return self.red.momentum(self.mat, s, kin, jacobian, internal, self.h0, self.u, self.pi)


class _Contact:
    """The contact measure m(F) of the reduction (and its F-derivative)."""

    def _measure(self, s, F, jacobian: bool = True):
        """(m, ∂m/∂F), shared by the terms of a state; a residual gets (m, None) from the
        reduction's contact_value where the derivative has not been computed anyway."""
        key = ("contact", id(self.red), self.h0)
        cache = s.cache
        m = cache.get(key)
        if m is not None:
            return m
        if jacobian:
            m = cache[key] = self.red.contact(F, self.h0)
            return m
        vkey = ("contact value", id(self.red), self.h0)
        m = cache.get(vkey)
        if m is None:
            m = cache[vkey] = (self.red.contact_value(F, self.h0), None)
        return m


class Friction(Term, _Contact):
    """ζ u̇ per unit current contact area, on the in-plane components (the first
    `in_plane` ones: the solid's z has no substrate friction)."""

    def __init__(self, reduction, zeta: float, h0: float = 1.0, u: str = "u", in_plane: int | None = None):
        self.red, self.zeta, self.h0, self.u = reduction, float(zeta), float(h0), u
        self.tests = self.trials = (u,)
        self.in_plane = in_plane

    def evaluate(self, s, jacobian):
        F = _kinematics(s, self.u)[0]
        m, dm = self._measure(s, F, jacobian)
        ud = s.rates[self.u]
        if self.in_plane is not None:
            mask = np.ones(s.dim)
            mask[self.in_plane:] = 0.0
            ud = ud * mask
        out = Contribution(f0={self.u: self.zeta * m[..., None] * ud})
        if jacobian:
            if self.in_plane is None:
                out.add_g(self.u, self.u, "g0", self.zeta * m, rate=True)
            else:
                out.add_g(self.u, self.u, "g0", self.zeta * m[..., None, None] * np.diag(mask), rate=True)
            out.add_g(self.u, self.u, "g1", Factored("g1").add("outer", self.zeta * ud, dm))   # ζ u̇_i ∂m/∂F_kl
        return out


class Propulsion(Term, _Contact):
    """−f̃(E_s(x)) p per unit current contact area, E_s at the current position."""

    def __init__(self, reduction, law, substrate, h0: float = 1.0, u: str = "u", p: str = "p"):
        self.red, self.law, self.sub, self.h0 = reduction, law, substrate, float(h0)
        self.u, self.p = u, p
        self.tests = (u,)
        self.trials = (u, p)
        self.position_dependent = law.depends_on_stiffness and not substrate.is_uniform
        self._f_constant = None     # f̃ where it is the same at every point and time (see _ftilde)

    def _ftilde(self, s):
        """(f̃, ∂f̃/∂x) at the points; (one number, None) where f̃ is the same at every point
        and time (a uniform substrate, or a law that does not read E_s): made once, from the
        first state's points (evaluated at every point they are a visible part of a strip's residual).
        A law that says so wrongly raises on the rank that sees it (the command's handler
        ends every rank with the message: cellmig/app/runner.py)."""
        if not self.position_dependent:
            if self._f_constant is None:
                x = _position(s, self.u).reshape(-1, s.dim)
                x = x if len(x) else np.zeros((1, s.dim))          # a rank without cells
                f = np.asarray(self.law.value(self.sub.value(x)), dtype=float).reshape(-1)
                # the law's word that it does not read E_s, checked once on the points: a law
                # that reads it without saying so would otherwise get one value everywhere
                if not (f.size and np.all(f == f[0])):
                    raise ValueError(f"traction law {type(self.law).__name__}: f̃ differs from point to point "
                                     f"(or is NaN) on this substrate, but the law says it does not read "
                                     f"E_s (depends_on_stiffness is False)")
                self._f_constant = np.float64(f[0])
            return self._f_constant, None
        x = _position(s, self.u)
        E = self.sub.value(x)
        df = self.law.derivative(E)[..., None] * self.sub.gradient_at(x)   # ∂f̃/∂x
        return self.law.value(E), df

    def evaluate(self, s, jacobian):
        F = _kinematics(s, self.u)[0]
        m, dm = self._measure(s, F, jacobian)
        p = s.values[self.p]
        f, df = self._ftilde(s)
        mf = -(m * f)
        out = Contribution(f0={self.u: mf[..., None] * p})
        if jacobian:
            out.add_g(self.u, self.p, "g0", mf)
            out.add_g(self.u, self.u, "g1", Factored("g1").add("outer", -(f[..., None] * p), dm))
            if df is not None:
                out.add_g(self.u, self.u, "g0", -m[..., None, None] * np.einsum("cqi,cqk->cqik", p, df))
        return out


class FlowTerm(Term):
    """Base of the p-equation's terms (built-in and plugins alike).

    They are written in one measure m: the current area (strip: λ, membrane: det F2), or for
    the solid the current contact-area density |cof F e_z| / h0 — so that p is a field per
    unit substrate area in every reduction. (Weighting by the current volume instead would
    add the thickness-gradient term of diffusion in a sheet of varying thickness, which the
    paper's strip does not have, and break strip = membrane = slab.) Without a displacement
    field (u = None: polarisation on a fixed domain) F = I and m = 1.
    """

    def __init__(self, u: str | None = "u", p: str = "p", measure=None, reads_p: bool = True):
        self.u, self.p = u, p
        self.measure = measure          # None: det F; else a callable F -> (m, ∂m/∂F)
        self.tests = (p,)
        self.trials = tuple(x for x in ((p if reads_p else None), u) if x)

    def measure_at(self, s, jacobian: bool = True):
        """F, J, F⁻¹, m and ∂m/∂F at the points (shared by all terms of the state); with
        jacobian=False ∂m/∂F may be None (not computed for a residual: the measure J, or a
        measure with a `value(F)` method, such as the solid's contact density)."""
        F, J, Finv = _kinematics(s, self.u)
        key = ("flow_measure", self.measure)
        cache = s.cache
        m = cache.get(key)
        if m is not None:
            return F, J, Finv, m[0], m[1]
        if not jacobian and (self.measure is None or hasattr(self.measure, "value")):
            if self.measure is None:
                return F, J, Finv, J, None
            vkey = ("flow_measure value", self.measure)
            m = cache.get(vkey)
            if m is None:
                m = cache[vkey] = (self.measure.value(F), None)
        elif self.measure is None:
            m = cache[key] = (J, J[..., None, None] * Finv.swapaxes(-1, -2))
        else:
            m = cache[key] = self.measure(F)
        return F, J, Finv, m[0], m[1]


class PolarisationRate(FlowTerm):
    """∫ m ṗ·ψ: the material rate of p per unit current measure."""

    def evaluate(self, s, jacobian):
        F, J, Finv, m, dm = self.measure_at(s, jacobian)
        pd = s.rates[self.p]
        out = Contribution(f0={self.p: m[..., None] * pd})
        if jacobian:
            out.add_g(self.p, self.p, "g0", m, rate=True)
            if self.u:
                out.add_g(self.p, self.u, "g1", Factored("g1").add("outer", pd, dm))     # ṗ_i ∂m/∂F_kl
        return out


class PolarisationDiffusion(FlowTerm):
    """∫ κ m (∇_X p F⁻¹):(∇_X ψ F⁻¹) = ∫ κ m ∇_X p C⁻¹ : ∇_X ψ."""

    def __init__(self, kappa: float, u: str | None = "u", p: str = "p", measure=None):
        super().__init__(u, p, measure)
        self.kappa = float(kappa)

    def evaluate(self, s, jacobian):
        F, J, Finv, m, dm = self.measure_at(s, jacobian)
        FinvT = Finv.swapaxes(-1, -2)
        Cinv = _mm(Finv, FinvT)                                     # matmul: faster than einsum here
        G = s.grads[self.p]                                        # (c, q, i, M)
        k = self.kappa
        GC = _mm(G, Cinv)
        out = Contribution(f1={self.p: k * m[..., None, None] * GC})
        if jacobian:
            out.add_g(self.p, self.p, "g3", k * m[..., None, None] * Cinv)   # compact: δ_il κ m C⁻¹_KM
            if self.u:
                # κ ∂(m ∇p C⁻¹)_iK/∂F_kl = κ (∇p C⁻¹)_iK ∂m/∂F_kl + κ m ∇p_iM ∂C⁻¹_MK/∂F_kl, with
                # ∂C⁻¹_MK/∂F_kl = −F⁻¹_Mk C⁻¹_lK − C⁻¹_Ml F⁻¹_Kk: an outer, a Kronecker and a
                # swapped product of 3×3 factors (never the 81 entries a point)
                GF = _mm(G, Finv)                                          # (∇p F⁻¹)_ik
                km = -k * m
                out.add_g(self.p, self.u, "g3", Factored("g3").add("outer", k * GC, dm)
                          .add("kron", GF, Cinv.swapaxes(-1, -2), km)
                          .add("swap", GC, FinvT, km))
        return out


class Durotaxis(FlowTerm):
    """∫ γ m E_s(x) tr(∇_X ψ F⁻¹): the weak form of +γ ∇E_s in ṗ."""

    def __init__(self, gamma: float, substrate, u: str | None = "u", p: str = "p", measure=None):
        super().__init__(u, p, measure, reads_p=False)
        self.gamma, self.sub = float(gamma), substrate

    def evaluate(self, s, jacobian):
        out = Contribution()
        F, J, Finv, m, dm = self.measure_at(s, jacobian)
        x = _position(s, self.u)
        E = self.sub.value(x)
        FinvT = Finv.swapaxes(-1, -2)
        mFinvT = m[..., None, None] * FinvT                         # f1[i, K] ∝ m F⁻¹_Ki
        out.add("f1", self.p, self.gamma * E[..., None, None] * mFinvT)
        if jacobian and self.u:
            dE = self.sub.gradient_at(x)
            out.add_g(self.p, self.u, "g2", Factored("g2").add("outer", self.gamma * mFinvT, dE))
            # ∂(m F⁻¹_Ki)/∂F_kl = ∂m/∂F_kl F⁻¹_Ki − m F⁻¹_Kk F⁻¹_li: an outer and a swapped product
            gE = self.gamma * E
            out.add_g(self.p, self.u, "g3", Factored("g3").add("outer", FinvT, dm, gE).add("swap", FinvT, FinvT, -gE * m))
        return out

    def boundary_term(self, region: str):
        """Its companion on the free boundary `region` (see DurotaxisBoundary)."""
        return DurotaxisBoundary(self.gamma, self.sub, self.u, self.p, self.measure, region)


class DurotaxisBoundary(FlowTerm):
    """−∫_Γfree γ m E_s(x) (F⁻ᵀN)·ψ dS: the boundary integral of the durotactic term's
    integration by parts, on the boundary parts where p is free (neither a leading edge,
    p = n, nor a plane with p·n = 0).

    In reference form, ∫ γ m E_s F⁻¹_Ki ∂ψ_i/∂X_K dX = −∫ ψ_i ∂_K(γ m E_s F⁻¹_Ki) dX
    + ∫_∂Ω0 γ m E_s F⁻¹_Ki N_K ψ_i dS, so Durotaxis + this term is the weak form of the
    volume source alone (with m = J, Piola's identity ∂_K(J F⁻¹_Ki) = 0 leaves −∫ γ ∇_x E_s·ψ dx,
    and m F⁻ᵀN dS is Nanson's n da). Without it the natural condition on a free side would
    be κ ∂p/∂n = −γ E_s n instead of zero flux. Its u-derivatives: through x = X + u
    (g0: −γ m (F⁻ᵀN)_i ∂E_s/∂x_l) and through F (g1: −γ E_s N_K ∂(m F⁻¹_Ki)/∂F_kl).
    """

    def __init__(self, gamma: float, substrate, u: str | None = "u", p: str = "p", measure=None,
                 region: str = "free boundary"):
        super().__init__(u, p, measure, reads_p=False)
        self.gamma, self.sub, self.region = float(gamma), substrate, region

    def evaluate(self, s, jacobian):
        out = Contribution()
        F, J, Finv, m, dm = self.measure_at(s, jacobian)
        N = s.normal                                                 # (c, q, K) reference outward normal
        x = _position(s, self.u)
        E = self.sub.value(x)
        FinvTN = np.einsum("cqKi,cqK->cqi", Finv, N)                 # F⁻ᵀN
        out.add("f0", self.p, -self.gamma * (m * E)[..., None] * FinvTN)
        if jacobian and self.u:
            dE = self.sub.gradient_at(x)
            out.add_g(self.p, self.u, "g0", -self.gamma * m[..., None, None] * np.einsum("cqi,cql->cqil", FinvTN, dE))
            # ∂(m F⁻¹_Ki N_K)/∂F_kl = ∂m/∂F_kl (F⁻ᵀN)_i − m (F⁻ᵀN)_k F⁻¹_li
            d = (np.einsum("cqkl,cqi->cqikl", dm, FinvTN)
                 - m[..., None, None, None] * np.einsum("cqk,cqli->cqikl", FinvTN, Finv))
            out.add_g(self.p, self.u, "g1", -self.gamma * E[..., None, None, None] * d)
        return out
