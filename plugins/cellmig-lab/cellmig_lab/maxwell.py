"""A viscoelastic cell continuum: neo-Hookean spring ∥ Maxwell branch, at finite strain.

    Ψ = μ/2 (tr C − 3) + μ_v/2 (C : A⁻¹ − 3),     Ȧ = (C − A)/τ,   A(0) = I

A is the branch's viscous (rest) metric, an internal variable at every quadrature point;
the branch carries stress while A lags behind C and relaxes to zero stress as A → C.
Backward Euler gives A_{n+1} = (A_n + a C)/(1 + a), a = Δt/τ, so the stress and the
consistent tangent are closed-form:

    P = μ F + μ_v F B,   B = A_{n+1}⁻¹
    ∂P_iJ/∂F_kL = μ δ_ik δ_JL + μ_v δ_ik B_JL − μ_v c [(FB)_iL (FB)_kJ + (F B Fᵀ)_ik B_LJ],  c = a/(1+a)

The internal variable holds A − I (zero initially); it is committed after each accepted step and
written to checkpoints by cellmig.
"""
from __future__ import annotations

import numpy as np

from cellmig.core.registry import Param
from cellmig.materials.base import MaterialLaw, MaterialResponse

_I4 = np.einsum("ik,jl->ijkl", np.eye(3), np.eye(3))


class MaxwellNeoHookean(MaterialLaw):
    """Neo-Hookean spring in parallel with a Maxwell branch (spring μ_v, dashpot time τ)."""

    plugin_api = 1
    params = (
        Param("mu", "kPa", 2.5, minimum=0.0, exclusive_minimum=True, doc="equilibrium shear modulus"),
        Param("mu_v", "kPa", 2.5, minimum=0.0, doc="shear modulus of the Maxwell branch"),
        Param("tau", "s", 3600.0, minimum=0.0, exclusive_minimum=True, doc="relaxation time of the branch"),
    )
    internal_variables = {"visc_A": (3, 3)}

    def __init__(self, mu=2.5, mu_v=2.5, tau=3600.0):
        self.mu, self.mu_v, self.tau = float(mu), float(mu_v), float(tau)

    def _metric(self, F, internal, dt):
        n = F.shape[0]
        A_old = np.eye(3) + (internal["visc_A"].reshape(n, 3, 3) if internal and "visc_A" in internal else 0.0)
        a = dt / self.tau
        C = np.einsum("nki,nkj->nij", F, F)
        return (A_old + a * C) / (1.0 + a), a / (1.0 + a)

    def evaluate(self, F, tangent, internal=None, dt=0.0):
        A, c = self._metric(F, internal, dt)
        B = np.linalg.inv(A)
        FB = F @ B
        P = self.mu * F + self.mu_v * FB
        Aten = None
        if tangent:
            FBFt = FB @ np.swapaxes(F, -1, -2)
            Aten = (self.mu * _I4 + self.mu_v * np.einsum("ik,nJL->niJkL", np.eye(3), B)
                    - self.mu_v * c * (np.einsum("niL,nkJ->niJkL", FB, FB) + np.einsum("nik,nLJ->niJkL", FBFt, B)))
        return MaterialResponse(P, Aten, {"visc_A": A - np.eye(3)})

    def stress(self, F):
        return self.evaluate(F, False).P

    def tangent(self, F):
        return self.evaluate(F, True).A
