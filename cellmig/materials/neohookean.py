"""Incompressible neo-Hookean cell continuum (the paper's eq. 2–3): Ψ = μ/2 (I1 − 3).

P = μ F; A = μ δ_ik δ_JL. The pressure-like multiplier Π is not part of the law: the
kinematic reduction eliminates it (strip, membrane) or the solid adds it as a field.
"""
from __future__ import annotations

import numpy as np

from cellmig.core.registry import Param
from cellmig.registries import MATERIALS

from .base import MaterialLaw, MaterialResponse

_I4 = np.einsum("ik,jl->ijkl", np.eye(3), np.eye(3))


# the stiffest modulus a scene may have (kPa): at 1e6 kPa the strip's edge moves 8.5e-5 um in
# an hour (3e-7 of its half-length), at 1e9 kPa Newton cannot resolve the displacement and at
# 1e300 kPa it underflows to 0 (sigma_xx max 0.0)
MAX_MODULUS = 1e6


@MATERIALS.register("neo_hookean")
class NeoHookean(MaterialLaw):
    """Incompressible neo-Hookean solid, Ψ = μ/2 (tr FᵀF − 3)."""

    params = (Param("mu", "kPa", 2.5, minimum=0.0, exclusive_minimum=True, maximum=MAX_MODULUS,
                    doc="shear modulus of the cell continuum (at most 1e6 kPa: stiffer, the displacement "
                        "is below 1e-6 of the monolayer's size and float64 keeps none of its digits)"),)

    def __init__(self, mu: float = 2.5):
        self.mu = float(mu)

    def energy(self, F):
        return 0.5 * self.mu * (np.einsum("nij,nij->n", F, F) - 3.0)

    def stress(self, F):
        return self.mu * F

    def tangent(self, F):
        return self._constant_tangent(len(F))[0]

    def _constant_tangent(self, n: int):
        """(A broadcast to n points, G = μ I), made once per (μ, n): the same at every point and
        every call, and np.broadcast_to alone costs more than a residual of a small strip."""
        key = (self.mu, n)
        cache = self.__dict__.setdefault("_tangents", {})
        if key not in cache:
            if len(cache) > 8:
                cache.clear()
            G = self.mu * np.eye(3)
            G.flags.writeable = False
            cache[key] = (np.broadcast_to(self.mu * _I4, (n, 3, 3, 3, 3)), G)
        return cache[key]

    def evaluate(self, F, tangent, internal=None, dt=0.0):
        """P = μF; A = μ δ_ik δ_JL, also as its compact form δ_ik G_JL with G = μ I."""
        if not tangent:
            return MaterialResponse(self.stress(F), None)
        A, G = self._constant_tangent(len(F))
        return MaterialResponse(self.stress(F), A, A_compact=G)
